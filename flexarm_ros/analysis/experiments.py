"""Split a recorded bag into experiments: identification runs and closed-loop step tests.

Pure functions on a :class:`~flexarm_ros.io.BagData` (no ROS imports, no files written).

Sample grid
-----------
Every stamped message of the loop belongs to one sample ``k = round(stamp / T)`` with
``T = 1 / sample_rate`` (plant_sim stamps sample ``k`` with ``k T``). The signals are put on that
grid (:class:`SampleSeries`): messages are ordered by their stamp, not by their position in the
bag, repeated stamps keep the last message, missing samples stay missing (NaN).

Signals (topics found by name, also inside a namespace: ``/ns/joint_states``)
-------------------------------------------------------------------------------
* ``joint_states`` (sensor_msgs/JointState): ``velocity[0]`` = motor velocity [rad/s] at ``kT``;
  ``effort[0]`` = the torque applied over the *previous* sample, so the torque applied over
  ``[kT, (k+1)T)`` is the effort of sample ``k + 1`` (the one-sample shift of plant_sim);
* ``accel`` (sensor_msgs/Imu): ``linear_acceleration.y`` = arm acceleration [m/s^2] at ``kT``;
* ``excitation/signal`` (sensor_msgs/JointState): ``effort[0]`` = excitation value,
  ``position[0]`` = experiment sample index ``n = k - k0`` (NaN outside an experiment);
* ``excitation/design`` (std_msgs/String): the multisine design JSON with an ``experiment``
  block ``{run, injection, periods, transient_periods, start_index, start_time, total_samples}``;
* ``velocity_controller/state`` (sensor_msgs/JointState): labelled columns ``reference``,
  ``feedback``, ``additive_torque``, ``command``, ``kp``, ``ki`` … per sample;
* ``plant_sim/status`` (std_msgs/String): JSON with ``time`` (simulated time [s]) and
  ``load_position`` [m];
* ``parameter_events`` (rcl_interfaces/ParameterEvent), when recorded: the parameters of the
  ``velocity_controller`` node set during the recording (notch, low-pass, clamps...), applied
  over the configured ones for the tests after them.

Identification runs
-------------------
One per distinct ``excitation/design`` message with an experiment block. The run covers the
experiment samples ``0 <= n < total_samples``, i.e. ``transient_periods + periods`` periods of N
samples. A period is *usable* when every sample of the input, of an output and of the reference
is present and finite. When all periods are usable the run's data are the whole window (and the
estimator discards ``transient_periods``); otherwise the usable averaged periods are concatenated
(each is a complete steady-state period; the plant kept running while the recording lost
messages) and the issue says which periods were left out.

Closed-loop tests
-----------------
A step of the ``reference`` (set-point step, Fig. 22 left / Fig. 23) or of the
``additive_torque`` (input disturbance step, Fig. 22 right / Fig. 24) of
``velocity_controller/state``: a change between two constant levels, the level before held for
at least ``min_level_before`` [s] (or the bag starting at sample 0 from rest) and the level after
for at least ``min_duration`` [s]. Multisine excitation never qualifies (it changes every
sample). The test window runs from ``pre_time`` before the step to the next change (at most
``max_duration`` after the step).

For the ROM prediction the test carries the controller inputs of a simulation span: from sample
0 when the bag holds every sample from 0 with the same gains (the loop starts at rest, exact), or
from the start of the test window in deviation variables around the level before the step
(``initial_state='equilibrium'``: exact when the loop has settled there).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import BagError, IdentificationError
from flexarm_ros.ident import MultisineDesign
from flexarm_ros.io import BagData, TopicData

__all__ = [
    "AnalysisIssue",
    "BagSignals",
    "ClosedLoopTest",
    "Experiments",
    "IdentificationRun",
    "LoadPositionTrace",
    "ParameterTrace",
    "SampleSeries",
    "TOPIC_SUFFIXES",
    "extract_signals",
    "split_experiments",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
TestKind = Literal["step_reference", "step_disturbance"]

_NS = 1_000_000_000
#: Topic roles -> (name suffix, message type) looked up in the bag.
TOPIC_SUFFIXES: Mapping[str, tuple[str, str]] = {
    "joint_states": ("joint_states", "sensor_msgs/msg/JointState"),
    "accel": ("accel", "sensor_msgs/msg/Imu"),
    "excitation": ("excitation/signal", "sensor_msgs/msg/JointState"),
    "design": ("excitation/design", "std_msgs/msg/String"),
    "state": ("velocity_controller/state", "sensor_msgs/msg/JointState"),
    "plant_status": ("plant_sim/status", "std_msgs/msg/String"),
}
_OFF_GRID = 0.25  # a stamp further than this many samples from k T counts as off the grid


# ============================================================================ records
@dataclass(frozen=True)
class AnalysisIssue:
    """Something missing or odd that limited the analysis, as a sentence.

    Attributes
    ----------
    kind : str
        Short key, e.g. ``missing_topic``, ``gaps``, ``truncated_run``, ``no_design``.
    message : str
        What is missing or odd and what was still analysed.
    topic : str or None
        The topic concerned.
    experiment : str or None
        Identifier of the experiment concerned (``ident1``, ``step2``), None for the bag.
    source : {'bag', 'analysis'}
        ``bag`` for the reader's own report (:class:`~flexarm_ros.io.BagIssue`), ``analysis``
        for what the analysis found.
    """

    kind: str
    message: str
    topic: str | None = None
    experiment: str | None = None
    source: str = "analysis"

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"kind": self.kind, "message": self.message, "topic": self.topic,
                "experiment": self.experiment, "source": self.source}


@dataclass(frozen=True, eq=False)
class SampleSeries:
    """Values of one topic on the sample grid, sorted by sample index.

    Attributes
    ----------
    topic : str
        Topic name.
    index : ndarray of int, shape (K,)
        Sample indices ``k``, strictly increasing.
    values : dict of str to ndarray
        Columns, each shape (K,) float64 (NaN where a message lacks the value).
    duplicates : int
        Messages dropped because another message had the same sample index (the last kept).
    off_grid : int
        Messages whose stamp is more than a quarter sample away from ``k T``.
    """

    topic: str
    index: IntArray
    values: Mapping[str, FloatArray]
    duplicates: int = 0
    off_grid: int = 0

    def __len__(self) -> int:
        return int(self.index.size)

    def at(self, k: ArrayLike, name: str) -> FloatArray:
        """Column ``name`` at sample indices ``k`` (any shape), NaN where there is no sample."""
        kk = np.asarray(k, dtype=np.int64)
        col = self.values[name]
        if self.index.size == 0:
            return np.full(kk.shape, np.nan)
        pos = np.searchsorted(self.index, kk)
        pos_c = np.clip(pos, 0, self.index.size - 1)
        hit = self.index[pos_c] == kk
        return np.where(hit, col[pos_c], np.nan)

    def has(self, name: str) -> bool:
        """True when column ``name`` exists and holds a finite value."""
        return name in self.values and bool(np.any(np.isfinite(self.values[name])))


@dataclass(frozen=True, eq=False)
class LoadPositionTrace:
    """Load-mass positions reported by the simulator over time.

    Attributes
    ----------
    time : ndarray, shape (n,)
        Simulated time of each report [s] (``plant_sim/status`` ``time``, else the log time).
    position : ndarray, shape (n,)
        Load position [m].
    topic : str
        Where the values came from.
    """

    time: FloatArray
    position: FloatArray
    topic: str

    def in_force(self, t0: float, t1: float) -> tuple[float | None, tuple[float, ...]]:
        """Position in force at ``t0`` and the distinct positions reported in ``[t0, t1]``.

        The value in force is the last report at or before ``t0`` (the first after it when
        there is none before).
        """
        if self.time.size == 0:
            return None, ()
        before = np.flatnonzero(self.time <= t0)
        first = int(before[-1]) if before.size else int(np.argmin(self.time))
        inside = self.position[(self.time >= t0) & (self.time <= t1)]
        both = np.append(inside, self.position[first])
        values = tuple(sorted({round(float(v), 9) for v in both}))
        return float(self.position[first]), values


@dataclass(frozen=True, eq=False)
class ParameterTrace:
    """Parameter changes of one node recorded on ``parameter_events``.

    Attributes
    ----------
    node : str
        Node name (as in the events, e.g. ``/velocity_controller``).
    time : ndarray, shape (n,)
        Sample time [s] from which each event applies, ascending: the stamp of the loop sample
        the bag received last before the event (the events' own stamps are wall-clock times).
    changes : tuple of dict
        Per event, the parameters set (new or changed): flat name -> value.
    topic : str
        Where they came from.
    """

    node: str
    time: FloatArray
    changes: tuple[Mapping[str, Any], ...]
    topic: str

    def in_force(self, t: float) -> dict[str, Any]:
        """The parameters set by the events at or before ``t`` [s] (later ones win)."""
        out: dict[str, Any] = {}
        for when, change in zip(self.time, self.changes, strict=True):
            if when <= t:
                out.update(change)
        return out


_PARAMETER_FIELDS = {1: "bool_value", 2: "integer_value", 3: "double_value",
                     4: "string_value", 5: "byte_array_value", 6: "bool_array_value",
                     7: "integer_array_value", 8: "double_array_value",
                     9: "string_array_value"}


def _sample_times(log_ns: NDArray[np.int64], samples: TopicData | None,
                  stamps_ns: NDArray[np.int64]) -> FloatArray:
    """Sample time [s] of messages received at ``log_ns``: that of the newest loop sample before.

    A parameter event is stamped by its node's clock (wall clock, ~1.8e9 s, without
    ``use_sim_time``), the samples with the loop's (simulated) time, so the two cannot be
    compared. The bag's receive times are one clock for every topic: an event applies from
    the sample time of the ``samples`` message received last before it (later samples were
    computed after it). Before the first sample the time is extrapolated 1:1. Without a
    stamped loop topic the events' own ``stamps_ns`` are used.
    """
    if samples is None or samples.stamp is None or samples.count == 0:
        return stamps_ns / _NS
    sample_ns = np.maximum.accumulate(samples.stamp)  # robust against a stamp out of order
    i = np.searchsorted(samples.log_time, log_ns, side="right") - 1
    before = (sample_ns[0] - (samples.log_time[0] - log_ns)) / _NS
    return np.where(i >= 0, sample_ns[np.maximum(i, 0)] / _NS, before)


def _parameter_trace(bag: BagData, samples: TopicData | None = None,
                     node_suffix: str = "velocity_controller") -> ParameterTrace | None:
    """Changes of the controller's parameters from ``rcl_interfaces/msg/ParameterEvent`` topics.

    Their times are sample times (:func:`_sample_times`, from the receive times against
    those of ``samples``, the loop's ``joint_states`` or controller state).
    """
    for name, topic in sorted(bag.topics.items()):
        if topic.msgtype != "rcl_interfaces/msg/ParameterEvent":
            continue
        stamps: list[int] = []
        logs: list[int] = []
        changes: list[dict[str, Any]] = []
        node = ""
        for i, msg in enumerate(topic.fields.get("messages", [])):
            if msg is None or not str(msg.node).rstrip("/").endswith(node_suffix):
                continue
            change = {}
            for param in list(msg.new_parameters) + list(msg.changed_parameters):
                field_name = _PARAMETER_FIELDS.get(int(param.value.type))
                if field_name is not None:
                    value = getattr(param.value, field_name)
                    change[str(param.name)] = value.tolist() if hasattr(value, "tolist") else value
            if change:
                stamp = int(msg.stamp.sec) * _NS + int(msg.stamp.nanosec)
                stamps.append(stamp if stamp > 0 else int(topic.log_time[i]))
                logs.append(int(topic.log_time[i]))
                changes.append(change)
                node = str(msg.node)
        if changes:
            times = _sample_times(np.asarray(logs, dtype=np.int64), samples,
                                  np.asarray(stamps, dtype=np.int64))
            order = np.argsort(times, kind="stable")
            return ParameterTrace(node, times[order], tuple(changes[j] for j in order), name)
    return None


@dataclass(frozen=True, eq=False)
class BagSignals:
    """The loop's signals of a bag on one sample grid, and what was missing.

    Attributes
    ----------
    sample_rate : float
        Sample rate [Hz] of the grid.
    joint, accel, excitation, state : SampleSeries or None
        ``joint_states`` (``position``, ``velocity``, ``effort``), ``accel``
        (``acceleration``), ``excitation/signal`` (``value``, ``index``),
        ``velocity_controller/state`` (its labelled columns); None when absent.
    designs : tuple of dict
        Parsed ``excitation/design`` messages (distinct), in bag order.
    load_positions : LoadPositionTrace or None
        ``plant_sim/status`` load positions.
    controller_parameters : ParameterTrace or None
        ``velocity_controller`` parameter changes from ``parameter_events``.
    topics : dict of str to str
        Role -> topic name used.
    issues : tuple of AnalysisIssue
        Missing topics and data problems found while building the grid.
    """

    sample_rate: float
    joint: SampleSeries | None
    accel: SampleSeries | None
    excitation: SampleSeries | None
    state: SampleSeries | None
    designs: tuple[dict[str, Any], ...]
    load_positions: LoadPositionTrace | None
    controller_parameters: ParameterTrace | None
    topics: Mapping[str, str]
    issues: tuple[AnalysisIssue, ...]

    @property
    def sample_time(self) -> float:
        """``T = 1 / sample_rate`` [s]."""
        return 1.0 / self.sample_rate


@dataclass(frozen=True, eq=False)
class IdentificationRun:
    """One multisine experiment cut out of the bag, ready for ``estimate_frf``.

    Attributes
    ----------
    id : str
        ``ident<run>``.
    run : int
        Run number of the excitation node.
    design : MultisineDesign
        The excitation.
    injection : str
        ``torque`` (additive torque) or ``velocity_setpoint``.
    start_index : int
        Sample ``k0`` of experiment sample 0.
    total_samples, periods, transient_periods : int
        As in the experiment block.
    t_start, t_end : float
        Time of the first and after the last experiment sample [s].
    load_position : float or None
        Load-mass position in force [m].
    load_position_source : str
        Where it came from (topic, ``configuration``, or ``unknown``).
    u : ndarray, shape (n,)
        Torque applied over each sample [N m].
    y : ndarray, shape (p, n)
        Outputs, rows named ``output_names``.
    reference : ndarray, shape (n,)
        The known excitation.
    sample_index : ndarray of int, shape (n,)
        Experiment index ``n`` of each sample (consecutive when ``contiguous``).
    output_names, output_units : tuple of str
        Names and units of the rows of ``y``.
    input_source : str
        How ``u`` was obtained.
    transient_in_data : int
        Periods at the start of the data that the estimator must discard.
    periods_used : tuple of int
        The averaged periods (0-based period numbers of the experiment).
    contiguous : bool
        Whether the data are the whole, gap-free window.
    issues : tuple of AnalysisIssue
        What limited this run.
    """

    id: str
    run: int
    design: MultisineDesign
    injection: str
    start_index: int
    total_samples: int
    periods: int
    transient_periods: int
    t_start: float
    t_end: float
    load_position: float | None
    load_position_source: str
    u: FloatArray
    y: FloatArray
    reference: FloatArray
    sample_index: IntArray
    output_names: tuple[str, ...]
    output_units: tuple[str, ...]
    input_source: str
    transient_in_data: int
    periods_used: tuple[int, ...]
    contiguous: bool
    issues: tuple[AnalysisIssue, ...] = ()


@dataclass(frozen=True, eq=False)
class ClosedLoopTest:
    """A set-point or input-disturbance step test found in ``velocity_controller/state``.

    Attributes
    ----------
    id : str
        ``step<i>`` (numbered in time order).
    kind : {'step_reference', 'step_disturbance'}
        Which signal stepped.
    step_index : int
        Sample ``k`` of the step.
    step_time : float
        ``k T`` [s].
    level_before, level_after : float
        The stepped signal's levels [rad/s or N m]; ``amplitude = after - before``.
    reference_level, disturbance_level : float
        Reference and additive torque before the step (the equilibrium the test starts from).
    time : ndarray, shape (n,)
        ``k T`` of the test window [s].
    index : ndarray of int, shape (n,)
        Sample indices of the window.
    reference, disturbance : ndarray, shape (n,)
        Recorded reference [rad/s] and additive torque [N m] (held over missing samples).
    measured : ndarray, shape (n,)
        Measured motor velocity [rad/s] (NaN where missing).
    measured_acceleration : ndarray or None
        Measured arm acceleration [m/s^2], shape (n,).
    measured_source : str
        Topic of ``measured``.
    kp, ki : float
        Gains in force at the step.
    load_position : float or None
        Load position in force [m].
    load_position_source : str
        Where it came from.
    sim_reference, sim_disturbance : ndarray, shape (m,)
        Controller inputs of the simulation span (deviation variables when
        ``initial_state='equilibrium'``).
    sim_start_index : int
        Sample index of the first sample of the simulation span.
    initial_state : {'rest', 'equilibrium'}
        ``rest``: the simulation starts at sample 0 from rest; ``equilibrium``: at the window
        start, in deviations from the levels before the step.
    controller_parameters : dict
        ``velocity_controller`` parameters recorded in the bag (``parameter_events``) in force
        at the step, flat names (``notch.frequency``); empty when none were recorded.
    issues : tuple of AnalysisIssue
        What limited this test.
    """

    id: str
    kind: TestKind
    step_index: int
    step_time: float
    level_before: float
    level_after: float
    reference_level: float
    disturbance_level: float
    time: FloatArray
    index: IntArray
    reference: FloatArray
    disturbance: FloatArray
    measured: FloatArray
    measured_acceleration: FloatArray | None
    measured_source: str
    kp: float
    ki: float
    load_position: float | None
    load_position_source: str
    sim_reference: FloatArray
    sim_disturbance: FloatArray
    sim_start_index: int
    initial_state: str
    controller_parameters: Mapping[str, Any] = field(default_factory=dict)
    issues: tuple[AnalysisIssue, ...] = ()

    @property
    def amplitude(self) -> float:
        """Step height ``level_after - level_before``."""
        return self.level_after - self.level_before


@dataclass(frozen=True, eq=False)
class Experiments:
    """What :func:`split_experiments` found in a bag.

    Attributes
    ----------
    signals : BagSignals
        The signals on the sample grid.
    identification : tuple of IdentificationRun
        Multisine runs that could be cut into periods.
    closed_loop : tuple of ClosedLoopTest
        Step tests.
    issues : tuple of AnalysisIssue
        Every issue (the reader's, the signals', and those of runs not analysed), in order.
    load_positions : tuple of float
        Distinct load positions of the experiments (and reported in the bag) [m].
    """

    signals: BagSignals
    identification: tuple[IdentificationRun, ...]
    closed_loop: tuple[ClosedLoopTest, ...]
    issues: tuple[AnalysisIssue, ...]
    load_positions: tuple[float, ...] = field(default=())


# ============================================================================ signals
def _find_topic(bag: BagData, role: str) -> TopicData | None:
    suffix, msgtype = TOPIC_SUFFIXES[role]
    exact = "/" + suffix
    if exact in bag.topics and bag.topics[exact].msgtype == msgtype:
        return bag.topics[exact]
    matches = sorted(
        name for name, t in bag.topics.items()
        if t.msgtype == msgtype and name.endswith("/" + suffix)
    )
    return bag.topics[matches[0]] if matches else None


def _grid(topic: TopicData, stamps: NDArray[np.int64], fs: float,
          columns: Mapping[str, FloatArray]) -> SampleSeries:
    """Put the messages of ``topic`` on the sample grid (sorted by k, last duplicate kept)."""
    exact = stamps.astype(np.float64) * fs / _NS
    k = np.rint(exact).astype(np.int64)
    off = int(np.count_nonzero(np.abs(exact - k) > _OFF_GRID))
    order = np.argsort(k, kind="stable")
    ks = k[order]
    last = np.ones(ks.size, dtype=bool)
    if ks.size > 1:
        last[:-1] = ks[1:] != ks[:-1]  # keep the last message of each sample index
    sel = order[last]
    cols = {name: np.asarray(v, dtype=float)[sel] for name, v in columns.items()}
    return SampleSeries(topic.name, ks[last], cols, int(ks.size - np.count_nonzero(last)), off)


def _first_column(values: FloatArray) -> FloatArray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 2:
        return arr[:, 0] if arr.shape[1] else np.full(arr.shape[0], np.nan)
    return arr


def _json_messages(topic: TopicData, issues: list[AnalysisIssue]) -> list[tuple[int, Any]]:
    out = []
    bad = 0
    for i, text in enumerate(topic.fields.get("data", [])):
        try:
            out.append((int(topic.log_time[i]), json.loads(text)))
        except (TypeError, json.JSONDecodeError):
            bad += 1
    if bad:
        issues.append(AnalysisIssue(
            "undecodable", f"{bad} of {topic.count} messages on {topic.name!r} are not JSON; "
            f"the other {topic.count - bad} were used.", topic.name))
    return out


def _sample_rate(bag: BagData, designs: Sequence[dict[str, Any]],
                 joint: TopicData | None, state: TopicData | None,
                 sample_rate: float | None) -> float:
    if sample_rate is not None:
        if not (isinstance(sample_rate, (int, float)) and math.isfinite(sample_rate)
                and sample_rate > 0):
            msg = f"sample_rate must be a positive number of Hz, got {sample_rate!r}."
            raise BagError(msg)
        return float(sample_rate)
    for d in designs:
        fs = d.get("sample_rate")
        if isinstance(fs, (int, float)) and fs > 0:
            return float(fs)
    for topic in (joint, state):
        if topic is not None and topic.stamp is not None and topic.count > 2:
            steps = np.diff(np.unique(topic.stamp))
            steps = steps[steps > 0]
            if steps.size:
                return float(_NS / np.median(steps))
    have = {name: t.count for name, t in bag.topics.items()}
    msg = (f"Bag {str(bag.path)!r} holds neither an excitation design nor stamped "
           f"joint_states / velocity_controller/state messages (it has {have!r}); its sample "
           "rate is unknown, so no experiment can be put on the sample grid.")
    raise BagError(msg)


def extract_signals(bag: BagData, *, sample_rate: float | None = None) -> BagSignals:
    """Put the loop's topics of ``bag`` on the sample grid.

    Parameters
    ----------
    bag : BagData
        From :func:`flexarm_ros.io.read_bag`.
    sample_rate : float, optional
        Sample rate [Hz]; by default the design's, else the median stamp step of
        ``joint_states`` (or of the controller state).

    Returns
    -------
    BagSignals

    Raises
    ------
    BagError
        If the sample rate cannot be determined (no design and no stamped loop topic).
    """
    issues: list[AnalysisIssue] = []
    found = {role: _find_topic(bag, role) for role in TOPIC_SUFFIXES}
    designs: list[dict[str, Any]] = []
    seen: set[str] = set()
    if found["design"] is not None:
        for _, value in _json_messages(found["design"], issues):
            if not isinstance(value, dict):
                continue
            key = json.dumps(value, sort_keys=True)
            if key not in seen:  # latched designs are re-delivered to late subscribers
                seen.add(key)
                designs.append(value)
    fs = _sample_rate(bag, designs, found["joint_states"], found["state"], sample_rate)
    joint = accel = excitation = state = None
    t = found["joint_states"]
    if t is not None:
        joint = _grid(t, t.stamp, fs, {
            "position": _first_column(t.fields["position"]),
            "velocity": _first_column(t.fields["velocity"]),
            "effort": _first_column(t.fields["effort"]),
        })
    t = found["accel"]
    if t is not None:
        accel = _grid(t, t.stamp, fs, {"acceleration": t.fields["linear_acceleration"][:, 1]})
    t = found["excitation"]
    if t is not None:
        excitation = _grid(t, t.stamp, fs, {
            "value": _first_column(t.fields["effort"]),
            "index": _first_column(t.fields["position"]),
        })
    t = found["state"]
    if t is not None:
        names = tuple(t.fields["name"])
        cols = {nm: t.fields["position"][:, j] for j, nm in enumerate(names)}
        state = _grid(t, t.stamp, fs, cols)
    trace = None
    t = found["plant_status"]
    if t is not None:
        times, positions = [], []
        for log, value in _json_messages(t, issues):
            if isinstance(value, dict) and isinstance(value.get("load_position"), (int, float)):
                tt = value.get("time")
                times.append(float(tt) if isinstance(tt, (int, float)) else log / _NS)
                positions.append(float(value["load_position"]))
        if times:
            order = np.argsort(times, kind="stable")
            trace = LoadPositionTrace(np.asarray(times)[order], np.asarray(positions)[order],
                                      t.name)
    for series in (joint, accel, excitation, state):
        if series is not None and series.off_grid:
            issues.append(AnalysisIssue(
                "off_grid", f"{series.off_grid} of {len(series) + series.duplicates} messages on "
                f"{series.topic!r} are stamped more than a quarter sample away from the "
                f"{1e3 / fs:.4g} ms grid; they were assigned to the nearest sample.",
                series.topic))
    topics = {role: t.name for role, t in found.items() if t is not None}
    for role, what in (("joint_states", "the motor velocity and the applied torque (no FRF, "
                                        "no measured step response)"),
                       ("accel", "the arm acceleration (its FRF is not estimated)"),
                       ("excitation", "the recorded excitation (the design's samples are used "
                                      "as the reference instead)"),
                       ("design", "the excitation design (identification runs cannot be "
                                  "located and cut into periods)"),
                       ("state", "the controller state (no closed-loop tests can be found, "
                                 "gains unknown)"),
                       ("plant_status", "the simulator status (load positions unknown)")):
        if role not in topics:
            suffix, msgtype = TOPIC_SUFFIXES[role]
            issues.append(AnalysisIssue(
                "missing_topic", f"Topic {suffix!r} ({msgtype}) is not in the bag: no data on "
                f"{what}.", "/" + suffix))
    params = _parameter_trace(bag, found["joint_states"] or found["state"])
    if params is not None:
        topics["parameter_events"] = params.topic
    return BagSignals(fs, joint, accel, excitation, state, tuple(designs), trace, params,
                      topics, tuple(issues))


# ============================================================================ load positions
def _load_position(signals: BagSignals, t0: float, t1: float, default: float | None,
                   experiment: str, issues: list[AnalysisIssue]) -> tuple[float | None, str]:
    trace = signals.load_positions
    if trace is not None:
        value, seen = trace.in_force(t0, t1)
        if value is not None:
            if len(seen) > 1:
                issues.append(AnalysisIssue(
                    "load_position_changed", f"{experiment}: the load position changed during "
                    f"the experiment ({', '.join(f'{v:g}' for v in seen)} m reported); the "
                    f"value in force at its start, {value:g} m, was used.", trace.topic,
                    experiment))
            return value, trace.topic
    if default is not None:
        issues.append(AnalysisIssue(
            "load_position_assumed", f"{experiment}: no load position is recorded in the bag; "
            f"the configured {default:g} m was assumed for the model comparison.", None,
            experiment))
        return float(default), "configuration"
    return None, "unknown"


# ============================================================================ identification
def _design_of(data: dict[str, Any], index: int, issues: list[AnalysisIssue]
               ) -> tuple[MultisineDesign, dict[str, Any]] | None:
    try:
        design = MultisineDesign.from_dict({k: v for k, v in data.items() if k != "experiment"})
    except IdentificationError as err:
        issues.append(AnalysisIssue(
            "bad_design", f"excitation/design message {index + 1} is not a valid multisine "
            f"design ({err}); that run was not analysed.", None))
        return None
    exp = data.get("experiment")
    need = ("start_index", "total_samples", "transient_periods")
    if not isinstance(exp, dict) or any(not isinstance(exp.get(k), int) for k in need):
        issues.append(AnalysisIssue(
            "no_experiment", f"excitation/design message {index + 1} has no complete "
            f"'experiment' block ({', '.join(need)}), so the start of its run is unknown; that "
            "run was not analysed.", None))
        return None
    return design, exp


def _run(signals: BagSignals, design: MultisineDesign, exp: dict[str, Any], run_id: str,
         default_position: float | None, issues: list[AnalysisIssue]) -> IdentificationRun | None:
    run_issues: list[AnalysisIssue] = []
    fs = signals.sample_rate
    n_per = design.period_samples
    if abs(design.sample_rate - fs) > 1e-9 * fs:
        issues.append(AnalysisIssue(
            "sample_rate", f"{run_id}: the design's sample rate {design.sample_rate:g} Hz differs "
            f"from the bag's {fs:g} Hz; the run was not analysed.", None, run_id))
        return None
    k0 = int(exp["start_index"])
    total = int(exp["total_samples"])
    tp = int(exp["transient_periods"])
    n_periods = total // n_per
    periods = int(exp.get("periods", n_periods - tp))
    n = np.arange(n_periods * n_per, dtype=np.int64)
    k = k0 + n
    t0, t1 = k0 / fs, (k0 + total) / fs
    if signals.joint is None:
        issues.append(AnalysisIssue(
            "missing_topic", f"{run_id}: no joint_states, so neither the torque nor the motor "
            "velocity is known; the run was not analysed.", None, run_id))
        return None
    joint = signals.joint
    # input: torque applied over [kT, (k+1)T) = effort reported with sample k + 1
    u = joint.at(k + 1, "effort")
    input_source = f"{joint.topic} effort[0] of sample k+1 (torque applied over [kT, (k+1)T))"
    state = signals.state
    if not np.any(np.isfinite(u)) and state is not None and state.has("command"):
        u = state.at(k, "command")
        input_source = f"{state.topic} command (u + d) of sample k"
        run_issues.append(AnalysisIssue(
            "input_fallback", f"{run_id}: {joint.topic} carries no effort; the controller's "
            "command u + d was used as the plant input (no drive torque limit seen).",
            joint.topic, run_id))
    outputs: list[tuple[str, str, FloatArray, str]] = [
        ("motor_velocity", "rad/s", joint.at(k, "velocity"), joint.topic)]
    if signals.accel is not None:
        outputs.append(("arm_acceleration", "m/s^2", signals.accel.at(k, "acceleration"),
                        signals.accel.topic))
    if signals.excitation is not None:
        r = signals.excitation.at(k, "value")
        idx = signals.excitation.at(k, "index")
        wrong = np.isfinite(idx) & (idx != n)
        if np.any(wrong):
            first = int(np.flatnonzero(wrong)[0])
            run_issues.append(AnalysisIssue(
                "index_mismatch", f"{run_id}: {int(wrong.sum())} excitation/signal samples carry "
                f"an experiment index different from k - k0 (first at n = {first}); those "
                "samples were treated as missing.", signals.excitation.topic, run_id))
            r = np.where(wrong, np.nan, r)
    else:
        r = design.samples_at(n)
    ref_topic = signals.excitation.topic if signals.excitation is not None else "design"
    # (label, values, topic, output name or None)
    channels: list[tuple[str, FloatArray, str, str | None]] = [
        ("torque (input)", u, input_source.split()[0], None),
        ("excitation (reference)", r, ref_topic, None),
    ] + [(name, y, topic, name) for name, _, y, topic in outputs]

    def complete(values: FloatArray) -> NDArray[np.bool_]:
        return np.isfinite(values).reshape(n_periods, n_per).all(axis=1)

    ok = {label: complete(values) for label, values, _, _ in channels}
    base = ok["torque (input)"] & ok["excitation (reference)"]
    # an extra output incomplete in too many periods is dropped rather than sink the others
    kept_outputs = []
    for name, unit, y, topic in outputs:
        enough_alone = np.count_nonzero((base & ok["motor_velocity"])[tp:]) >= 2
        if name != "motor_velocity" and enough_alone and np.count_nonzero(
                (base & ok[name])[tp:]) < 2:
            missing = int(np.count_nonzero(~np.isfinite(y)))
            run_issues.append(AnalysisIssue(
                "channel_dropped", f"{run_id}: {name} ({topic}) lacks {missing} of {y.size} "
                "samples, leaving fewer than 2 complete periods; its FRF was not estimated, the "
                "other channels were.", topic, run_id))
            continue
        kept_outputs.append((name, unit, y, topic))
    kept_names = {o[0] for o in kept_outputs}
    used = [c for c in channels if c[3] is None or c[3] in kept_names]
    good = np.ones(n_periods, dtype=bool)
    for label, _, _, _ in used:
        good &= ok[label]
    averaged = list(range(tp, n_periods))
    usable = [p for p in averaged if good[p]]
    last_k = int(joint.index[-1]) if len(joint) else k0 - 1
    truncated_at = max(0, last_k - k0 + 1) if last_k < k0 + total - 1 else None
    if len(usable) < 2:
        why = []
        for label, values, topic, _ in used:
            miss = int(np.count_nonzero(~np.isfinite(values)))
            if miss:
                why.append(f"{label} from {topic}: {miss} of {values.size} samples missing")
        if truncated_at is not None:
            why.insert(0, f"the bag ends at experiment sample {truncated_at} of {total}")
        issues.extend(run_issues)
        issues.append(AnalysisIssue(
            "run_not_analysed", f"{run_id}: fewer than 2 complete averaged periods of "
            f"{n_per} samples ({len(usable)} of {periods}); the FRF was not estimated"
            + (f" ({'; '.join(why)})" if why else "") + ".", None, run_id))
        return None
    dropped = [p for p in averaged if p not in usable]
    contiguous = not dropped and bool(np.all(good[:tp]))
    if dropped:
        reasons = []
        for label, values, topic, _ in used:
            bad = [p for p in dropped if not np.isfinite(values[p * n_per:(p + 1) * n_per]).all()]
            if bad:
                miss = sum(int(np.count_nonzero(~np.isfinite(values[p * n_per:(p + 1) * n_per])))
                           for p in bad)
                reasons.append(f"{miss} samples of {label} ({topic}) missing in period(s) "
                               f"{_ranges(bad)}")
        kind = "truncated_run" if truncated_at is not None else "gaps"
        end = (f"the bag ends at experiment sample {truncated_at} of {total}; "
               if truncated_at is not None else "")
        run_issues.append(AnalysisIssue(
            kind, f"{run_id}: {end}{'; '.join(reasons)}. Those periods were left out: "
            f"{len(usable)} of {periods} periods averaged (periods {_ranges(usable)}).", None,
            run_id))
    if contiguous:
        sel = np.arange(n_periods * n_per)
        transient_in_data = tp
    else:
        sel = np.concatenate([np.arange(p * n_per, (p + 1) * n_per) for p in usable])
        transient_in_data = 0
    position, source = _load_position(signals, t0, t1, default_position, run_id, run_issues)
    y = np.vstack([o[2][sel] for o in kept_outputs])
    return IdentificationRun(
        id=run_id,
        run=int(exp.get("run", 0) or 0),
        design=design,
        injection=str(exp.get("injection", design.signal_name)),
        start_index=k0,
        total_samples=total,
        periods=periods,
        transient_periods=tp,
        t_start=t0,
        t_end=t1,
        load_position=position,
        load_position_source=source,
        u=u[sel],
        y=y,
        reference=r[sel],
        sample_index=n[sel],
        output_names=tuple(o[0] for o in kept_outputs),
        output_units=tuple(o[1] for o in kept_outputs),
        input_source=input_source,
        transient_in_data=transient_in_data,
        periods_used=tuple(usable),
        contiguous=contiguous,
        issues=tuple(run_issues),
    )


def _ranges(values: Sequence[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``'0-2, 5, 7-8'``."""
    out: list[str] = []
    vals = sorted(values)
    i = 0
    while i < len(vals):
        j = i
        while j + 1 < len(vals) and vals[j + 1] == vals[j] + 1:
            j += 1
        out.append(str(vals[i]) if i == j else f"{vals[i]}-{vals[j]}")
        i = j + 1
    return ", ".join(out)


# ============================================================================ closed-loop tests
def _constant_runs(x: FloatArray, tol: float) -> list[tuple[int, int]]:
    """Maximal runs ``[a, b)`` of (nearly) equal consecutive finite values."""
    if x.size == 0:
        return []
    change = np.ones(x.size, dtype=bool)
    change[1:] = ~(np.abs(np.diff(x)) <= tol)
    change |= ~np.isfinite(x)
    starts = np.flatnonzero(change)
    ends = np.append(starts[1:], x.size)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if np.isfinite(x[a])]


