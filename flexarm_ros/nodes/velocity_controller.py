"""ROS 2 node ``velocity_controller``: the PI x notch x low-pass velocity loop of eq. (47).

A thin adapter around :class:`flexarm_ros.control.VelocityController`: every encoder sample is
turned into one :meth:`~flexarm_ros.control.VelocityController.update` call, parameters into a
validated :class:`~flexarm_ros.control.ControllerDesign`. With ``plant_sim`` in lock-step the
node reproduces :func:`flexarm_ros.control.simulate_closed_loop` sample for sample (same
timing: the command for sample k is computed from ``joint_states`` k and stamped with it).

Topics (all relative, SI units)
-------------------------------
``joint_states`` (sensor_msgs/JointState, subscribed)
    velocity[0] = motor velocity [rad/s] (the feedback); ``header.stamp`` = time of the sample.
    QoS by ``timing_mode`` (:func:`flexarm_ros.io.loop_topics.loop_qos`): best effort in real
    time (connects to reliable and best-effort publishers), reliable in lock-step (a best-effort
    reader may drop a sample under CPU load, and the simulator then waits
    ``lock_step.timeout`` for a command that never comes).
``velocity_setpoint`` (std_msgs/Float64, subscribed; reliable ``command_qos()``)
    Velocity set-point [rad/s], the latest value is used from the next sample on (used when
    ``reference.profile`` is ``"topic"``). Unstamped on purpose: a set-point is a level held
    until changed; sample-exact references come from the built-in profile (below).
``torque_offset`` (sensor_msgs/JointState, subscribed; reliable, keep last 1000)
    Additive torque at the controller output (excitation / input disturbance, sec. 3.8):
    effort[0] [N m]; ``header.stamp`` = stamp of the sample it belongs to (the ``joint_states``
    stamp). Remap it onto ``excitation/signal`` for closed-loop excitation. Matching of the
    value used at sample k (parameter ``additive_input.synchronous``):

    * ``false``: the latest value received before ``joint_states`` k is applied (held; stamps
      ignored);
    * ``true``: the value *stamped* with sample k's stamp is applied. Values may arrive before
      or after the sample (they are buffered by stamp); when the topic has a publisher and the
      value has not arrived, the computation of sample k waits for it for at most
      ``additive_input.timeout`` s of wall time, then applies 0 and counts a miss (also when a
      newer sample arrives first). In lock-step (the plant waits for the command) the offset
      stamped k is therefore applied at sample k exactly. Values stamped before the current
      sample are dropped (counted stale). The values of one source arrive in stamp order
      (reliable, one publisher), so a sample stamped before the first value received never
      gets one (it was published before the subscription matched, e.g. in a source's first
      burst ``lead_samples`` ahead): such samples apply 0 without waiting and are counted
      ``additive_unsynced``, not as misses. The first sample waits for its value even when the
      graph does not list a source yet (it can lag behind the data by a few hundred ms at
      start-up; in lock-step plant_sim re-sends the unanswered sample 0, which reaches a source
      that matched late, so the loop starts in step with it). If that wait times out without
      any value, there is no source: from then on a sample applies 0 at once (counted
      ``additive_no_source``) unless the graph lists a publisher or a value arrived within the
      timeout. ``additive_applied`` counts the samples that got their own value; ``flexarm
      demo`` and the tests start an experiment once it counts.

``torque_cmd`` (sensor_msgs/JointState, published; reliable ``command_qos()``; overridable at
    start-up like ``~/state``: ``qos_overrides./torque_cmd.publisher.depth``)
    name ``[motor_joint]``, effort[0] = ``u[k] + d[k]`` [N m] (controller output after its
    clamp plus the additive torque, which bypasses the clamp and the anti-windup, as in
    :func:`~flexarm_ros.control.simulate_closed_loop`); ``header.stamp`` = the stamp of the
    ``joint_states`` sample it answers. Watchdog zeros repeat the stamp of the last sample
    received: a real-time drive applies them, a lock-step simulator (waiting for the command
    of a newer sample) ignores them as stale, so a stalled simulator is never advanced by them.
``~/state`` (sensor_msgs/JointState, published; reliable keep-last 1000; start-up parameters
    ``qos_overrides./velocity_controller/state.publisher.depth`` (also ``.history``,
    ``.reliability``) override it, e.g. with a depth that holds a whole test run)
    A labelled per-sample record for bags: ``header.stamp`` = the sample's stamp, ``name`` =
    :data:`STATE_FIELDS`, ``position[i]`` = the value of field i (velocity, effort empty):
    ``reference`` r [rad/s], ``feedback`` y_m [rad/s], ``error`` e = r - y_m [rad/s],
    ``output`` u (clamped) [N m], ``unsaturated_output`` [N m], ``additive_torque`` d [N m],
    ``command`` u + d [N m], ``integral_term`` [N m], ``saturated`` (1/0), ``held`` (1/0),
    ``kp`` [N m s/rad], ``ki`` [N m/rad] (the gains in force at that sample). Every
    ``state.publish_every``-th sample (0 = off) and once at each watchdog trip (that record:
    stamp = the last sample's, reference/feedback/error NaN, outputs 0, ``held`` 1).
``~/status`` (std_msgs/String, published at 2 Hz wall time): JSON counters (samples,
    watchdog trips, held flag, additive applied/misses/stale/unsynced/no-source, rejected
    samples/set-points, ``duplicate_samples``, ``stamp_resets``, ``joint_states_publishers``: more
    than one is a second feedback source, warned about in the log).

A ``joint_states`` sample with the stamp of the last one answered (a lock-step plant re-sends a
sample whose command it did not get) is answered with the same command again, without a second
controller update; a stamp earlier than the last answered one starts a new timeline (restarted
simulator): counted in ``stamp_resets``, buffered offsets dropped.

Timing
------
Event-driven (``timer_rate`` 0, the default and the only mode for lock-step): one controller
update per ``joint_states`` message. ``timer_rate`` > 0 [Hz]: a timer on the node's clock (ROS
time; sim time with ``use_sim_time``) updates with the latest sample, stamped with that sample
(additive input: the latest value). The controller's sample time is ``1/sample_rate`` in both.

Reference (parameter ``reference.profile``): ``"topic"`` (default) uses the latest
``velocity_setpoint``; ``"step"`` is a built-in, sample-aligned test signal (used by the lock-step
tests and the demo's validation): ``r[k] = reference.amplitude`` for samples stamped at or after
``reference.step_time`` (integer nanoseconds: ``stamp >= round(step_time * 1e9)``), 0 before,
i.e. the reference of :func:`~flexarm_ros.control.simulate_step_reference`.
Input disturbance (parameter ``disturbance.profile``): ``"none"`` (default) or ``"step"``, a
built-in, sample-aligned step of ``disturbance.amplitude`` [N m] added to the additive torque d
for samples stamped at or after ``disturbance.step_time`` (the input-disturbance test of
sec. 3.7-3.8; recorded in ``~/state`` as part of ``additive_torque``).

Watchdog: when no encoder sample has arrived for ``watchdog.timeout`` s of wall time since the
last sample was received or answered (armed by the first sample; 0 = off; not while a sample
waits for its synchronous additive input, which has its own timeout; a ``joint_states`` message
without a finite velocity is rejected, counted in ``rejected_samples`` with a throttled warning,
and is no sample for the watchdog: bad feedback is lost feedback), the controller is held
(its state frozen, integrator included), zero torque is published (then again every check
period ``timeout/10`` while tripped), and ``held`` = 1 is reported on ``~/state``, in
``~/status`` and in the log. The next sample releases it: the controller resumes from the
frozen state, as if the held interval were cut out. In lock-step, wall-time stalls of the
simulator longer than the timeout trip it too; that is harmless (nothing is lost).

Parameters
----------
Named like ros2_controllers' ``pid_controller`` where the meaning is the same. All live except
``sample_rate``, ``timer_rate``, ``reference.limit`` and ``stability.*``. Every change is
validated by building the candidate :class:`~flexarm_ros.control.ControllerDesign` from the
current values overlaid with the request (its validation message becomes the rejection reason)
and by the closed-loop poles of the discrete loop on every model plant (unstable -> rejected
with the pole radius and the plant). The model is on by default (``stability.model: family``,
the analytical ROM family); ``none`` turns the check off, an explicit choice warned about in the
log at start-up (an empty value is refused). ``reference.limit`` [rad/s] (default 12 000 rpm,
the motor's maximum speed of Table 1) bounds the set-point: a ``velocity_setpoint`` beyond it is
clamped to it (counted in ``clamped_setpoints``, throttled warning), a ``reference.amplitude``
beyond it is rejected. ``gains.locked`` (read-only, default false) guards the design on a domain where
any process may set parameters: when true, a request that changes any design parameter (gains,
clamps, filters) is rejected unless the same atomic request sets ``gains.unlock`` to the
controller's ``gains.token`` (drawn at start-up, or a shared secret given at launch), which the
tuner reads and sends with its verified gains. Anyone who can read parameters can read the
token too: it stops stray and unaware writers, not an attacker (see the README on SROS2). Accepted design changes are applied
with :meth:`~flexarm_ros.control.VelocityController.set_design` (bumpless), all parameters of
one request together, i.e. P and I set atomically take effect on the same sample (the
parameter services run in the node's executor, between two samples). Integers are accepted for
floating-point parameters (pre-set callback). The stability check costs a few ms per model
plant (eigenvalues of the 30-state loop), during which no sample is processed.

See :meth:`VelocityControllerNode._declare_parameters` for the list.
"""

