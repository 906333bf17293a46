"""Fixtures of the node tests: ``procs`` (the processes a test starts, stopped at teardown) and
``probe`` (rclpy in the test process, named after the test module), from nodeproc.py as in
test/faults/conftest.py."""

from __future__ import annotations

import pytest
from nodeproc import probe_fixture, processes_fixture

procs = pytest.fixture(processes_fixture, name="procs")
probe = pytest.fixture(probe_fixture, name="probe")
