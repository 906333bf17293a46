"""ROS 2 node ``frf_estimator``: the non-parametric FRF of eqs. (21)-(28), measured in the loop.

A thin adapter around :class:`flexarm_ros.ident.StreamingFrf`: the encoder, accelerometer and
excitation streams are matched sample by sample on their stamps and pushed with their sample
index; after every completed period the FRF and its variance are published; when the
experiment is over the FRF is written to an FRF file (:func:`flexarm_ros.io.save_frf`), which
the parametric fit and the tuner read.

Signals (sample ``k`` = the one stamped ``k T``, ``T = 1 / design.sample_rate``)
-----------------------------------------------------------------------------------
* input ``u[k]`` = ``torque`` [N m], the torque applied over ``[kT, (k+1)T)``: plant_sim reports
  it as ``effort[0]`` of the *next* ``joint_states`` sample (stamped ``(k+1) T``; parameter
  ``effort_delay`` = 1, another value for a drive that reports it later or earlier);
* outputs ``y[k]``: ``motor_velocity`` = ``joint_states`` ``velocity[0]`` [rad/s] and
  ``arm_acceleration`` = ``accel`` ``linear_acceleration.y`` [m/s^2] (parameter ``outputs``);
* reference ``r[k]`` = ``excitation/signal`` ``effort[0]`` (the known excitation, see the
  ``excitation`` node); with ``reference: excitation`` the FRF is ``P = S_yr / S_ur``, the
  plant's FRF measured in closed loop (the excitation is the only signal uncorrelated with the
  loop's noise); with ``reference: none`` it is ``Ybar / Ubar`` (open loop).

The experiment's sample index ``n = k - k0`` (``k0`` = ``experiment.start_index`` of the design
message) is pushed with every sample, so the periods are those of the excitation and a missing
sample is a gap in the index. Sample ``k`` is pushed once all of its parts have arrived; when a
sample more than ``max_reorder`` samples later is complete while one is still missing, the
missing one counts as dropped. A dropped sample (gap in the index), a NaN or infinite value, an
``excitation/signal`` whose ``position[0]`` disagrees with ``k - k0``, or a non-periodic
reference makes the measurement **failed**: the node stops estimating, says why on
``~/status`` and in the log, and refuses to save, until ``~/reset`` or the next experiment.

Topics (all relative)
---------------------
``joint_states`` (sensor_msgs/JointState), ``accel`` (sensor_msgs/Imu),
``excitation/signal`` (sensor_msgs/JointState), subscribed
    Keep-last ``queue_depth``; reliability by ``timing_mode``
    (:func:`flexarm_ros.io.loop_topics.loop_qos`): reliable in lock-step, best effort in real
    time for the sensor topics (connects to plant_sim's best-effort real-time publishers).
``excitation/design`` (std_msgs/String, subscribed; reliable, transient local)
    The design JSON with the ``experiment`` block; a new run starts a new measurement.
``~/frf`` (std_msgs/Float64MultiArray, published after every completed averaged period from
    the second on; reliable, transient local, depth 1)
    The FRF with its variance, flags, sample rate, number of averaged periods and load
    position; layout ``[quantity, output, line]``, documented (and encoded and decoded) in
    :mod:`flexarm_ros.nodes._frf_wire`.
``~/summary`` (std_msgs/String, published with every ``~/frf``; reliable, transient local)
    JSON: ``run``, ``final``, ``periods_averaged`` (M), ``periods_completed``,
    ``transient_periods``, ``sample_rate``, ``period_samples``, ``lines`` (L),
    ``omega_min``/``omega_max`` [rad/s], ``input``, ``outputs``, ``units``, ``quantities``,
    ``reference_used``, ``flagged`` (lines with any flag, per output), ``max_relative_std``
    (``max sqrt(var) / |P|`` per output), ``leakage_input``, ``leakage_output``,
    ``load_position``.
``~/status`` (std_msgs/String, 2 Hz and on every change of state): JSON ``state``
    (``waiting`` | ``measuring`` | ``done`` | ``stopped`` | ``failed``), ``run``, ``error``
    (the reason of a failure or null), ``samples`` (pushed), ``periods_completed``,
    ``periods_averaged``, ``periods_target``, ``periods_skipped``, ``dropped_samples`` (the
    first ten), ``buffered``, ``received`` (messages per input topic), ``saved`` (last file
    written). Dropped samples: in lock-step the measurement fails (every sample is delivered
    there, a gap is a fault); in real time (``timing_mode: real_time``, best-effort transport)
    the periods a gap touches are left out of the averages and counted in ``periods_skipped``
    (:class:`~flexarm_ros.ident.StreamingFrf` ``on_gap='skip_period'``), and the FRF is
    saved if at least two periods remain (its metadata has ``periods_skipped`` too).

Services
--------
``~/reset`` (std_srvs/Trigger): forget the current measurement and start a new one with the
next sample of the running experiment (aligned to its next period, after ``transient_periods``
more periods), or wait for the next experiment when the current one is over. ``~/save`` (std_srvs/Trigger): write the current estimate (at least two averaged
periods) to ``output_file`` now.

Parameters: see :meth:`FrfEstimatorNode._declare_parameters`.
"""

