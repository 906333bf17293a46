"""ROS 2 node ``excitation``: the periodic multisine of eq. (20), played sample-synchronously.

A thin adapter around :func:`flexarm_ros.ident.design_multisine` and
:meth:`flexarm_ros.ident.MultisineDesign.sample`. The node has no timer of its own: it is driven
by the encoder stream ``joint_states``, so every excitation value belongs to one encoder sample
and the period boundaries are exact and known to the estimator. Encoder sample ``k`` is the one
stamped ``k T`` (``k = round(stamp / T)``, ``T = 1 / sample_rate``); an experiment started at
sample ``k0`` gives sample ``k`` the value ``design.sample(k - k0)`` for
``k0 <= k < k0 + (transient_periods + periods) N`` and 0 outside.

Topics (all relative, SI units)
-------------------------------
``joint_states`` (sensor_msgs/JointState, subscribed; reliable in lock-step, best effort in real
    time: :func:`flexarm_ros.io.loop_topics.loop_qos` of ``timing_mode``)
    Only ``header.stamp`` is used: it defines the sample index ``k``. Repeated stamps and stamps
    off the sample grid are counted and not used as new samples; a repeat of the last sample
    (plant_sim re-sends an unanswered sample 0 at start-up) publishes the values sent on its
    first receipt once more (counted ``republished``): they may have gone out before the
    controller's subscription matched, and the loop waits for them. When a
    sample arrives after the values up to it were due (the encoder ran ahead by more than
    ``lead_samples``), the values of the samples skipped are not published at all (counted as
    ``late_samples``): they were not applied in time, and a gap tells the estimator so. In
    ``timing_mode: real_time`` they are published late (still counted): there the controller
    applies the latest value (``additive_input.synchronous: false``), the estimator divides by
    the measured torque, and the value is the reference of its sample all the same.
``excitation/signal`` (sensor_msgs/JointState, published; reliable, keep last 1000; start-up
    parameters ``qos_overrides./excitation/signal.publisher.depth`` etc. override it)
    One message per encoder sample, stamped with that sample's stamp ``k T``: ``name =
    ['excitation']``, ``effort[0]`` = the excitation value [N m for ``torque``, rad/s for
    ``velocity_setpoint``], ``position[0]`` = the experiment's sample index ``n = k - k0`` (so
    ``effort[0] == design.sample(n)``) while an experiment runs; outside an experiment
    ``effort = [0.0]`` and ``position`` is empty (``publish_idle``). The value of sample ``k``
    is published ``lead_samples`` samples ahead, on receipt of sample ``k - lead_samples``
    (at least on receipt of sample ``k`` itself): velocity_controller in synchronous mode
    (``additive_input.synchronous: true``, ``torque_offset`` remapped onto
    ``excitation/signal``) buffers values by stamp and adds the one stamped ``k`` to its
    command for sample ``k``, so in lock-step it never waits.
``velocity_setpoint`` (std_msgs/Float64, published with ``injection: velocity_setpoint``)
    The controller's reference input [rad/s]: the value of sample ``k + 1`` is published on
    receipt of sample ``k``. The controller's set-point is unstamped ("the latest value is used
    from the next sample on"), so the sample where it takes effect depends on delivery order
    (``k + 1`` when it arrives before ``joint_states`` ``k + 1``). The estimator divides by the
    stamped ``excitation/signal`` (``P = S_yr / S_ur``), which is insensitive to a constant
    offset of the reference by whole samples but not to jitter. Do not remap the controller's
    ``torque_offset`` onto ``excitation/signal`` in this mode.
``excitation/design`` (std_msgs/String, published; reliable, transient local, depth 1)
    The design as :meth:`~flexarm_ros.ident.MultisineDesign.to_json` (readable by
    :meth:`~flexarm_ros.ident.MultisineDesign.from_json`), extended by the key ``experiment``:
    ``{"run", "injection", "periods", "transient_periods", "start_index" (k0),
    "start_time" (k0 T [s]), "total_samples", "lead_samples"}``. Published (latched) on every
    start, once ``k0`` is known, so late joiners and a bag recorder get it.
``~/status`` (std_msgs/String, published at 2 Hz and on every change of state and period)
    JSON: ``state`` (``idle`` | ``running`` | ``done`` | ``stopped``), ``running``, ``done``,
    ``run``, ``start_index``, ``period_index`` (of the last published value), ``periods_total``,
    ``samples`` (values of the experiment published), ``last_sample``, ``injection``, counters
    ``duplicate_samples``, ``off_grid_samples``, ``late_samples``, ``republished``.

Services
--------
``~/start`` (std_srvs/Trigger): start an experiment at the first sample whose value is not yet
published (recomputing the design first if a design parameter changed: seconds with
crest-factor phases). Refused while one runs. ``~/stop`` (std_srvs/Trigger): end the running
experiment after the values already published.

Parameters: see :meth:`ExcitationNode._declare_parameters`. The design parameters can be
changed while no experiment runs; they take effect at the next start.
"""