from __future__ import annotations

import hmac
import json
import math
import secrets
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.control.closed_loop import MARGINAL_TOLERANCE, closed_loop_poles
from flexarm_ros.control.tuning import (
    CONTROLLER_PARAMETERS,
    controller_design_from_parameters,
    family_plants,
)
from flexarm_ros.control.velocity_controller import (
    ANTIWINDUP_STRATEGIES,
    DEFAULT_LOWPASS_FREQUENCY,
    DEFAULT_NOTCH_FREQUENCY,
    DEFAULT_NOTCH_POLE_DAMPING,
    DEFAULT_NOTCH_ZERO_DAMPING,
    ControllerDesign,
    VelocityController,
)
from flexarm_ros.errors import ConfigError, ControlError, FlexarmError
from flexarm_ros.model.plant import Plant, load_plant
from flexarm_ros.nodes._common import (
    MOTOR_JOINT,
    command_qos,
    declare,
    declare_graph_parameters,
    loop_publisher,
    loop_subscription,
    run_node,
    stamp_to_ns,
    warn_same_name,
)
from flexarm_ros.sim.discrete import DiscretePlant

if TYPE_CHECKING:
    from collections.abc import Mapping

__all__ = [
    "DESIGN_PARAMETERS",
    "DISTURBANCE_PROFILES",
    "REFERENCE_PROFILES",
    "STATE_FIELDS",
    "VelocityControllerNode",
    "design_from_parameters",
    "main",
]