def _held(series: SampleSeries, k: IntArray, name: str) -> FloatArray:
    """Column ``name`` at ``k``, holding the last value over missing samples."""
    col = series.values[name]
    pos = np.searchsorted(series.index, k, side="right") - 1
    out = np.where(pos >= 0, col[np.clip(pos, 0, None)], np.nan)
    return out


def _closed_loop_tests(signals: BagSignals, runs: Sequence[IdentificationRun],
                       default_position: float | None, *, min_duration: float,
                       min_level_before: float, pre_time: float, max_duration: float,
                       issues: list[AnalysisIssue]) -> list[ClosedLoopTest]:
    state = signals.state
    if state is None or len(state) < 3:
        return []
    for col in ("reference", "additive_torque", "kp", "ki"):
        if col not in state.values:
            issues.append(AnalysisIssue(
                "state_layout", f"{state.topic} has no column {col!r} (columns "
                f"{sorted(state.values)!r}); closed-loop tests cannot be found.", state.topic))
            return []
    fs = signals.sample_rate
    idx = state.index
    # watchdog records (NaN reference) are not samples of the loop
    valid = np.isfinite(state.values["reference"])
    kk = idx[valid]
    if kk.size < 3:
        return []
    r = state.values["reference"][valid]
    d = state.values["additive_torque"][valid]
    min_after = max(3, round(min_duration * fs))
    min_before = max(1, round(min_level_before * fs))
    candidates: list[tuple[int, TestKind, int, int, float, float]] = []
    for kind, x in (("step_reference", r), ("step_disturbance", d)):
        scale = max(1.0, float(np.nanmax(np.abs(x)))) if x.size else 1.0
        runs_c = _constant_runs(x, 1e-9 * scale)
        for (a0, b0), (a1, b1) in zip(runs_c, runs_c[1:], strict=False):
            if b0 != a1:
                continue
            if kk[a1] - kk[a1 - 1] > 1:  # a gap at the change: the step instant is unknown
                issues.append(AnalysisIssue(
                    "gaps", f"A {kind.split('_')[1]} change at t = {kk[a1] / fs:.4f} s follows "
                    f"a gap of {int(kk[a1] - kk[a1 - 1] - 1)} samples in {state.topic}; its "
                    "step instant is unknown and it was not analysed.", state.topic))
                continue
            after = int(kk[b1 - 1] - kk[a1] + 1)
            before = int(kk[b0 - 1] - kk[a0] + 1)
            from_rest = kk[a0] == 0 and a0 == 0
            if after < min_after or (before < min_before and not from_rest):
                continue
            candidates.append((int(kk[a1]), kind, int(kk[a0]), int(kk[b1 - 1]),
                               float(x[a0]), float(x[a1])))
        # a step at the very first sample of a bag that starts at sample 0 (loop at rest)
        if runs_c and kk[0] == 0 and runs_c[0][0] == 0 and abs(x[0]) > 1e-12 * scale:
            a1, b1 = runs_c[0]
            if int(kk[b1 - 1] + 1) >= min_after:
                candidates.append((0, kind, 0, int(kk[b1 - 1]), 0.0, float(x[0])))
    candidates.sort()
    # a test ends before the next change of either signal
    changes = np.unique(np.concatenate([
        kk[np.flatnonzero(~(np.abs(np.diff(x)) <= 1e-9 * max(1.0, float(np.nanmax(np.abs(x))))))
           + 1] for x in (r, d)]))
    tests: list[ClosedLoopTest] = []
    ident_windows = [(run.start_index, run.start_index + run.total_samples) for run in runs]
    for number, (ks, kind, k_first, k_last, before, after) in enumerate(candidates, start=1):
        test_id = f"step{number}"
        t_issues: list[AnalysisIssue] = []
        if any(a <= ks < b for a, b in ident_windows):
            continue
        pre = min(round(pre_time * fs), ks - k_first)
        later = changes[changes > ks]
        k_end = min(k_last, ks + round(max_duration * fs) - 1,
                    int(later[0]) - 1 if later.size else k_last)
        window = np.arange(ks - pre, k_end + 1, dtype=np.int64)
        ref = _held(state, window, "reference")
        dist = _held(state, window, "additive_torque")
        missing = np.count_nonzero(~np.isin(window, kk))
        if missing:
            t_issues.append(AnalysisIssue(
                "gaps", f"{test_id}: {missing} of {window.size} samples of {state.topic} are "
                "missing in the test window; reference and disturbance were held over them.",
                state.topic, test_id))
        if signals.joint is not None and signals.joint.has("velocity"):
            measured = signals.joint.at(window, "velocity")
            source = signals.joint.topic
        else:
            measured = state.at(window, "feedback") if "feedback" in state.values else (
                np.full(window.size, np.nan))
            source = state.topic
        miss_y = int(np.count_nonzero(~np.isfinite(measured)))
        if miss_y:
            t_issues.append(AnalysisIssue(
                "gaps", f"{test_id}: {miss_y} of {window.size} samples of the measured velocity "
                f"({source}) are missing; the prediction errors use the {window.size - miss_y} "
                "present.", source, test_id))
        acc = signals.accel.at(window, "acceleration") if signals.accel is not None else None
        kp = float(_held(state, np.array([ks]), "kp")[0])
        ki = float(_held(state, np.array([ks]), "ki")[0])
        gains_k = _held(state, window, "kp"), _held(state, window, "ki")
        if np.nanmax(np.abs(gains_k[0] - kp)) > 0 or np.nanmax(np.abs(gains_k[1] - ki)) > 0:
            t_issues.append(AnalysisIssue(
                "gains_changed", f"{test_id}: the gains changed during the test; the prediction "
                f"uses those in force at the step (kp = {kp:g}, ki = {ki:g}).", state.topic,
                test_id))
        r0 = float(ref[0]) if pre else 0.0
        d0 = float(dist[0]) if pre else 0.0
        # simulation span: from sample 0 at rest when the whole history is known
        history = np.arange(0, k_end + 1, dtype=np.int64)
        hist_ok = (kk[0] == 0 and np.all(np.isin(history, kk)))
        if hist_ok:
            hk = _held(state, history, "kp")
            hi = _held(state, history, "ki")
            hist_ok = bool(np.all(hk == kp) and np.all(hi == ki))
        if hist_ok:
            sim_r = _held(state, history, "reference")
            sim_d = _held(state, history, "additive_torque")
            sim_start, initial = 0, "rest"
        else:
            sim_r, sim_d = ref - r0, dist - d0
            sim_start, initial = int(window[0]), "equilibrium"
            if pre == 0:
                t_issues.append(AnalysisIssue(
                    "no_pre_window", f"{test_id}: no samples before the step are recorded; the "
                    "loop is assumed at rest before it.", state.topic, test_id))
        if initial == "equilibrium" and pre > 0 and np.any(np.isfinite(measured[:pre])):
            offset = abs(float(np.nanmean(measured[:pre])) - r0)
            response = float(np.nanmax(np.abs(measured[pre:] - r0))) if window.size > pre else 0.0
            if response > 0 and offset > 1e-3 * response:
                t_issues.append(AnalysisIssue(
                    "not_settled", f"{test_id}: before the step the velocity is on average "
                    f"{offset:.3g} rad/s off the set-point {r0:g} rad/s "
                    f"({100 * offset / response:.2g} % of the response): the loop had not "
                    "settled, but the prediction starts from equilibrium, so its error contains "
                    "the decay of that residual motion.",
                    source, test_id))
        params: dict[str, Any] = {}
        if signals.controller_parameters is not None:
            params = signals.controller_parameters.in_force(ks / fs)
            when = signals.controller_parameters.time
            if np.any((when > ks / fs) & (when <= k_end / fs)):
                t_issues.append(AnalysisIssue(
                    "parameters_changed", f"{test_id}: controller parameters changed during "
                    "the test; the prediction uses those in force at the step.",
                    signals.controller_parameters.topic, test_id))
        t0 = ks / fs
        position, psource = _load_position(signals, t0, k_end / fs, default_position, test_id,
                                           t_issues)
        tests.append(ClosedLoopTest(
            id=test_id, kind=kind, step_index=ks, step_time=t0, level_before=before,
            level_after=after, reference_level=r0, disturbance_level=d0,
            time=window / fs, index=window, reference=ref, disturbance=dist,
            measured=measured, measured_acceleration=acc, measured_source=source,
            kp=kp, ki=ki, load_position=position, load_position_source=psource,
            sim_reference=np.asarray(sim_r, float), sim_disturbance=np.asarray(sim_d, float),
            sim_start_index=sim_start, initial_state=initial,
            controller_parameters=params, issues=tuple(t_issues)))
    # renumber in time order after the identification windows were skipped
    return [_renumber(t, i) for i, t in enumerate(tests, start=1)]


