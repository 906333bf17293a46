"""Helpers of the fault-injection tests."""

from __future__ import annotations

from typing import Any


def reliable(depth: int = 10_000) -> Any:
    """Reliable keep-last ``depth``: a probe's recording of a reliable topic."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)


def wait_started(probe: Any, node: str, timeout: float = 150.0) -> None:
    """Wait until ``node`` publishes ``~/status`` (it is built: its parameter services are up).

    Generous: on the shared 2-core machine a node's start-up has taken over a minute.
    """
    probe.wait_for_endpoints(publishers={f"/{node}/status": 1}, timeout=timeout)
