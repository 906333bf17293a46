"""Helpers of the fault-injection tests."""

from __future__ import annotations

from typing import Any


def reliable(depth: int = 10_000) -> Any:
    """Reliable keep-last ``depth``: a probe's recording of a reliable topic."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)