def _renumber(test: ClosedLoopTest, number: int) -> ClosedLoopTest:
    new_id = f"step{number}"
    if new_id == test.id:
        return test
    issues = tuple(AnalysisIssue(i.kind, i.message.replace(test.id, new_id, 1), i.topic, new_id,
                                 i.source) for i in test.issues)
    return ClosedLoopTest(**{**{f: getattr(test, f) for f in test.__dataclass_fields__},
                             "id": new_id, "issues": issues})


# ============================================================================ entry point
def split_experiments(
    bag: BagData,
    *,
    sample_rate: float | None = None,
    default_load_position: float | None = None,
    min_duration: float = 0.1,
    min_level_before: float = 0.02,
    pre_time: float = 0.05,
    max_duration: float = 5.0,
) -> Experiments:
    """Find the identification runs and closed-loop step tests of a bag.

    Parameters
    ----------
    bag : BagData
        From :func:`flexarm_ros.io.read_bag`.
    sample_rate : float, optional
        Sample rate [Hz] (default: the design's, else from the stamps).
    default_load_position : float, optional
        Load position [m] assumed when the bag records none (an issue says so).
    min_duration : float
        Shortest level after a step that makes a test [s].
    min_level_before : float
        Shortest level before a step [s] (unless the bag starts at sample 0).
    pre_time : float
        Samples before the step included in a test window [s].
    max_duration : float
        Longest test window after the step [s].

    Returns
    -------
    Experiments
        Runs, tests and every issue (the reader's first).

    Raises
    ------
    BagError
        If the sample rate cannot be determined.
    """
    issues: list[AnalysisIssue] = [
        AnalysisIssue(i.kind, i.message, i.topic, None, "bag") for i in bag.issues]
    signals = extract_signals(bag, sample_rate=sample_rate)
    issues.extend(signals.issues)
    runs: list[IdentificationRun] = []
    for i, data in enumerate(signals.designs):
        parsed = _design_of(data, i, issues)
        if parsed is None:
            continue
        design, exp = parsed
        run_id = f"ident{int(exp.get('run', i + 1) or i + 1)}"
        if any(r.id == run_id for r in runs):
            run_id = f"ident{i + 1}"
        run = _run(signals, design, exp, run_id, default_load_position, issues)
        if run is not None:
            runs.append(run)
            issues.extend(run.issues)
    if signals.excitation is not None and not signals.designs:
        n_exp = int(np.count_nonzero(np.isfinite(signals.excitation.values["index"])))
        issues.append(AnalysisIssue(
            "no_design", f"No excitation/design message: {n_exp} samples of excitation/signal "
            "belong to an experiment, but its period and lines are unknown, so no FRF was "
            "estimated.", signals.topics.get("excitation")))
    tests = _closed_loop_tests(signals, runs, default_load_position, min_duration=min_duration,
                               min_level_before=min_level_before, pre_time=pre_time,
                               max_duration=max_duration, issues=issues)
    for test in tests:
        issues.extend(test.issues)
    positions = {round(r.load_position, 9) for r in runs if r.load_position is not None}
    positions |= {round(t.load_position, 9) for t in tests if t.load_position is not None}
    if signals.load_positions is not None:
        positions |= {round(float(v), 9) for v in signals.load_positions.position}
    return Experiments(signals, tuple(runs), tuple(tests), tuple(issues),
                       tuple(sorted(positions)))