from __future__ import annotations

import json
import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from flexarm_ros.errors import ConfigError, FlexarmError, IdentificationError
from flexarm_ros.ident import FrfEstimate, MultisineDesign, StreamingFrf
from flexarm_ros.io.frf_file import save_frf
from flexarm_ros.io.loop_topics import TimingMode
from flexarm_ros.nodes._common import (
    declare,
    declare_graph_parameters,
    loop_subscription,
    run_node,
    stamp_to_ns,
)
from flexarm_ros.nodes.excitation import design_qos
from flexarm_ros.nodes._frf_wire import FRF_QUANTITIES, frf_message

__all__ = [
    "FRF_QUANTITIES",
    "OUTPUTS",
    "FrfEstimatorNode",
    "frf_message",
    "main",
]

#: Measurable outputs -> (unit, where they come from).
OUTPUTS: dict[str, tuple[str, str]] = {
    "motor_velocity": ("rad/s", "joint_states velocity[0]"),
    "arm_acceleration": ("m/s^2", "accel linear_acceleration.y"),
}
INPUT_NAME = "torque"
INPUT_UNIT = "N m"
_PREBUFFER = 20_000  # raw samples kept per topic while no experiment is known


def _latched(depth: int = 1) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


#: Live parameters with a rule beyond their descriptor's range (see _parameter_reason).
_CHECKED = ("load_position", "min_input_snr")


def _parameter_reason(name: str, value: Any) -> str | None:
    """Why ``value`` is invalid for the live parameter ``name`` (None if valid)."""
    if name == "load_position" and not (math.isnan(value) or (math.isfinite(value) and value > 0)):
        return f"Parameter load_position must be a position > 0 m or NaN (unknown), got {value!r}."
    if name == "min_input_snr" and not math.isfinite(value):
        return f"Parameter min_input_snr must be finite, got {value!r}."
    return None