#: Labels of ``~/state`` (``name``), in the order of ``position``.
STATE_FIELDS = (
    "reference",
    "feedback",
    "error",
    "output",
    "unsaturated_output",
    "additive_torque",
    "command",
    "integral_term",
    "saturated",
    "held",
    "kp",
    "ki",
)
#: Built-in reference signals (parameter ``reference.profile``).
REFERENCE_PROFILES = ("topic", "step")
#: Built-in input-disturbance signals (parameter ``disturbance.profile``).
DISTURBANCE_PROFILES = ("none", "step")
#: ROS parameter -> ControllerDesign field (filter frequency 0 = filter off): the core's
#: mapping, which the tuner and ``flexarm tune`` read too.
DESIGN_PARAMETERS: Mapping[str, str] = CONTROLLER_PARAMETERS
#: Live parameters validated by VelocityControllerNode._option_reason.
_OPTIONS = ("watchdog.timeout", "additive_input.timeout", "reference.profile",
            "reference.step_time", "reference.amplitude", "disturbance.profile",
            "disturbance.step_time", "disturbance.amplitude", "state.publish_every")
_MAX_BUFFERED_OFFSETS = 10_000
#: Default of ``reference.limit`` [rad/s]: the motor's maximum speed, 12 000 rpm (Table 1).
VELOCITY_LIMIT = 12_000.0 * 2.0 * math.pi / 60.0


def design_from_parameters(values: Mapping[str, Any], sample_rate: float) -> ControllerDesign:
    """Build the controller design from ROS parameter values (see :data:`DESIGN_PARAMETERS`).

    The node's view of :func:`flexarm_ros.control.tuning.controller_design_from_parameters`
    (the one implementation).

    Parameters
    ----------
    values : mapping
        Parameter name -> value for every key of :data:`DESIGN_PARAMETERS`; a filter frequency
        of exactly 0 disables that filter.
    sample_rate : float
        Loop rate [Hz]; the design's sample time is ``1/sample_rate``.

    Raises
    ------
    ConfigError
        If a value is invalid ("Invalid controller parameters: " and the message of
        :class:`ControllerDesign`'s validation).
    """
    return controller_design_from_parameters({**values, "sample_rate": sample_rate})


def _velocity_path(plant: Plant) -> Plant:
    """Return the SISO path torque -> motor_velocity without states that nothing reads.

    A state whose column is zero in both A and C (e.g. the rigid-body angle seen from the
    velocity output) is unobservable and decoupled; removing it leaves the transfer function
    unchanged exactly. (Python-control's ``minreal`` misses this integrator on some members.)
    """
    siso = plant.select(outputs=["motor_velocity"], inputs=["torque"])
    keep = [j for j in range(siso.n_states) if np.any(siso.A[:, j]) or np.any(siso.C[:, j])]
    return Plant(
        siso.A[np.ix_(keep, keep)],
        siso.B[keep],
        siso.C[:, keep],
        siso.D,
        input_names=siso.input_names,
        output_names=siso.output_names,
        state_names=tuple(siso.state_names[j] for j in keep),
        metadata=dict(siso.metadata),
    )


