"""A node stopped with Ctrl-C twice shuts down quietly (issue 13 sec. 5, nodes/_common.run_node).

``ros2 launch`` interrupted in a terminal: the terminal's SIGINT reaches every node of the process
group, then launch sends its own SIGINT. The second one arrives while the node shuts down
(executor shutdown, ``destroy_node``, ``rclpy.try_shutdown``) and used to raise
``KeyboardInterrupt`` tracebacks there. Every trial here sends SIGINT, then a second one after a
gap, or a burst of SIGINTs every 2 ms until the process has exited: the burst hits every phase of
the shutdown whatever its duration (deterministic), the gaps mimic launch. The documented exit
code after SIGINT is 0.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from nodeproc import Processes, node_command

if TYPE_CHECKING:
    from collections.abc import Iterator

#: (label, node, second signal): a gap [s] before the second SIGINT, or "burst"
TRIALS = [
    ("vc_burst", "velocity_controller", "burst"),
    ("vc_gap0", "velocity_controller", 0.0),
    ("vc_gap5ms", "velocity_controller", 0.005),
    ("vc_gap50ms", "velocity_controller", 0.05),
    ("tuner_burst", "tuner", "burst"),  # rclpy's own signal handlers (executor="single")
]


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    p = Processes(tmp_path)
    yield p
    p.stop_all()


def _wait_started(procs: Processes, label: str, timeout: float = 120.0) -> None:
    """Wait for the node's start-up log line (it spins from then on)."""
    deadline = time.monotonic() + timeout
    while "[INFO]" not in procs.log(label):
        assert procs.started[label].poll() is None, procs.log(label)
        assert time.monotonic() < deadline, f"{label} did not start: {procs.log(label)}"
        time.sleep(0.05)


def _interrupt_twice(procs: Processes, label: str, second: float | str) -> int:
    proc = procs.started[label]
    proc.send_signal(signal.SIGINT)
    if second == "burst":
        start = time.monotonic()
        while proc.poll() is None and time.monotonic() - start < 30.0:
            proc.send_signal(signal.SIGINT)
            time.sleep(0.002)
    else:
        time.sleep(float(second))
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    return proc.wait(timeout=30.0)


def test_a_second_sigint_during_shutdown_is_quiet(procs: Processes) -> None:
    # all trials start together (start-up dominates), each node under its own name
    for label, node, _ in TRIALS:
        procs.start(node_command(node, "-r", f"__node:={label}"), label)
    results = {}
    for label, _, second in TRIALS:
        _wait_started(procs, label)
        time.sleep(0.3)
        results[label] = _interrupt_twice(procs, label, second)
    for label, _, _ in TRIALS:
        log = procs.log(label)
        assert "Traceback" not in log, f"{label}:\n{log}"
        assert "KeyboardInterrupt" not in log, f"{label}:\n{log}"
        assert "ignored due to race condition" not in log, f"{label}:\n{log}"
        assert results[label] == 0, f"{label} exited {results[label]}:\n{log}"