class FrfEstimatorNode(Node):
    """Thin ROS adapter around :class:`flexarm_ros.ident.StreamingFrf`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("frf_estimator", **kwargs)
        self._declare_parameters()
        for name in _CHECKED:
            reason = _parameter_reason(name, self._param(name))
            if reason is not None:
                raise ConfigError(reason)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.outputs = tuple(str(v) for v in self._param("outputs"))
        bad = [o for o in self.outputs if o not in OUTPUTS]
        if not self.outputs or bad or len(set(self.outputs)) != len(self.outputs):
            msg = (
                f"Parameter outputs must list distinct names out of {tuple(OUTPUTS)!r}, got "
                f"{list(self.outputs)!r}."
            )
            raise ConfigError(msg)
        self.reference = str(self._param("reference"))
        if self.reference not in ("excitation", "none"):
            msg = f"Parameter reference must be 'excitation' or 'none', got {self.reference!r}."
            raise ConfigError(msg)
        self.use_accel = "arm_acceleration" in self.outputs

        self.state = "waiting"
        self.error: str | None = None
        self.saved: str | None = None
        self.design: MultisineDesign | None = None
        self.experiment: dict[str, Any] = {}
        self.frf: StreamingFrf | None = None
        self.estimate: FrfEstimate | None = None
        self.load_position: float | None = None
        self._load_requested = False
        self._run_key: tuple[Any, ...] | None = None
        self._next = 0  # next sample index k to push
        self._latest = -1  # largest k seen on joint_states
        self._delay = int(self._param("effort_delay"))  # u[k] = effort of joint_states k + delay
        self._max_reorder = 200
        self._end = 0  # k0 + total samples
        self._target = 0  # periods completed when the measurement is final
        self._dropped: list[int] = []
        self._dropped_parts: list[str] = []
        self._pushed = 0
        self._reported = 0
        self._velocity: dict[int, float] = {}
        self._effort: dict[int, float] = {}  # k -> effort of joint_states k = u[k - delay]
        self._accel: dict[int, float] = {}
        self._signal: dict[int, tuple[float, float | None]] = {}
        self._raw: dict[str, deque[Any]] = {
            t: deque(maxlen=_PREBUFFER) for t in ("joint", "accel", "signal")
        }
        self._received = dict.fromkeys(("joint_states", "accel", "excitation/signal"), 0)
        self._param_client: AsyncParameterClient | None = None
        node = str(self._param("load_position_node"))
        if node:
            self._param_client = AsyncParameterClient(self, node)

        depth = int(self._param("queue_depth"))
        timing = self.timing_mode
        loop_subscription(self, JointState, "joint_states", self._on_joint, timing, depth=depth)
        if self.use_accel:
            loop_subscription(self, Imu, "accel", self._on_accel, timing, depth=depth)
        loop_subscription(self, JointState, "excitation/signal", self._on_signal, timing,
                          depth=depth)
        self.create_subscription(String, "excitation/design", self._on_design, design_qos())
        self._pub_frf = self.create_publisher(Float64MultiArray, "~/frf", _latched())
        self._pub_summary = self.create_publisher(String, "~/summary", _latched())
        self._pub_status = self.create_publisher(String, "~/status", 10)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(Trigger, "~/save", self._on_save)
        self.create_timer(0.5, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"frf_estimator: outputs {list(self.outputs)}, reference {self.reference}, "
            f"output file {self._param('output_file')!r}"
        )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Declare every parameter (SI units)."""
        declare(self, "outputs", list(OUTPUTS),
                "Outputs of the FRF: motor_velocity (joint_states velocity) and/or "
                "arm_acceleration (accel linear_acceleration.y).", read_only=True)
        declare(self, "reference", "excitation",
                "'excitation': P = S_yr/S_ur with excitation/signal as reference (closed "
                "loop); 'none': P = Ybar/Ubar.", read_only=True)
        declare(self, "transient_periods", -1,
                "Periods discarded at the start; -1 = the excitation's transient_periods.",
                low=-1, high=1_000_000)
        declare(self, "periods", -1,
                "Averaged periods after which the measurement is final and saved; -1 = all the "
                "excitation plays, 0 = until the excitation stops.", low=-1, high=1_000_000)
        declare(self, "effort_delay", 1,
                "u[k] (torque applied over [kT, (k+1)T)) = joint_states effort[0] of sample "
                "k + effort_delay: 1 for plant_sim (effort = torque of the previous sample).",
                read_only=True, low=0, high=100)
        declare(self, "min_input_snr", 10.0,
                "Lines whose averaged input SNR M|U|^2/sigma_U^2 is below this are flagged.",
                low=0.0)
        declare(self, "output_file", "",
                "FRF file (.npz) written when the measurement is final and on ~/save; '' = none.")
        declare(self, "load_position", math.nan,
                "Load-mass position [m] stored in the FRF file; NaN = unknown (then "
                "load_position_node is asked).")
        declare(self, "load_position_node", "",
                "Node whose parameter load_position [m] is read at the start of each "
                "measurement when load_position is NaN (e.g. /plant_sim); '' = none.",
                read_only=True)
        # timing_mode decides the QoS of the inputs (loop_qos); the rate is the design's
        self.timing_mode, _ = declare_graph_parameters(self)
        # Not 1000: the estimator is no part of the lock-step loop (plant_sim waits for the
        # controller only), so while its callbacks are delayed (a busy machine, other readers)
        # the loop runs on and the samples queue up in these histories; a keep-last history
        # overwrites the oldest then, which DDS reports to no one: a gap in the record.
        declare(self, "queue_depth", 100_000,
                "History depth of the input subscriptions [messages]: the largest backlog of "
                "samples the node can fall behind the loop without losing one.",
                read_only=True, low=1, high=1_000_000)
        declare(self, "max_reorder", 200,
                "A sample is dropped when one this many samples later is complete (read at "
                "the start of each measurement).",
                low=1, high=1_000_000)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate the whole request; the values are read where they are used."""
        for p in params:
            reason = _parameter_reason(p.name, p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- inputs
    def _index(self, stamp: Any) -> int | None:
        assert self.design is not None
        position = stamp_to_ns(stamp) * 1e-9 * self.design.sample_rate
        k = round(position)
        return k if abs(position - k) <= 0.25 else None

    def _on_joint(self, msg: JointState) -> None:
        self._received["joint_states"] += 1
        if self.design is None:
            self._raw["joint"].append(msg)
            return
        self._store_joint(msg)
        self._process()

    def _on_accel(self, msg: Imu) -> None:
        self._received["accel"] += 1
        if self.design is None:
            self._raw["accel"].append(msg)
            return
        self._store_accel(msg)
        self._process()

    def _on_signal(self, msg: JointState) -> None:
        self._received["excitation/signal"] += 1
        if self.design is None:
            self._raw["signal"].append(msg)
            return
        self._store_signal(msg)
        self._process()

    def _store_joint(self, msg: JointState) -> None:
        k = self._index(msg.header.stamp)
        if k is None or k < self._next:
            return
        self._velocity[k] = float(msg.velocity[0]) if msg.velocity else math.nan
        self._latest = max(self._latest, k)
        self._effort[k] = float(msg.effort[0]) if msg.effort else math.nan

    def _store_accel(self, msg: Imu) -> None:
        k = self._index(msg.header.stamp)
        if k is not None and k >= self._next:
            self._accel[k] = float(msg.linear_acceleration.y)

    def _store_signal(self, msg: JointState) -> None:
        k = self._index(msg.header.stamp)
        if k is None or k < self._next:
            return
        value = float(msg.effort[0]) if msg.effort else math.nan
        self._signal[k] = (value, float(msg.position[0]) if msg.position else None)

    def _on_design(self, msg: String) -> None:
        try:
            data = json.loads(msg.data)
            design = MultisineDesign.from_dict(data)
        except (json.JSONDecodeError, IdentificationError) as err:
            self.get_logger().error(f"excitation/design ignored: {err}")
            return
        experiment = data.get("experiment") or {}
        if experiment.get("start_index") is None:
            self.get_logger().warning("excitation/design without experiment.start_index ignored")
            return
        key = (experiment.get("run"), experiment["start_index"], msg.data)
        if key == self._run_key:
            return
        if self.state == "measuring" and self.estimate is not None:
            self._finish("stopped")  # a new experiment ends the one in progress
        first_design = self.design is None
        self.design = design
        self.experiment = experiment
        self._run_key = key
        self._new_measurement(int(experiment["start_index"]))
        if first_design:  # samples received before the first design
            for topic, store in (("joint", self._store_joint), ("accel", self._store_accel),
                                 ("signal", self._store_signal)):
                for raw in self._raw[topic]:
                    store(raw)
                self._raw[topic].clear()
        self._process()

    # ----------------------------------------------------------- measurement
    def _new_measurement(self, first: int) -> None:
        """A fresh StreamingFrf for the current design, fed from sample ``first`` on."""
        assert self.design is not None
        exp = self.experiment
        n = self.design.period_samples
        transient = int(self._param("transient_periods"))
        if transient < 0:
            transient = int(exp.get("transient_periods", 1))
        total_periods = int(exp.get("transient_periods", 0)) + int(exp.get("periods", 0))
        k0 = int(exp["start_index"])
        self._end = k0 + int(exp.get("total_samples", total_periods * n))
        periods = int(self._param("periods"))
        start = max(first, k0)
        if periods < 0:
            # All the excitation plays from `start` on (whole periods after alignment).
            available = (self._end - start - (-(start - k0) % n)) // n
            self._target = max(available, 0)
        else:
            self._target = transient + periods if periods > 0 else 0
        self.frf = StreamingFrf(
            lines=self.design.lines,
            period_samples=n,
            sample_rate=self.design.sample_rate,
            output_names=self.outputs,
            input_name=INPUT_NAME,
            transient_periods=transient,
            use_reference=self.reference == "excitation",
            detection_lines=self.design.detection_lines or None,
            min_input_snr=float(self._param("min_input_snr")),
            # real time: transport may lose samples, so the periods a loss touches are dropped
            # and the others averaged; lock-step delivers every sample, a gap is an error
            on_gap="skip_period" if self.timing_mode is TimingMode.REAL_TIME else "raise",
        )
        self.estimate = None
        self.error = None
        self._dropped = []
        self._pushed = 0
        self._reported = 0
        self._next = start
        self._max_reorder = int(self._param("max_reorder"))
        for store in (self._velocity, self._effort, self._accel, self._signal):
            for k in [k for k in store if k < self._next]:
                del store[k]
        self._latest = max(self._velocity, default=self._next - 1)
        self._set_state("measuring")
        self.load_position = None
        self._request_load_position()
        self.get_logger().info(
            f"measurement of run {exp.get('run')}: from sample {self._next}, "
            f"{transient} transient period(s), target {self._target} completed period(s)"
        )

    def _complete(self, k: int) -> bool:
        return (
            k in self._velocity and (k + self._delay) in self._effort and k in self._signal
            and (not self.use_accel or k in self._accel)
        )

    def _missing(self, k: int) -> list[str]:
        parts = [
            ("joint_states", k in self._velocity),
            (f"joint_states of sample {k + self._delay} (effort)",
             (k + self._delay) in self._effort),
            ("excitation/signal", k in self._signal),
        ]
        if self.use_accel:
            parts.append(("accel", k in self._accel))
        return [name for name, present in parts if not present]

    def _process(self) -> None:
        """Push every complete sample in order (one block per call); detect dropped samples."""
        if self.state != "measuring" or self.frf is None:
            self._prune()
            return
        k0 = int(self.experiment["start_index"])
        latest = self._latest - self._delay  # newest sample whose u may be known
        limit = self._max_reorder
        u: list[float] = []
        y: list[list[float]] = []
        r: list[float] = []
        index: list[int] = []
        stopped = False
        while self._next < self._end:
            k = self._next
            if not self._complete(k):
                if latest > k + limit and self._complete(latest):
                    # A much later sample is complete: k will not come (dropped).
                    if not self._dropped:
                        self._dropped_parts = self._missing(k)
                    self._dropped.append(k)
                    self._discard(k)
                    self._next += 1
                    continue
                if latest > k + 20 * limit:
                    self._fail(
                        f"Sample {k} still lacks {self._missing(k)!r} while {latest - k} later "
                        "samples arrived and none is complete: is a topic silent?"
                    )
                    return
                break
            value, n = self._signal[k]
            if n is None:
                stopped = True  # the excitation stopped before its end
                break
            if n != k - k0:
                self._fail(
                    f"excitation/signal stamped sample {k} carries experiment index {n!r}, "
                    f"expected {k - k0} (k - start_index); the design message and the signal "
                    "disagree."
                )
                return
            u.append(self._effort[k + self._delay])
            y.append([self._velocity[k] if o == "motor_velocity" else self._accel[k]
                      for o in self.outputs])
            r.append(value)
            index.append(k - k0)
            self._discard(k)
            self._next += 1
        if index:
            self._push(u, y, r, index)
        if self.state == "measuring" and (stopped or self._next >= self._end):
            self._finish("done" if not stopped and self._target == 0 else "stopped")

    def _prune(self) -> None:
        """Outside a measurement keep only the newest samples (a new experiment may need them)."""
        if len(self._velocity) <= 2 * _PREBUFFER:
            return
        newest = max(self._velocity)
        for store in (self._velocity, self._effort, self._accel, self._signal):
            for k in [k for k in store if k < newest - _PREBUFFER]:
                del store[k]

    def _discard(self, k: int) -> None:
        self._velocity.pop(k, None)
        self._accel.pop(k, None)
        self._signal.pop(k, None)
        self._effort.pop(k, None)

    def _push(
        self, u: list[float], y: list[list[float]], r: list[float], index: list[int]
    ) -> None:
        assert self.frf is not None
        try:
            self.frf.push(
                np.asarray(u), np.asarray(y).T,
                np.asarray(r) if self.frf.use_reference else None,
                sample_index=np.asarray(index, dtype=np.int64),
            )
        except IdentificationError as err:
            where = ""
            if self._dropped:
                where = (
                    f" Samples dropped: k = {self._dropped[:10]!r} (of {len(self._dropped)}); "
                    f"sample {self._dropped[0]} lacked {self._dropped_parts!r}."
                )
            self._fail(f"{err}{where}")
            return
        self._pushed += len(index)
        frf = self.frf
        if frf.periods_completed != self._reported:
            self._reported = frf.periods_completed
            if self.load_position is None and not self._load_requested:
                self._request_load_position()  # the node was not reachable at the start
            if frf.periods_averaged >= 2:
                self.estimate = frf.estimate()
                final = self._target > 0 and frf.periods_completed >= self._target
                self._publish_estimate(final=final)
                if final:
                    self._finish("done")

    def _finish(self, state: str) -> None:
        """End the measurement: final estimate published and saved (if any)."""
        if self.frf is not None and self.estimate is None and self.frf.periods_averaged >= 2:
            self.estimate = self.frf.estimate()
            self._publish_estimate(final=True)
        self._set_state(state)
        if self.estimate is None:
            self.get_logger().warning(
                f"measurement {state} with {self.frf.periods_averaged if self.frf else 0} "
                "averaged period(s): no FRF (at least 2 are needed)"
            )
            return
        if str(self._param("output_file")):
            try:
                self._save()
            except FlexarmError as err:
                self.get_logger().error(f"the FRF could not be saved: {err}")

    def _fail(self, reason: str) -> None:
        self.error = reason
        self.estimate = None
        self.get_logger().error(f"measurement failed: {reason}")
        self._set_state("failed")

    # ------------------------------------------------------------- results
    def _load_position(self) -> float | None:
        value = float(self._param("load_position"))
        return value if math.isfinite(value) else self.load_position

    def _request_load_position(self) -> None:
        client = self._param_client
        if client is None or math.isfinite(float(self._param("load_position"))):
            return
        if not client.services_are_ready():
            self.get_logger().warning(
                f"{self._param('load_position_node')!r}: parameter service not available "
                "(yet); load position unknown",
                throttle_duration_sec=5.0,
            )
            return
        self._load_requested = True
        client.get_parameters(["load_position"], callback=self._on_load_position)

    def _on_load_position(self, future: Any) -> None:
        self._load_requested = False
        try:
            values = future.result().values
            value = parameter_value_to_python(values[0]) if values else None
        except Exception as err:  # noqa: BLE001 - a failed service call is only logged
            self.get_logger().warning(f"load position not read: {err}")
            return
        if isinstance(value, (int, float)) and math.isfinite(float(value)):
            self.load_position = float(value)

    def _publish_estimate(self, *, final: bool) -> None:
        est = self.estimate
        assert est is not None and self.frf is not None and self.design is not None
        self._pub_frf.publish(frf_message(est, load_position=self._load_position()))
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.sqrt(est.variance) / np.abs(est.frf)
        summary = {
            "run": self.experiment.get("run"),
            "final": final,
            "periods_averaged": est.periods,
            "periods_completed": self.frf.periods_completed,
            "transient_periods": est.transient_periods,
            "sample_rate": est.sample_rate,
            "period_samples": est.period_samples,
            "lines": int(est.omega.size),
            "omega_min": float(est.omega[0]),
            "omega_max": float(est.omega[-1]),
            "input": INPUT_NAME,
            "outputs": list(est.output_names),
            "units": [f"{OUTPUTS[o][0]} per {INPUT_UNIT}" for o in est.output_names],
            "quantities": list(FRF_QUANTITIES),
            "reference_used": est.reference_used,
            "flagged": {o: int(np.count_nonzero(est.flags[i]))
                        for i, o in enumerate(est.output_names)},
            "max_relative_std": {o: _finite(np.nanmax(rel[i]))
                                 for i, o in enumerate(est.output_names)},
            "leakage_input": _finite(est.leakage_input),
            "leakage_output": [_finite(v) for v in est.leakage_output],
            "load_position": self._load_position(),
        }
        self._pub_summary.publish(String(data=json.dumps(summary)))

    def _save(self) -> str:
        est = self.estimate
        if est is None:
            msg = (
                f"No FRF to save (state {self.state!r}"
                + (f": {self.error}" if self.error else "") + ")."
            )
            raise IdentificationError(msg)
        path = str(self._param("output_file"))
        if not path:
            msg = "Parameter output_file is empty: nowhere to save the FRF."
            raise ConfigError(msg)
        assert self.design is not None and self.frf is not None
        metadata = {
            "source": "flexarm_ros frf_estimator node",
            "state": self.state,
            "excitation": self.design.to_dict(),
            "experiment": self.experiment,
            "first_sample": int(self.experiment["start_index"]),
            "periods_completed": self.frf.periods_completed,
            "periods_skipped": self.frf.periods_skipped,
            "dropped_samples": len(self._dropped),
            "signals": {
                "input": f"{INPUT_NAME} [{INPUT_UNIT}]: joint_states effort[0] of sample "
                f"k+{self._delay} (torque applied over [kT, (k+1)T))",
                "outputs": {o: f"{OUTPUTS[o][1]} [{OUTPUTS[o][0]}]" for o in self.outputs},
                "reference": "excitation/signal effort[0]" if est.reference_used else None,
            },
        }
        data = est.to_frf_data(
            load_position=self._load_position(),
            input_unit=INPUT_UNIT,
            output_units=tuple(OUTPUTS[o][0] for o in self.outputs),
            metadata=metadata,
        )
        written = str(save_frf(Path(path), data))
        self.saved = written
        self.get_logger().info(
            f"FRF saved to {written!r}: {est.omega.size} lines, M = {est.periods}"
        )
        self._publish_status()
        return written

    # -------------------------------------------------------------- services
    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self.design is None or not self.experiment or self._next >= self._end:
            self.frf = None
            self.estimate = None
            self.error = None
            self._set_state("waiting")
            response.success = True
            response.message = "No experiment running; waiting for the next excitation/design."
            return response
        self._new_measurement(self._next)
        response.success = True
        response.message = f"New measurement from sample {self._next}."
        self._process()  # samples already buffered
        return response

    def _on_save(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            if self.estimate is None and self.frf is not None and self.state != "failed" \
                    and self.frf.periods_averaged >= 2:
                self.estimate = self.frf.estimate()
            path = self._save()
        except FlexarmError as err:
            response.success = False
            response.message = str(err)
            return response
        response.success = True
        response.message = f"FRF saved to {path!r}."
        return response

    # ---------------------------------------------------------------- status
    def _set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.get_logger().info(f"state: {state}")
        self._publish_status()

    def _publish_status(self) -> None:
        frf = self.frf
        status = {
            "state": self.state,
            "run": self.experiment.get("run") if self.experiment else None,
            "error": self.error,
            "samples": self._pushed,
            "next_sample": self._next,
            "periods_completed": frf.periods_completed if frf else 0,
            "periods_averaged": frf.periods_averaged if frf else 0,
            "periods_target": self._target,
            "periods_skipped": frf.periods_skipped if frf else 0,
            "dropped_samples": self._dropped[:10],
            "buffered": len(self._velocity),
            "received": self._received,
            "saved": self.saved,
        }
        self._pub_status.publish(String(data=json.dumps(status)))


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros frf_estimator``."""
    run_node(FrfEstimatorNode, "frf_estimator", args)


if __name__ == "__main__":
    main()
