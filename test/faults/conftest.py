"""Fault-injection tests: the node-process helpers of test/nodes (nodeproc.py) are shared.

Fixtures: ``procs`` (the processes a test starts, stopped at teardown) and ``probe`` (rclpy in
the test process).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

_NODES = str(Path(__file__).resolve().parents[1] / "nodes")
if _NODES not in sys.path:
    sys.path.insert(0, _NODES)

from nodeproc import probe_fixture, processes_fixture  # noqa: E402

procs = pytest.fixture(processes_fixture, name="procs")
probe = pytest.fixture(probe_fixture, name="probe")
