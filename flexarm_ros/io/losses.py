"""Detection of lost messages on a sample-periodic topic from its header stamps (no ROS imports).

A topic that carries one message per sample (``joint_states``, ``accel``, ``torque_cmd``,
``/clock`` of the flexarm graph) has header stamps on a grid ``t_k = t_0 + k T``. A reader that
sees the stamp step from ``t`` to ``t + m T`` with ``m > 1`` has lost ``m - 1`` messages — in
DDS (a keep-last history overwritten before it was delivered) or in its own queue. The detector
learns ``T`` as the median of its first stamp steps, so it needs no configuration; steps are
rounded to whole periods (real-time stamps jitter). A repeated stamp (a lock-step
re-send) is counted as a duplicate, a step back as out of order; neither is a loss.

The recorder node runs one :class:`StampLossDetector` per recorded sample topic and reports the
counts in its ``~/status`` and in the bag's ``metadata.yaml`` (``custom_data``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SETTLE_STEPS", "StampLossDetector", "stamp_ns"]

_STAMP = struct.Struct("<iI")
#: Positive stamp steps whose median is taken as the sample period.
SETTLE_STEPS = 32  # builtin_interfaces/Time: int32 sec, uint32 nanosec


def stamp_ns(cdr: bytes | memoryview) -> int | None:
    """The leading ``builtin_interfaces/Time`` of a CDR message [ns], or None if too short.

    Valid for every type whose first field is a ``std_msgs/Header`` or a ``Time``
    (``sensor_msgs/JointState``, ``sensor_msgs/Imu``, ``rosgraph_msgs/Clock``, ``*Stamped``):
    the 4-byte encapsulation header is followed by the stamp at offset 4, aligned.
    """
    if len(cdr) < 12:
        return None
    sec, nsec = _STAMP.unpack_from(cdr, 4)
    little = cdr[1] == 1  # encapsulation CDR_LE (0x0001) / CDR_BE (0x0000)
    if not little:
        sec, nsec = struct.unpack_from(">iI", cdr, 4)
    return sec * 1_000_000_000 + nsec


@dataclass
class StampLossDetector:
    """Counts messages missing between consecutive header stamps of one periodic topic.

    The sample period is the median of the first :data:`SETTLE_STEPS` positive stamp steps (so
    an early gap or real-time jitter does not bias it); until then the counts are provisional,
    computed with the median of the steps seen so far. A step of more than 1.5 periods is a gap
    of ``round(step / T) - 1`` messages; a message that arrives late into a gap (a step back)
    takes one back.

    Attributes
    ----------
    received : int
        Messages fed.
    duplicates, out_of_order : int
        Steps of zero (re-sends) and steps back.
    """

    received: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    _last: int | None = None
    _early: list[tuple[int, int]] = field(default_factory=list)  # (step, stamp before) to settle
    _period: int = 0  # settled period [ns]
    _missing: int = 0  # after settling
    _gaps: int = 0
    _late: int = 0
    _first_gap: int = 0

    def add(self, stamp: int) -> None:
        """Feed the stamp [ns] of the next message in arrival order."""
        self.received += 1
        last = self._last
        if last is None:
            self._last = stamp
            return
        step = stamp - last
        if step == 0:
            self.duplicates += 1
            return
        if step < 0:
            self.out_of_order += 1
            self._late += 1
            return
        self._last = stamp
        if not self._period:
            self._early.append((step, last))
            if len(self._early) >= SETTLE_STEPS:
                self._period = self._median()
                for s, before in self._early:
                    self._count(s, before)
                self._early = []
            return
        self._count(step, last)

    def _median(self) -> int:
        return int(np.median([s for s, _ in self._early])) if self._early else 0

    def _count(self, step: int, before: int) -> None:
        if step > 1.5 * self._period:
            self._gaps += 1
            self._missing += round(step / self._period) - 1
            if not self._first_gap:
                self._first_gap = before

    def _totals(self) -> tuple[int, int, int, int]:
        """(period, missing, gaps, first gap stamp), provisional before settling."""
        if self._period:
            return self._period, self._missing, self._gaps, self._first_gap
        period = self._median()
        big = [(s, b) for s, b in self._early if period and s > 1.5 * period]
        missing = sum(round(s / period) - 1 for s, _ in big)
        return period, missing, len(big), big[0][1] if big else 0

    @property
    def period_ns(self) -> int:
        """The sample period [ns] (0 before two distinct stamps)."""
        return self._totals()[0]

    @property
    def missing(self) -> int:
        """Messages missing, summed over all gaps, less those that arrived late."""
        return max(0, self._totals()[1] - self._late)

    @property
    def gaps(self) -> int:
        """Steps of more than 1.5 periods."""
        return self._totals()[2]

    @property
    def first_gap_ns(self) -> int:
        """Stamp [ns] before the first gap (0 if none)."""
        return self._totals()[3]

    def as_dict(self) -> dict[str, float | int]:
        """The counts as a JSON-ready mapping (period and stamp in seconds)."""
        return {
            "received": self.received,
            "missing": self.missing,
            "gaps": self.gaps,
            "duplicates": self.duplicates,
            "out_of_order": self.out_of_order,
            "period": self.period_ns / 1e9,
            "first_gap_stamp": self.first_gap_ns / 1e9,
        }