class VelocityControllerNode(Node):
    """Thin ROS adapter around :class:`flexarm_ros.control.VelocityController`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("velocity_controller", **kwargs)
        self._declare_parameters()
        self.sample_rate = float(self._param("sample_rate"))
        self.setpoint_limit = float(self._param("reference.limit"))
        design = design_from_parameters(self._design_values(), self.sample_rate)
        self._models = self._load_models(design.dt)
        reason = self._stability_reason(design)
        if reason is not None:
            raise ConfigError(reason)
        for name in _OPTIONS:
            reason = self._option_reason(name, self._param(name))
            if reason is not None:
                raise ConfigError(reason)
        self.controller = VelocityController(design)
        self._read_options()
        self._init_state()
        self._init_interfaces()
        mode = "event-driven" if self.event_driven else f"timer {self._param('timer_rate'):g} Hz"
        models = f"{len(self._models)} model plant(s)" if self._models else "no model"
        if not self._models:
            self.get_logger().warning(
                "stability check OFF (stability.model: none): gain changes are checked for "
                "valid values only, not against a model of the plant"
            )
        self.get_logger().info(
            f"velocity_controller: {mode}, sample rate {self.sample_rate:g} Hz, "
            f"kp {design.kp!r}, ki {design.ki!r}, stability check against {models}"
        )

    def _init_state(self) -> None:
        """Set the counters and the per-sample state."""
        self.samples = 0
        self.rejected_samples = 0
        self.rejected_setpoints = 0
        self.clamped_setpoints = 0
        self.additive_misses = 0
        self.additive_stale = 0
        self.additive_unsynced = 0
        self.additive_no_source = 0
        self.additive_applied = 0
        self.rejected_offsets = 0
        self.duplicate_samples = 0
        self.stamp_resets = 0
        self.watchdog_trips = 0
        self._setpoint = 0.0
        self._offset_latest = 0.0
        self._offsets: dict[int, float] = {}
        self._first_offset_ns: int | None = None  # stamp of the first synchronous value received
        self._last_offset_wall: float | None = None  # wall time of the last value received
        self._assume_source = True  # wait for the first sample's value (see _source_present)
        self._last_done_ns = -1
        self._last_command = 0.0  # torque_cmd of the sample stamped _last_done_ns
        self._pending: tuple[Time, int, float, float] | None = None  # stamp, ns, y, wall t
        self._latest: tuple[Time, int, float] | None = None  # timer mode: stamp, ns, y
        self._last_sample_wall: float | None = None
        self._last_stamp = Time()  # stamp of the last sample received
        self._tripped = False
        self._tripped_at = 0.0
        self._state_counter = 0

    def _init_interfaces(self) -> None:
        """Create the publishers, subscriptions, parameter callbacks and timers."""
        self._cmd = JointState()
        self._cmd.name = [MOTOR_JOINT]
        self._state = JointState()
        self._state.name = list(STATE_FIELDS)
        self._pub_cmd = loop_publisher(self, JointState, "torque_cmd", self.timing_mode)
        state_qos = QoSProfile(  # deep: a recorder may lag a few 100 ms behind a 5 kHz loop
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
        )
        # qos_overrides./<node>/state.publisher.depth (start-up parameter; also torque_cmd's): a
        # history that holds a whole run, for a reader that must get every record (a keep-last
        # writer drops the oldest unacknowledged samples).
        self._pub_state = self.create_publisher(
            JointState, "~/state", state_qos,
            qos_overriding_options=QoSOverridingOptions.with_default_policies(),
        )
        self._pub_status = self.create_publisher(String, "~/status", 10)
        joint_sub = loop_subscription(self, JointState, "joint_states", self._on_joint_states,
                                      self.timing_mode)
        self._joint_topic = joint_sub.topic_name
        warn_same_name(self)
        self.create_subscription(Float64, "velocity_setpoint", self._on_setpoint, command_qos())
        # Deep history: a synchronous source publishes values ahead of their samples (the
        # excitation's lead_samples, in a burst at its first sample); keep-last 10 would drop
        # all but the newest of a burst.
        offset_sub = loop_subscription(self, JointState, "torque_offset", self._on_offset,
                                       self.timing_mode)
        # The resolved (remapped) name: count_publishers() does not apply remap rules.
        self._offset_topic = offset_sub.topic_name

        self.add_pre_set_parameters_callback(self._pre_set_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)

        steady = Clock(clock_type=ClockType.STEADY_TIME)  # wall time, also under sim time
        self._watchdog_timer = self.create_timer(
            self._watchdog_period(), self._watchdog_check, clock=steady
        )
        self._wait_timer = self.create_timer(
            self._wait_period(), self._check_pending, clock=steady
        )
        self.create_timer(0.5, self._publish_status, clock=steady)
        timer_rate = float(self._param("timer_rate"))
        self.event_driven = timer_rate == 0.0
        if not self.event_driven:
            self.create_timer(1.0 / timer_rate, self._on_timer)  # the node's (ROS) clock

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Declare every parameter (SI units; frequencies in rad/s unless named ``_rate``)."""
        self.timing_mode, _ = declare_graph_parameters(self)  # timing_mode, sample_rate
        declare(self, "timer_rate", 0.0,
                "Own update timer [Hz] on the node's clock; 0 = event-driven on joint_states.",
                read_only=True, low=0.0, high=1e6)
        declare(self, "gains.p", 0.15, "Proportional gain kp [N m s/rad], >= 0.")
        declare(self, "gains.i", 0.3, "Integral gain ki [N m/rad], >= 0.")
        declare(self, "gains.u_clamp_max", math.inf,
                "Upper clamp of the controller output [N m] (.inf = none).")
        declare(self, "gains.u_clamp_min", -math.inf,
                "Lower clamp of the controller output [N m] (-.inf = none).")
        declare(self, "gains.locked", False,
                "True: every design change (gains, filters) is rejected unless the same atomic "
                "request carries gains.unlock = gains.token (the tuner sends it).",
                read_only=True)
        declare(self, "gains.token", secrets.token_hex(16),
                "Token of a locked controller (drawn at start-up unless given, e.g. a shared "
                "secret); read by the tuner.", read_only=True)
        declare(self, "gains.unlock", "",
                "Carries gains.token in a design change of a locked controller.")
        declare(self, "gains.antiwindup_strategy", "none",
                f"Anti-windup: one of {', '.join(ANTIWINDUP_STRATEGIES)}.")
        declare(self, "gains.tracking_time_constant", 0.0,
                "Back-calculation tracking time constant Tt [s]; 0 = max(kp/ki, 10 T).")
        declare(self, "notch.frequency", DEFAULT_NOTCH_FREQUENCY,
                "Notch centre frequency [rad/s], below 0.9 pi sample_rate; 0 = no notch.")
        declare(self, "notch.zero_damping", DEFAULT_NOTCH_ZERO_DAMPING,
                "Notch zero damping, 0 <= zeta_z < notch.pole_damping (depth zeta_z/zeta_p).")
        declare(self, "notch.pole_damping", DEFAULT_NOTCH_POLE_DAMPING,
                "Notch pole damping zeta_p > 0 (width 2 zeta_p omega_n).")
        declare(self, "lowpass.frequency", DEFAULT_LOWPASS_FREQUENCY,
                "Butterworth low-pass frequency [rad/s], below 0.9 pi sample_rate; 0 = none.")
        declare(self, "stability.model", "family",
                "Model for the stability check of gain changes: 'family' = the analytical ROM "
                "family (installed config/arm.yaml, model block of config/plant_sim.yaml, every "
                "grid position), else an NPZ plant file; 'none' = no check (logged).",
                read_only=True)
        declare(self, "stability.margin", 0.0,
                "Required margin: every loop pole |z| < 1 - margin, in [0, 1).", read_only=True,
                low=0.0, high=0.999999)
        declare(self, "watchdog.timeout", 0.1,
                "Wall time without encoder samples before zero torque is commanded [s]; 0 = off.")
        declare(self, "additive_input.synchronous", False,
                "Apply the torque_offset stamped with each sample (true) or the latest (false).")
        declare(self, "additive_input.timeout", 0.1,
                "Synchronous mode: wall time to wait for a sample's torque_offset [s], > 0.")
        declare(self, "reference.limit", VELOCITY_LIMIT,
                "Largest |set-point| [rad/s]: velocity_setpoint beyond is clamped (counted, "
                "warned), a step amplitude beyond is rejected; default 12 000 rpm (Table 1).",
                read_only=True, low=1e-9, high=1e9)
        declare(self, "reference.profile", "topic",
                "Reference: 'topic' (velocity_setpoint) or 'step' (built-in test signal).")
        declare(self, "reference.step_time", 0.0,
                "Step profile: samples stamped at or after this time get the step [s].")
        declare(self, "reference.amplitude", 0.0, "Step profile: step height [rad/s].")
        declare(self, "disturbance.profile", "none",
                "Built-in input disturbance: 'none' or 'step' (added to the additive torque).")
        declare(self, "disturbance.step_time", 0.0,
                "Disturbance step: samples stamped at or after this time get it [s].")
        declare(self, "disturbance.amplitude", 0.0, "Disturbance step: height [N m].")
        declare(self, "state.publish_every", 1,
                "Publish ~/state every N-th sample; 0 = never.", low=0, high=1_000_000)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _design_values(self, overlay: Mapping[str, Any] | None = None) -> dict[str, Any]:
        values = {name: self._param(name) for name in DESIGN_PARAMETERS}
        if overlay:
            values.update({k: v for k, v in overlay.items() if k in values})
        return values

    def _read_options(self) -> None:
        self.watchdog_timeout = float(self._param("watchdog.timeout"))
        self.synchronous = bool(self._param("additive_input.synchronous"))
        self.additive_timeout = float(self._param("additive_input.timeout"))
        self.profile = str(self._param("reference.profile"))
        self._step_ns = round(float(self._param("reference.step_time")) * 1e9)
        self._amplitude = float(self._param("reference.amplitude"))
        self.disturbance_profile = str(self._param("disturbance.profile"))
        self._dist_ns = round(float(self._param("disturbance.step_time")) * 1e9)
        self._dist_amplitude = float(self._param("disturbance.amplitude"))
        self.publish_every = int(self._param("state.publish_every"))

    def _load_models(self, dt: float) -> list[tuple[str, DiscretePlant]]:
        """Return the model plants of the stability check, discretised at the loop rate."""
        spec = str(self._param("stability.model"))
        if spec == "none":
            return []
        if not spec:
            msg = (
                "Parameter stability.model is empty: name the model of the gain check "
                "('family' or an NPZ plant file), or turn the check off explicitly with 'none'."
            )
            raise ConfigError(msg)
        plants: list[tuple[str, Plant]] = []
        if spec == "family":
            plants = [
                (f"the ROM at load position {plant.metadata['load_position']!r} m", plant)
                for plant in family_plants(default_config_path("plant_sim.yaml"))
            ]
        else:
            plants = [(f"the plant file {spec!r}", load_plant(spec))]
        try:
            return [(label, DiscretePlant(_velocity_path(p), dt)) for label, p in plants]
        except FlexarmError as err:
            msg = f"Parameter stability.model = {spec!r} gives an unusable plant: {err}"
            raise ConfigError(msg) from err

    def _stability_reason(self, design: ControllerDesign) -> str | None:
        """Return why ``design`` leaves the loop unstable on a model plant (None if stable)."""
        limit = 1.0 - float(self._param("stability.margin")) - MARGINAL_TOLERANCE
        for label, plant in self._models:
            # The decoupled hidden states were removed by _velocity_path: every pole counts.
            poles = closed_loop_poles(plant, design, include_hidden=True)
            radius = float(np.max(np.abs(poles))) if poles.size else 0.0
            if not radius < limit:
                return (
                    f"Gains kp = {design.kp!r}, ki = {design.ki!r} (with the filters requested) "
                    f"leave the loop unstable on {label}: largest closed-loop pole "
                    f"|z| = {radius:.9g}, required < {limit:.9g}."
                )
        return None

    def _pre_set_parameters(self, params: list[Parameter]) -> list[Parameter]:
        """Accept integers for the floating-point parameters (``gains.p:=1``)."""
        out = []
        for param in params:
            current = self.get_parameter(param.name) if self.has_parameter(param.name) else None
            if (
                current is not None
                and current.type_ == Parameter.Type.DOUBLE
                and param.type_ == Parameter.Type.INTEGER
            ):
                out.append(Parameter(param.name, Parameter.Type.DOUBLE, float(param.value)))
            else:
                out.append(param)
        return out

    def _option_reason(self, name: str, value: Any) -> str | None:
        """Return why ``value`` is invalid for a non-design live parameter (None if valid)."""
        if name in ("watchdog.timeout", "reference.step_time", "reference.amplitude",
                    "additive_input.timeout", "disturbance.step_time",
                    "disturbance.amplitude") and not math.isfinite(value):
            return f"Parameter {name} must be finite, got {value!r}."
        if name == "watchdog.timeout" and value < 0.0:
            return f"Parameter watchdog.timeout must be >= 0 s (0 = off), got {value!r}."
        if name == "additive_input.timeout" and not value > 0.0:
            return f"Parameter additive_input.timeout must be > 0 s, got {value!r}."
        if name == "reference.profile" and value not in REFERENCE_PROFILES:
            return (
                f"Parameter reference.profile must be one of {REFERENCE_PROFILES!r}, "
                f"got {value!r}."
            )
        if name == "disturbance.profile" and value not in DISTURBANCE_PROFILES:
            return (
                f"Parameter disturbance.profile must be one of {DISTURBANCE_PROFILES!r}, "
                f"got {value!r}."
            )
        if name == "reference.amplitude" and abs(value) > self.setpoint_limit:
            return (
                f"Parameter reference.amplitude = {value!r} rad/s exceeds reference.limit = "
                f"{self.setpoint_limit!r} rad/s."
            )
        if name == "state.publish_every" and value < 0:
            return f"Parameter state.publish_every must be >= 0, got {value!r}."
        return None

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only: the lock, the candidate design and options; nothing changes here."""
        request = {p.name: p.value for p in params}
        reason = self._lock_reason(request)
        if reason is not None:
            self.get_logger().warning(reason, throttle_duration_sec=1.0)
            return SetParametersResult(successful=False, reason=reason)
        for name, value in request.items():
            reason = self._option_reason(name, value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        if not any(name in DESIGN_PARAMETERS for name in request):
            return SetParametersResult(successful=True)
        asked = ", ".join(f"{name} = {value!r}" for name, value in request.items())
        try:
            candidate = design_from_parameters(self._design_values(request), self.sample_rate)
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=f"Rejected {asked}: {err}")
        reason = self._stability_reason(candidate)
        if reason is not None:
            return SetParametersResult(successful=False, reason=f"Rejected {asked}: {reason}")
        return SetParametersResult(successful=True)

    def _lock_reason(self, request: Mapping[str, Any]) -> str | None:
        """Why a request is refused by ``gains.locked`` (None if it may go on)."""
        changes = sorted(name for name in request if name in DESIGN_PARAMETERS)
        if not changes or not bool(self._param("gains.locked")):
            return None
        token = str(self._param("gains.token"))
        if hmac.compare_digest(str(request.get("gains.unlock", "")), token):
            return None
        return (
            f"Rejected {', '.join(changes)}: the design is locked (gains.locked: true); a change "
            "must carry gains.unlock = the controller's gains.token in the same atomic request "
            "(the tuner's verified request does)."
        )

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        """Apply the accepted request (all its parameters at once, before the next sample)."""
        names = {p.name for p in params}
        if names & DESIGN_PARAMETERS.keys():
            design = design_from_parameters(self._design_values(), self.sample_rate)
            self.controller.set_design(design, bumpless=True)
            self.get_logger().info(
                f"design changed ({', '.join(sorted(names))}): kp {design.kp!r}, ki {design.ki!r}"
            )
        old_timeout = self.watchdog_timeout
        self._read_options()
        if self.watchdog_timeout != old_timeout:
            self._watchdog_timer.timer_period_ns = round(self._watchdog_period() * 1e9)
        if "additive_input.timeout" in names:
            self._wait_timer.timer_period_ns = round(self._wait_period() * 1e9)

    def _watchdog_period(self) -> float:
        timeout = float(self._param("watchdog.timeout"))
        return min(max(timeout / 10.0, 1e-3), 0.1) if timeout > 0.0 else 0.1

    def _wait_period(self) -> float:
        return min(max(float(self._param("additive_input.timeout")) / 10.0, 1e-3), 0.1)

    # ----------------------------------------------------------------- inputs
    def _on_setpoint(self, msg: Float64) -> None:
        value = float(msg.data)
        if not math.isfinite(value):
            self.rejected_setpoints += 1
            self.get_logger().warning(f"velocity_setpoint {value!r} is not finite: ignored")
            return
        limit = self.setpoint_limit
        if abs(value) > limit:
            self.clamped_setpoints += 1
            self.get_logger().warning(
                f"velocity_setpoint {value!r} rad/s beyond reference.limit {limit!r} rad/s: "
                "clamped", throttle_duration_sec=1.0,
            )
            value = math.copysign(limit, value)
        self._setpoint = value

    def _on_offset(self, msg: JointState) -> None:
        if not msg.effort or not math.isfinite(msg.effort[0]):
            self.rejected_offsets += 1
            return
        value = float(msg.effort[0])
        self._offset_latest = value
        if not self.synchronous:
            return
        ns = stamp_to_ns(msg.header.stamp)
        self._last_offset_wall = time.monotonic()
        if self._first_offset_ns is None:
            self._first_offset_ns = ns
        if ns <= self._last_done_ns:
            self.additive_stale += 1
            return
        if len(self._offsets) >= _MAX_BUFFERED_OFFSETS:
            self._offsets.pop(next(iter(self._offsets)))
        self._offsets[ns] = value
        pending = self._pending
        if pending is not None and pending[1] == ns:
            self._pending = None
            self._complete(pending[0], ns, pending[2], self._offsets.pop(ns))

    def _on_joint_states(self, msg: JointState) -> None:
        if not msg.velocity or not math.isfinite(msg.velocity[0]):
            # A rejected sample is no sample: it neither refreshes nor releases the watchdog,
            # so a stream of bad feedback ends in zero torque within watchdog.timeout.
            self.rejected_samples += 1
            self.get_logger().warning(
                f"joint_states without a finite velocity[0] ({list(msg.velocity)[:1]!r}): "
                "sample rejected, counted as no sample by the watchdog",
                throttle_duration_sec=1.0,
            )
            return
        self._last_sample_wall = time.monotonic()
        if self._tripped:
            self._resume()
        stamp = msg.header.stamp
        self._last_stamp = stamp
        ns = stamp_to_ns(stamp)
        y = float(msg.velocity[0])
        if not self.event_driven:
            self._latest = (stamp, ns, y)
            return
        pending = self._pending
        if pending is not None:
            if ns == pending[1]:  # the same sample again (re-sent): keep waiting for its offset
                self.duplicate_samples += 1
                return
            self._expire_pending()  # a newer sample overtakes the one waiting for its offset
        if ns == self._last_done_ns:
            # The same sample again: a lock-step plant re-sends a sample whose command it did
            # not receive. Answer it with the same command; the controller is not updated twice.
            self.duplicate_samples += 1
            self._publish_command(stamp, self._last_command)
            return
        if ns < self._last_done_ns:
            # Time went back (a restarted simulator or a replay): a new timeline. Buffered
            # offsets belong to the old one.
            self.stamp_resets += 1
            self.get_logger().warning(
                f"sample stamped {ns * 1e-9:.6f} s after {self._last_done_ns * 1e-9:.6f} s: "
                "stamps went back (source restarted?); synchronous offsets start afresh"
            )
            self._last_done_ns = -1
            self._offsets.clear()
            self._first_offset_ns = None
        if not self.synchronous:
            self._complete(stamp, ns, y, self._offset_latest)
            return
        offset = self._offsets.pop(ns, None)
        if offset is not None:
            self.additive_applied += 1
            self._complete(stamp, ns, y, offset)
        elif not self._source_present():
            self.additive_no_source += 1
            self._complete(stamp, ns, y, 0.0)
        elif self._first_offset_ns is None or ns >= self._first_offset_ns:
            self._pending = (stamp, ns, y, time.monotonic())
        else:
            # The source's first value to arrive is stamped later than this sample: the values
            # of one source arrive in order, so this one was published before the subscription
            # matched and never comes.
            self.additive_unsynced += 1
            self._complete(stamp, ns, y, 0.0)

    def _source_present(self) -> bool:
        """A synchronous source is assumed to exist: until a first wait has timed out without
        any value, when a value arrived within the last ``additive_input.timeout``, or when the
        graph lists a publisher of the offset topic (at start-up values can arrive before the
        graph lists their publisher, so the graph alone would let the loop run ahead)."""
        if self._assume_source:
            return True
        last = self._last_offset_wall
        if last is not None and time.monotonic() - last < self.additive_timeout:
            return True
        return self.count_publishers(self._offset_topic) > 0

    def _check_pending(self) -> None:
        pending = self._pending
        if pending is not None and time.monotonic() - pending[3] >= self.additive_timeout:
            self._expire_pending()

    def _expire_pending(self) -> None:
        pending = self._pending
        if pending is None:
            return
        self._pending = None
        self.additive_misses += 1
        if self._first_offset_ns is None:
            self._assume_source = False  # no value came at all: rely on the graph from now on
        self.get_logger().warning(
            f"no torque_offset for the sample stamped {pending[1] * 1e-9:.6f} s: 0 applied",
            throttle_duration_sec=1.0,
        )
        self._complete(pending[0], pending[1], pending[2], 0.0)

    def _on_timer(self) -> None:
        latest = self._latest
        if latest is None or self._tripped:
            return
        self._complete(latest[0], latest[1], latest[2], self._offset_latest)

    # ----------------------------------------------------------------- output
    def _reference(self, ns: int) -> float:
        if self.profile == "step":
            return self._amplitude if ns >= self._step_ns else 0.0
        return self._setpoint

    def _complete(self, stamp: Time, ns: int, y: float, offset: float) -> None:
        """One controller sample: update, publish the command and (maybe) the state."""
        ctrl = self.controller
        r = self._reference(ns)
        e = r - y
        try:
            u = ctrl.update(e)
        except ControlError as err:
            self.rejected_samples += 1
            self.get_logger().error(f"sample skipped: {err}", throttle_duration_sec=1.0)
            return
        self._last_done_ns = max(self._last_done_ns, ns)
        if self._offsets:  # drop buffered offsets of samples already done
            for key in [k for k in self._offsets if k <= ns]:
                del self._offsets[key]
        if self.disturbance_profile == "step" and ns >= self._dist_ns:
            offset += self._dist_amplitude
        command = u + offset
        self._last_command = command
        self.samples += 1
        if self.event_driven:  # (in lock-step the next sample comes after this answer)
            self._last_sample_wall = time.monotonic()
        self._publish_command(stamp, command)
        every = self.publish_every
        if every:
            self._state_counter += 1
            if self._state_counter >= every:
                self._state_counter = 0
                self._publish_state(
                    stamp, r, y, e, u, ctrl.last_unsaturated_output, offset, command
                )

    def _publish_state(
        self, stamp: Time, r: float, y: float, e: float, u: float, unsat: float,
        offset: float, command: float,
    ) -> None:
        ctrl = self.controller
        design = ctrl.design
        msg = self._state
        msg.header.stamp = stamp
        msg.position = [
            r, y, e, u, unsat, offset, command, ctrl.integral_term,
            1.0 if ctrl.saturated else 0.0, 1.0 if ctrl.held else 0.0, design.kp, design.ki,
        ]
        self._pub_state.publish(msg)

    # --------------------------------------------------------------- watchdog
    def _watchdog_check(self) -> None:
        timeout = self.watchdog_timeout
        last = self._last_sample_wall
        if timeout <= 0.0 or last is None or self._pending is not None:
            return  # off, not armed yet, or a sample is waiting for its additive input
        if not self._tripped:
            silent = time.monotonic() - last
            if silent < timeout:
                return
            self._tripped = True
            self._tripped_at = time.monotonic()
            self.watchdog_trips += 1
            self.controller.hold()
            self.get_logger().warning(
                f"watchdog: no encoder sample for {silent:.3f} s (timeout {timeout:g} s): "
                "zero torque commanded, controller held"
            )
            stamp = self._publish_zero()
            self._publish_state(stamp, math.nan, math.nan, math.nan, 0.0, 0.0, 0.0, 0.0)
            return
        self._publish_zero()  # keep commanding zero while tripped

    def _publish_zero(self) -> Time:
        stamp = self._last_stamp
        self._publish_command(stamp, 0.0)
        return stamp

    def _publish_command(self, stamp: Time, torque: float) -> None:
        """``torque_cmd``: ``torque`` [N m] stamped with the sample it answers."""
        cmd = self._cmd
        cmd.header.stamp = stamp
        cmd.effort = [torque]
        self._pub_cmd.publish(cmd)

    def _resume(self) -> None:
        self._tripped = False
        self.controller.release()
        self.get_logger().info(
            f"watchdog: encoder samples back after {time.monotonic() - self._tripped_at:.3f} s "
            "of hold: controller released"
        )

    def _publish_status(self) -> None:
        sources = self.count_publishers(self._joint_topic)
        if sources > 1:  # two feedback sources: their samples mix into one loop
            self.get_logger().warning(
                f"{sources} publishers on {self._joint_topic}: a second feedback source mixes "
                "its samples into the loop", throttle_duration_sec=5.0,
            )
        status = {
            "joint_states_publishers": sources,
            "samples": self.samples,
            "held": self._tripped,
            "watchdog_trips": self.watchdog_trips,
            "additive_misses": self.additive_misses,
            "additive_stale": self.additive_stale,
            "additive_unsynced": self.additive_unsynced,
            "additive_no_source": self.additive_no_source,
            "additive_applied": self.additive_applied,
            "duplicate_samples": self.duplicate_samples,
            "stamp_resets": self.stamp_resets,
            "rejected_offsets": self.rejected_offsets,
            "rejected_samples": self.rejected_samples,
            "rejected_setpoints": self.rejected_setpoints,
            "clamped_setpoints": self.clamped_setpoints,
            "kp": self.controller.design.kp,
            "ki": self.controller.design.ki,
        }
        self._pub_status.publish(String(data=json.dumps(status)))


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros velocity_controller``."""
    run_node(VelocityControllerNode, "velocity_controller", args)


if __name__ == "__main__":
    main()
