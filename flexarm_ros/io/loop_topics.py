"""The loop topics of the node graph: one QoS rule per timing mode, one rate, one sample grid.

No ROS imports: :mod:`flexarm_ros.nodes._common` builds the rclpy ``QoSProfile`` from the
:class:`QosSpec` returned here, the launch files and ``flexarm demo`` pass
:func:`graph_parameters` to every node.

The rule (:func:`loop_qos`)
---------------------------
Every loop node of one graph (``plant_sim`` or ``drive_bridge``, ``velocity_controller``,
``excitation``, ``frf_estimator``) gets the same ``timing_mode`` and ``sample_rate``
(:func:`graph_parameters`); the QoS of each end of a loop topic is a function of the topic's role
and of the timing mode only, never of a per-node switch:

============  ===================================  ==========================================
role          lock-step (publisher / subscriber)   real time (publisher / subscriber)
============  ===================================  ==========================================
sensor        reliable 1000 / reliable 1000        best effort 5 / best effort 5
command       reliable 1000 / reliable 10          reliable 1000 / best effort 5
signal        reliable 1000 / reliable 1000        reliable 1000 / reliable 1000
============  ===================================  ==========================================

Lock-step needs reliability from both sides (a sample lost in transport would cost a
``lock_step.timeout`` and a sample with the held command; the plant's writer repairs it only for a
reliable reader), so both ends are reliable there. In real time the sensor streams are sensor
data (best effort, REP 2003 / ``qos_profile_sensor_data``) and every sensor or command
subscriber is best effort, which connects to a best-effort and to a reliable publisher alike.
``excitation/signal`` is reliable in both modes on both ends (one publisher of this package).
Every reliable publisher keeps 1000 samples: its keep-last history must hold what a stalled
reader (the recorder, the estimator) has not acknowledged yet — with 10, a recorder stopped for
0.5 s lost 16 of 1500 ``torque_cmd`` messages (``test_recorder.py``).
A subscriber may ask for a deeper history (``depth``): depth never breaks a match.

Whatever timing mode a node is given, a subscriber of a real-time graph matches any publisher,
and in a graph whose nodes all got the same mode every pair matches; the one unmatched pair left,
a lock-step (reliable) reader of a real-time (best-effort) sensor writer, needs two nodes given
different modes, which the launch files and the demo cannot do (they pass one value to all) and
which the nodes report as an incompatible-QoS warning.

Sample grid
-----------
Sample ``k`` of a graph running at ``sample_rate`` is stamped ``k T`` (``T = 1/sample_rate``,
integer nanoseconds :func:`sample_stamp_ns`). A drive's samples are SYNC cycles: cycle ``c`` is
sample ``k0 + c`` (:class:`SyncGrid`), ``k0`` the grid index nearest to the first SYNC's clock
time in real time (0 in lock-step), so its stamps lie on the grid even though the SYNC times jitter.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from fractions import Fraction
from typing import Literal

from flexarm_ros.errors import ConfigError

__all__ = [
    "GRAPH_PARAMETERS",
    "LOOP_NODES",
    "LOOP_TOPICS",
    "QosSpec",
    "SyncGrid",
    "TimingMode",
    "TopicRole",
    "graph_parameters",
    "loop_qos",
    "sample_stamp_ns",
]


class TimingMode(str, enum.Enum):
    """How the plant advances: ``lock_step`` (on each command, simulated time) or ``real_time``."""

    LOCK_STEP = "lock_step"
    REAL_TIME = "real_time"

    @classmethod
    def parse(cls, value: str | TimingMode) -> TimingMode:
        """The mode named ``value``; :class:`~flexarm_ros.errors.ConfigError` for another name."""
        try:
            return cls(value)
        except ValueError:
            msg = f"Parameter 'timing_mode' must be 'real_time' or 'lock_step', got {value!r}."
            raise ConfigError(msg) from None


class TopicRole(str, enum.Enum):
    """Role of a loop topic, which decides its QoS (:func:`loop_qos`)."""

    SENSOR = "sensor"      # joint_states, accel: one message per sample from the plant
    COMMAND = "command"    # torque_cmd, velocity_cmd: the answer to a sample
    SIGNAL = "signal"      # excitation/signal: values stamped with future samples


#: Loop topics (relative names) and their roles.
LOOP_TOPICS: dict[str, TopicRole] = {
    "joint_states": TopicRole.SENSOR,
    "accel": TopicRole.SENSOR,
    "torque_cmd": TopicRole.COMMAND,
    "velocity_cmd": TopicRole.COMMAND,
    "excitation/signal": TopicRole.SIGNAL,
    "torque_offset": TopicRole.SIGNAL,  # the controller's additive input (remapped onto the signal)
}


@dataclass(frozen=True)
class QosSpec:
    """A QoS description: reliability and keep-last depth (volatile durability)."""

    reliable: bool
    depth: int

    def describe(self) -> str:
        """E.g. ``'reliable, keep last 1000'``."""
        return f"{'reliable' if self.reliable else 'best effort'}, keep last {self.depth}"


_DEEP = 1000  # a reliable keep-last writer overwrites what a stalled reader has not acknowledged
_SENSOR_DEPTH = 5  # qos_profile_sensor_data


def loop_qos(
    role: TopicRole | str,
    timing_mode: TimingMode | str,
    end: Literal["publisher", "subscriber"],
    *,
    depth: int | None = None,
) -> QosSpec:
    """QoS of one end of a loop topic (the table of the module docstring).

    Parameters
    ----------
    role : TopicRole or str
        The topic's role (``LOOP_TOPICS[name]``).
    timing_mode : TimingMode or str
        The graph's timing mode.
    end : {'publisher', 'subscriber'}
        Which end of the topic.
    depth : int, optional
        History depth instead of the rule's (a reader that buffers more); at least 1.

    Returns
    -------
    QosSpec
        Reliability and depth.
    """
    role = TopicRole(role)
    mode = TimingMode.parse(timing_mode)
    if end not in ("publisher", "subscriber"):
        msg = f"end must be 'publisher' or 'subscriber', got {end!r}."
        raise ConfigError(msg)
    if role is TopicRole.COMMAND and end == "publisher":
        spec = QosSpec(reliable=True, depth=_DEEP)  # recorded: the history holds a reader stall
    elif role is TopicRole.SIGNAL or mode is TimingMode.LOCK_STEP:
        spec = QosSpec(reliable=True, depth=10 if role is TopicRole.COMMAND else _DEEP)
    else:
        spec = QosSpec(reliable=False, depth=_SENSOR_DEPTH)
    if depth is not None:
        if int(depth) < 1:
            msg = f"A QoS history depth must be at least 1, got {depth!r}."
            raise ConfigError(msg)
        spec = QosSpec(reliable=spec.reliable, depth=int(depth))
    return spec


#: The parameters that every loop node of one graph gets with one value (:func:`graph_parameters`).
GRAPH_PARAMETERS = ("timing_mode", "sample_rate")
#: The nodes that declare :data:`GRAPH_PARAMETERS` (the plant is ``plant_sim`` or ``drive_bridge``).
LOOP_NODES = ("plant_sim", "drive_bridge", "velocity_controller", "excitation", "frf_estimator")


def graph_parameters(timing_mode: TimingMode | str, sample_rate: object) -> dict[str, object]:
    """The parameters that every loop node of one graph gets with the same value.

    The launch files pass this dict to every node and ``flexarm demo`` passes it as ``-p``
    arguments, so the nodes of one graph cannot disagree on timing mode (hence QoS) or rate.
    """
    mode = TimingMode.parse(timing_mode)
    try:
        rate = float(sample_rate)
    except (TypeError, ValueError):
        rate = float("nan")
    if not rate > 0.0:
        msg = f"The graph's sample_rate must be > 0 Hz, got {sample_rate!r}."
        raise ConfigError(msg)
    return {"timing_mode": mode.value, "sample_rate": rate}


def sample_stamp_ns(k: int, sample_rate: float) -> int:
    """Stamp of sample ``k`` [ns]: ``round(k * 1e9 / sample_rate)`` in exact arithmetic.

    Exact also for the indices of wall-clock stamps (``k`` ~ 1e12 at 1 kHz), where the float
    product ``k * 1e9`` (~1e21) is off by up to 2**17 ns.
    """
    period = 1e9 / float(sample_rate)
    if period.is_integer():
        return int(k) * int(period)
    return round(Fraction(int(k)) * 1_000_000_000 / Fraction(float(sample_rate)))


@dataclass
class SyncGrid:
    """Maps a drive's SYNC cycles onto the sample grid (the one place that does so).

    Cycle ``c`` is sample ``k0 + c``; ``k0`` is fixed by the first cycle mapped:
    ``round(sync_time * sample_rate)`` in real time (raw SYNC clock times jitter, their grid
    indices do not), 0 in lock-step.
    """

    sample_rate: float
    timing_mode: TimingMode = TimingMode.REAL_TIME
    k0: int | None = None
    last_cycle: int | None = None
    repeated: int = 0  # samples dropped: a second answer labelled with a cycle already stamped

    def stamp_ns(self, cycle: int, sync_time_ns: int) -> int | None:
        """Grid stamp [ns] of SYNC ``cycle`` sent at clock time ``sync_time_ns``.

        None (counted in :attr:`repeated`) for a cycle not after the last one stamped: a real
        time drive whose answer came late delivers two samples within one SYNC period, and a
        sample index must not be published twice.
        """
        cycle = int(cycle)
        if self.last_cycle is not None and cycle <= self.last_cycle:
            self.repeated += 1
            return None
        self.last_cycle = cycle
        if self.k0 is None:
            if TimingMode.parse(self.timing_mode) is TimingMode.LOCK_STEP:
                self.k0 = 0
            else:
                self.k0 = round(int(sync_time_ns) * 1e-9 * self.sample_rate) - cycle
        return sample_stamp_ns(self.k0 + cycle, self.sample_rate)