from __future__ import annotations

import json
import time
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from flexarm_ros.errors import ConfigError, FlexarmError, IdentificationError
from flexarm_ros.ident import MultisineDesign, design_multisine, select_lines
from flexarm_ros.io.loop_topics import TimingMode, sample_stamp_ns
from flexarm_ros.nodes._common import (
    command_qos,
    declare,
    declare_graph_parameters,
    loop_publisher,
    loop_subscription,
    run_node,
    stamp_to_ns,
)

__all__ = [
    "DESIGN_PARAMETERS",
    "EXCITATION_NAME",
    "INJECTIONS",
    "ExcitationNode",
    "design_from_parameters",
    "design_qos",
    "main",
]

#: ``name[0]`` of every ``excitation/signal`` message.
EXCITATION_NAME = "excitation"
#: Injection points (parameter ``injection``) -> (signal name, unit) of the design.
INJECTIONS: dict[str, tuple[str, str]] = {
    "torque": ("torque", "N m"),
    "velocity_setpoint": ("velocity", "rad/s"),
}
#: Parameters that define the design (changing one recomputes it at the next start).
DESIGN_PARAMETERS = (
    "sample_rate", "injection", "band_hz", "period_samples", "spacing", "line_step",
    "lines_per_decade", "group_size", "phases", "rms", "peak", "seed", "design_file",
)
_SPACINGS = ("linear", "log", "odd", "random_odd")
_PHASES = ("crest_factor", "schroeder", "random")


