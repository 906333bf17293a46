"""A second source on a loop topic, or a second node of the same name, is reported (issue 13,
sec. 1: duplicate nodes on the domain)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import pytest
from faultkit import reliable, wait_started
from nodeproc import Probe, Processes, node_command
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "velocity_controller.yaml"
NODE = "velocity_controller"


def test_a_second_joint_states_source_and_a_namesake_node_are_reported(
    procs: Processes, probe: Probe
) -> None:
    status: list[tuple[float, Any]] = probe.record(f"/{NODE}/status", String, reliable(100))
    procs.start(node_command(NODE, params_file=CONFIG), "first")
    wait_started(probe, NODE)
    first = probe.publisher("/joint_states", JointState, reliable(10))
    second = probe.publisher("/joint_states", JointState, reliable(10))
    assert first is not second
    t = time.monotonic()
    probe.spin_until(lambda: bool(status) and status[-1][0] > t + 1.0, 30.0,
                     "a status with both sources")
    assert json.loads(status[-1][1].data)["joint_states_publishers"] == 2
    probe.spin_until(lambda: "2 publishers on /joint_states" in procs.log("first"), 30.0,
                     "the warning about the second source")

    procs.start(node_command(NODE, params_file=CONFIG), "second")
    probe.spin_until(lambda: "2 nodes named /velocity_controller" in procs.log("second"), 150.0,
                     "the namesake's start-up warning")