def design_qos() -> QoSProfile:
    """QoS of ``excitation/design``: reliable, transient local (latched), keep last 1."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def design_from_parameters(values: dict[str, Any]) -> MultisineDesign:
    """The multisine design of the node's parameter values.

    Parameters
    ----------
    values : dict
        Parameter name -> value for every name of :data:`DESIGN_PARAMETERS`. ``rms`` and
        ``peak`` of 0 mean "no limit" (at least one must be > 0); ``design_file`` non-empty
        reads a JSON design (:meth:`MultisineDesign.to_json`) instead of designing one, and its
        sample rate must equal ``sample_rate``.

    Returns
    -------
    MultisineDesign
        Eq. (20) of Goubej et al. (2021); ``signal_name``/``unit`` follow ``injection``.

    Raises
    ------
    IdentificationError
        If a value is invalid (the message names it).
    ConfigError
        If ``injection`` is unknown or the design file cannot be read.
    """
    injection = str(values["injection"])
    if injection not in INJECTIONS:
        msg = f"Parameter injection must be one of {tuple(INJECTIONS)!r}, got {injection!r}."
        raise ConfigError(msg)
    signal_name, unit = INJECTIONS[injection]
    fs = float(values["sample_rate"])
    path = str(values["design_file"])
    if path:
        try:
            with open(path, encoding="utf-8") as fh:  # noqa: PTH123 - one small text file
                text = fh.read()
        except OSError as err:
            msg = f"Parameter design_file = {path!r} cannot be read: {err}."
            raise ConfigError(msg) from err
        design = MultisineDesign.from_json(text)
        if design.sample_rate != fs:
            msg = (
                f"The design file {path!r} is for sample_rate={design.sample_rate!r} Hz, the "
                f"node runs at sample_rate={fs!r} Hz."
            )
            raise IdentificationError(msg)
        return design
    rms = float(values["rms"])
    peak = float(values["peak"])
    if rms < 0.0 or peak < 0.0 or (rms == 0.0 and peak == 0.0):
        msg = (
            f"Parameters rms={rms!r} and peak={peak!r}: give a positive RMS and/or peak limit "
            "(0 = no limit of that kind)."
        )
        raise IdentificationError(msg)
    return design_multisine(
        sample_rate=fs,
        band_hz=_band(values["band_hz"]),
        period_samples=int(values["period_samples"]),
        spacing=str(values["spacing"]),  # type: ignore[arg-type]
        line_step=int(values["line_step"]),
        lines_per_decade=float(values["lines_per_decade"]),
        group_size=int(values["group_size"]),
        phases=str(values["phases"]),  # type: ignore[arg-type]
        rms=rms or None,
        peak=peak or None,
        seed=int(values["seed"]),
        signal_name=signal_name,
        unit=unit,
    )


def _band(value: Any) -> tuple[float, float]:
    band = [float(v) for v in value]
    if len(band) != 2:
        msg = f"Parameter band_hz must be [f_lo, f_hi] in Hz, got {list(value)!r}."
        raise IdentificationError(msg)
    return band[0], band[1]


def _check_cheaply(values: dict[str, Any]) -> None:
    """Validate design parameters without computing the phases (fast, for parameter changes)."""
    if str(values["injection"]) not in INJECTIONS:
        msg = (
            f"Parameter injection must be one of {tuple(INJECTIONS)!r}, "
            f"got {values['injection']!r}."
        )
        raise ConfigError(msg)
    if str(values["design_file"]):
        return
    if str(values["phases"]) not in _PHASES:
        msg = f"Parameter phases must be one of {_PHASES!r}, got {values['phases']!r}."
        raise IdentificationError(msg)
    if str(values["spacing"]) not in _SPACINGS:
        msg = f"Parameter spacing must be one of {_SPACINGS!r}, got {values['spacing']!r}."
        raise IdentificationError(msg)
    rms, peak = float(values["rms"]), float(values["peak"])
    if rms < 0.0 or peak < 0.0 or (rms == 0.0 and peak == 0.0):
        msg = f"Parameters rms={rms!r} and peak={peak!r}: give a positive RMS and/or peak limit."
        raise IdentificationError(msg)
    select_lines(
        sample_rate=float(values["sample_rate"]),
        period_samples=int(values["period_samples"]),
        band_hz=_band(values["band_hz"]),
        spacing=str(values["spacing"]),  # type: ignore[arg-type]
        line_step=int(values["line_step"]),
        lines_per_decade=float(values["lines_per_decade"]),
        group_size=int(values["group_size"]),
        seed=int(values["seed"]),
    )


class ExcitationNode(Node):
    """Thin ROS adapter that plays a :class:`~flexarm_ros.ident.MultisineDesign` per sample."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("excitation", **kwargs)
        self._declare_parameters()
        self.sample_rate = float(self._param("sample_rate"))
        self.design = design_from_parameters(self._design_values())
        self._design_dirty = False
        self._period = self.design.samples()
        self._read_options()

        self.state = "idle"
        self.run = 0
        self.start_index: int | None = None
        self.stop_index: int | None = None
        self.total_samples = 0
        self.last_received: int | None = None
        self.last_published: int | None = None
        self.duplicate_samples = 0
        self.off_grid_samples = 0
        self.late_samples = 0
        self.republished = 0
        # value and experiment index n (None outside) of each sample from the newest received on
        self._values: dict[int, tuple[float, float | None]] = {}
        self._experiment: dict[str, Any] = {}
        self._last_period_reported = -1

        self._msg = JointState()
        self._msg.name = [EXCITATION_NAME]
        self._pub_signal = loop_publisher(self, JointState, "excitation/signal", self.timing_mode)
        self._pub_design = self.create_publisher(String, "excitation/design", design_qos())
        self._pub_setpoint = (
            self.create_publisher(Float64, "velocity_setpoint", command_qos())
            if self.injection == "velocity_setpoint" else None
        )
        self._pub_status = self.create_publisher(String, "~/status", 10)
        # Reliable with a lock-step plant (every sample must be seen: the value of sample k is
        # published on receipt of sample k - lead); best effort in real time (loop_qos).
        loop_subscription(self, JointState, "joint_states", self._on_joint_states,
                          self.timing_mode)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self.create_timer(0.5, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        d = self.design
        self.get_logger().info(
            f"excitation: {len(d.lines)} lines {d.frequencies_hz[0]:g}-{d.frequencies_hz[-1]:g} "
            f"Hz, N = {d.period_samples}, rms {d.rms:.6g} {d.unit}, crest factor "
            f"{d.crest_factor:.4f}, injection {self.injection}, "
            f"{self.transient_periods} + {self.periods} periods"
        )
        if bool(self._param("autostart")):
            self._start()

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Declare every parameter (SI units; frequencies in Hz only where the name says so)."""
        self.timing_mode, _ = declare_graph_parameters(self)  # timing_mode, sample_rate
        declare(self, "injection", "torque",
                "Injection point: 'torque' (additive controller output, excitation/signal) or "
                "'velocity_setpoint' (controller reference); read-only.", read_only=True)
        declare(self, "band_hz", [5.0, 500.0], "Excited band [f_lo, f_hi] [Hz].")
        declare(self, "period_samples", 5000, "Samples per period N (grid sample_rate/N).",
                low=4, high=10_000_000)
        declare(self, "spacing", "linear", "Line spacing: linear | log | odd | random_odd.")
        declare(self, "line_step", 1, "Bin step of the linear grid.", low=1, high=1_000_000)
        declare(self, "lines_per_decade", 50.0, "Line density of the log grid.", low=1e-3)
        declare(self, "group_size", 3, "Group length of random_odd.", low=2, high=1_000_000)
        declare(self, "phases", "crest_factor", "Phases: crest_factor | schroeder | random.")
        declare(self, "rms", 0.5,
                "RMS limit of the signal [N m or rad/s]; 0 = none (peak must then be > 0).",
                low=0.0)
        declare(self, "peak", 0.0,
                "Peak limit of the signal [N m or rad/s]; 0 = none. The tighter limit is met.",
                low=0.0)
        declare(self, "seed", 0, "Seed of random phases and random_odd lines.")
        declare(self, "design_file", "",
                "JSON design file (MultisineDesign.to_json) used instead of the parameters above.")
        declare(self, "periods", 10, "Periods excited after the transient ones (averaged M).",
                low=1, high=1_000_000)
        declare(self, "transient_periods", 3, "Periods excited first and discarded.",
                low=0, high=1_000_000)
        declare(self, "lead_samples", 1,
                "Publish the value of sample k on receipt of sample k - lead_samples (>= 0).",
                low=0, high=100_000)
        declare(self, "publish_idle", True,
                "Publish 0 for every sample outside an experiment (a synchronous controller "
                "then never waits for a missing value).")
        declare(self, "autostart", False, "Start an experiment when the node starts.",
                read_only=True)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _design_values(self, overlay: dict[str, Any] | None = None) -> dict[str, Any]:
        values = {name: self._param(name) for name in DESIGN_PARAMETERS}
        values.update({k: v for k, v in (overlay or {}).items() if k in values})
        return values

    def _read_options(self) -> None:
        self.injection = str(self._param("injection"))
        self.periods = int(self._param("periods"))
        self.transient_periods = int(self._param("transient_periods"))
        self.lead_samples = int(self._param("lead_samples"))
        if self.injection == "velocity_setpoint":
            # The set-point of sample k + 1 goes out on receipt of sample k.
            self.lead_samples = max(self.lead_samples, 1)
        self.publish_idle = bool(self._param("publish_idle"))

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate only: design changes are refused while an experiment runs."""
        request = {p.name: p.value for p in params}
        structural = set(request) & {*DESIGN_PARAMETERS, "periods", "transient_periods"}
        if structural and self.state == "running":
            return SetParametersResult(
                successful=False,
                reason=f"Parameters {sorted(structural)!r} cannot change while an experiment "
                "runs; call ~/stop first.",
            )
        if set(request) & set(DESIGN_PARAMETERS):
            try:
                _check_cheaply(self._design_values(request))
            except FlexarmError as err:
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        if {p.name for p in params} & set(DESIGN_PARAMETERS):
            self._design_dirty = True
        self._read_options()

    # -------------------------------------------------------------- services
    def _on_start(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.state == "running":
            response.success = False
            response.message = f"Experiment {self.run} is running; call ~/stop first."
            return response
        try:
            self._start()
        except FlexarmError as err:
            response.success = False
            response.message = f"Cannot start: {err}"
            self.get_logger().error(response.message)
            return response
        response.success = True
        where = (f"at sample {self.start_index}" if self.start_index is not None
                 else "at the next encoder sample")
        response.message = f"Experiment {self.run} starts {where}."
        return response

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.state != "running":
            response.success = False
            response.message = f"No experiment is running (state {self.state!r})."
            return response
        stop = (self.last_published + 1) if self.last_published is not None else None
        self.stop_index = stop
        self._set_state("stopped")
        response.success = True
        response.message = f"Experiment {self.run} stopped before sample {stop}."
        return response

    def _start(self) -> None:
        if self._design_dirty:
            began = time.monotonic()
            self.design = design_from_parameters(self._design_values())
            self._period = self.design.samples()
            self._design_dirty = False
            self.get_logger().info(f"design recomputed in {time.monotonic() - began:.2f} s")
        self.run += 1
        self.total_samples = (self.transient_periods + self.periods) * self.design.period_samples
        self.stop_index = None
        self.start_index = None
        self._last_period_reported = -1
        self._set_state("running")
        if self.last_published is not None:
            self._begin(self.last_published + 1)

    def _begin(self, k0: int) -> None:
        """Fix the start sample k0 and publish the design with the experiment (latched)."""
        self.start_index = k0
        self._experiment = {
            "run": self.run,
            "injection": self.injection,
            "periods": self.periods,
            "transient_periods": self.transient_periods,
            "start_index": k0,
            "start_time": k0 / self.sample_rate,
            "total_samples": self.total_samples,
            "lead_samples": self.lead_samples,
        }
        data = self.design.to_dict()
        data["experiment"] = self._experiment
        self._pub_design.publish(String(data=json.dumps(data, separators=(",", ":"))))
        self.get_logger().info(
            f"experiment {self.run}: samples {k0}..{k0 + self.total_samples - 1} "
            f"(t = {k0 / self.sample_rate:.6f} s)"
        )

    # --------------------------------------------------------------- samples
    def _value(self, k: int) -> tuple[float, float | None]:
        """Excitation value of sample k and its experiment index n (None outside)."""
        if self.state == "running" and self.start_index is not None:
            n = k - self.start_index
            if 0 <= n < self.total_samples:
                return float(self._period[n % self.design.period_samples]), float(n)
            if n >= self.total_samples:
                self.stop_index = self.start_index + self.total_samples
                self._set_state("done")
        return 0.0, None

    def _on_joint_states(self, msg: JointState) -> None:
        ns = stamp_to_ns(msg.header.stamp)
        position = ns * 1e-9 * self.sample_rate
        k = round(position)
        if abs(position - k) > 0.25:
            self.off_grid_samples += 1
            return
        if self.last_received is not None and k <= self.last_received:
            self.duplicate_samples += 1
            if k == self.last_received:
                self._republish(k)
            return
        self.last_received = k
        if self.last_published is not None and k > self.last_published + 1:
            # The encoder ran ahead of the values: those samples went without their value,
            # which is therefore not published late (a recorder sees the gap).
            self.late_samples += k - self.last_published - 1
            self.get_logger().warning(
                f"encoder sample {k} arrived after the values up to {self.last_published}: "
                f"{k - self.last_published - 1} value(s) not published in time",
                throttle_duration_sec=1.0,
            )
        if self.state == "running" and self.start_index is None:
            self._begin(k if self.last_published is None else max(k, self.last_published + 1))
        first = k if self.last_published is None else max(k, self.last_published + 1)
        if self.timing_mode is TimingMode.REAL_TIME and self.last_published is not None:
            # real time: the controller applies the latest value, so a late value is still the
            # reference of its sample for the estimator (which divides by the measured torque)
            first = self.last_published + 1
        last = k + self.lead_samples
        new_period = False
        for j in range(first, last + 1):
            value, n = self._value(j)
            self._values[j] = (value, n)
            if n is None and not self.publish_idle:
                continue
            self._publish_value(j, value, n)
            period = None if n is None else int(n) // self.design.period_samples
            if period is not None and period != self._last_period_reported:
                self._last_period_reported = period
                new_period = True
        if self.last_published is None or last > self.last_published:
            self.last_published = last
        if new_period:
            self._publish_status()
        if self._pub_setpoint is not None:
            self._pub_setpoint.publish(Float64(data=self._values.get(k + 1, (0.0, None))[0]))
        for j in [j for j in self._values if j < k]:
            del self._values[j]

    def _republish(self, k: int) -> None:
        """Publish the values published on receipt of sample k once more.

        A lock-step plant re-sends a sample only while the loop waits for it: the values sent on
        its first receipt may have gone out before a subscriber (the controller) matched.
        Subscribers that have them already drop or overwrite them (same stamp, same value).
        """
        if self.last_published is None:
            return
        for j in range(k, self.last_published + 1):
            if j in self._values:
                value, n = self._values[j]
                if n is not None or self.publish_idle:
                    self._publish_value(j, value, n)
        self.republished += 1

    def _publish_value(self, j: int, value: float, n: float | None) -> None:
        """``excitation/signal`` of sample j: stamp j T, the value, its experiment index n."""
        msg_out = self._msg
        s = msg_out.header.stamp
        s.sec, s.nanosec = divmod(sample_stamp_ns(j, self.sample_rate), 1_000_000_000)
        msg_out.effort = [value]
        msg_out.position = [] if n is None else [n]
        self._pub_signal.publish(msg_out)

    # ---------------------------------------------------------------- status
    def _set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.get_logger().info(f"experiment {self.run}: {state}")
            self._publish_status()

    def _publish_status(self) -> None:
        n_per = self.design.period_samples
        samples = 0
        if self.start_index is not None and self.last_published is not None:
            end = self.last_published + 1
            if self.stop_index is not None:
                end = min(end, self.stop_index)
            samples = max(0, min(end - self.start_index, self.total_samples))
        status = {
            "state": self.state,
            "running": self.state == "running",
            "done": self.state == "done",
            "run": self.run,
            "start_index": self.start_index,
            "stop_index": self.stop_index,
            "period_index": (samples - 1) // n_per if samples else None,
            "periods_total": self.transient_periods + self.periods,
            "samples": samples,
            "total_samples": self.total_samples,
            "last_sample": self.last_received,
            "injection": self.injection,
            "duplicate_samples": self.duplicate_samples,
            "off_grid_samples": self.off_grid_samples,
            "late_samples": self.late_samples,
            "republished": self.republished,
        }
        self._pub_status.publish(String(data=json.dumps(status)))


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros excitation``."""
    run_node(ExcitationNode, "excitation", args)


if __name__ == "__main__":
    main()
