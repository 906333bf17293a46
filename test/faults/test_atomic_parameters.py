"""Fault injection: a parameter request that is partly invalid changes nothing (issue 13, sec. 3).

Every node with live parameters is started with its shipped YAML (config/) and sent atomic
requests that mix a valid and an invalid value: the request must fail with a reason, every
parameter keep its value, and the node keep doing what it did (plant_sim: the simulator's command
limit and load position, which the parameters alone would not show).
"""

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
from test_drive_bridge import plant_file  # noqa: F401 - the fixture (an emulated drive's plant)

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]


def _start(procs: Processes, probe: Probe, node: str) -> None:
    procs.start(node_command(node, params_file=ROOT / "config" / f"{node}.yaml"), node)
    wait_started(probe, node)


def _assert_rejected_whole(probe: Probe, node: str, request: dict[str, Any], word: str) -> None:
    names = list(request)
    before = repr(probe.get_parameters(node, names))  # (repr: NaN equals NaN)
    result = probe.set_parameters(node, request, atomic=True)
    assert not result.successful, (node, request)
    assert word in result.reason, (node, request, result.reason)
    assert repr(probe.get_parameters(node, names)) == before, (node, request)


# (node, mixed request: the first value valid alone, the second not; a word of the reason)
CASES = [
    ("velocity_controller", {"gains.p": 0.2, "watchdog.timeout": -1.0}, "watchdog.timeout"),
    ("velocity_controller", {"reference.amplitude": 3.0, "gains.i": -1.0}, "ki"),
    ("excitation", {"rms": 0.3, "spacing": "bogus"}, "spacing"),
    ("excitation", {"periods": 4, "phases": "bogus"}, "phases"),
    ("frf_estimator", {"min_input_snr": 5.0, "load_position": -0.19}, "load_position"),
    ("frf_estimator", {"load_position": 0.185, "min_input_snr": float("nan")}, "min_input_snr"),
]


@pytest.mark.parametrize(("node", "request_", "word"), CASES,
                         ids=[f"{n}-{'+'.join(r)}" for n, r, _ in CASES])
def test_a_mixed_valid_invalid_atomic_request_changes_nothing(
    procs: Processes, probe: Probe, node: str, request_: dict[str, Any], word: str
) -> None:
    _start(procs, probe, node)
    _assert_rejected_whole(probe, node, request_, word)
    # Each valid value alone is accepted (the request failed for its invalid part).
    first = next(iter(request_))
    result = probe.set_parameters(node, {first: request_[first]}, atomic=True)
    assert result.successful, result.reason


def test_plant_sim_runs_the_old_values_after_a_rejected_mixed_request(
    procs: Processes, probe: Probe
) -> None:
    status: list[tuple[float, Any]] = probe.record("/plant_sim/status", String, reliable())
    from rclpy.qos import qos_profile_sensor_data

    joints: list[tuple[float, Any]] = probe.record("/joint_states", JointState,
                                                  qos_profile_sensor_data)
    _start(procs, probe, "plant_sim")
    _assert_rejected_whole(probe, "plant_sim", {"command_limit": 1.0, "load_position": 0.5},
                           "0.5 m")
    _assert_rejected_whole(probe, "plant_sim", {"load_position": 0.185, "command_limit": 0.0},
                           "command_limit")
    # The simulator: load position and command limit as before (28.8 N m: 5 N m accepted).
    t_asked = time.monotonic()
    probe.spin_until(lambda: bool(status) and status[-1][0] > t_asked + 0.1, 5.0, "a status")
    assert json.loads(status[-1][1].data)["load_position"] == 0.19
    pub = probe.publisher("/torque_cmd", JointState, reliable(10))
    probe.wait_matched(pub)
    cmd = JointState()
    cmd.name = ["motor_joint"]
    cmd.effort = [5.0]
    for _ in range(100):
        pub.publish(cmd)
        probe.spin_for(0.005)
    t_sent = time.monotonic()
    probe.spin_until(lambda: status[-1][0] > t_sent + 0.1, 5.0, "a status after the commands")
    last = json.loads(status[-1][1].data)
    assert last["commands_received"] > 0
    assert last["rejected_commands"] == 0, last
    assert last["load_position"] == 0.19
    assert any(m.effort[0] == 5.0 for _, m in joints)


def test_drive_bridge_keeps_its_command_limit_after_a_rejected_mixed_request(
    tmp_path: Path, plant_file: Path, probe: Probe
) -> None:
    """CST mode: ``[command_limit 1.0, gains.p 0.1]`` fails (gains apply in CSV mode only), and
    the bridge still accepts 5 N m commands (its limit stays 28.8 N m)."""
    import random

    from test_drive_bridge import Emulator, start_bridge, stop_bridge  # noqa: PLC0415

    port = random.randint(40000, 60000)
    emulator = Emulator(port, plant_file, 500.0)
    bridge = start_bridge(tmp_path, port, sample_rate=500.0,
                          watchdog={"command_timeout": 0.5, "quick_stop_delay": 0.5,
                                    "feedback_timeout": 0.1})
    status: list[tuple[float, Any]] = probe.record("/drive_bridge/status", String, reliable())
    pub = probe.publisher("/torque_cmd", JointState, reliable(10))
    cmd = JointState()
    cmd.name = ["motor_joint"]
    cmd.effort = [0.2]
    probe.node.create_timer(0.01, lambda: pub.publish(cmd))  # a live commander, 100 Hz
    try:
        probe.spin_until(lambda: bool(status) and json.loads(status[-1][1].data)["state"]
                         == "OPERATION ENABLED", 60.0, "the enabled drive")
        _assert_rejected_whole(probe, "drive_bridge", {"command_limit": 1.0, "gains.p": 0.1},
                               "CSV")
        cmd.effort = [5.0]
        probe.spin_for(1.0)
        t_sent = time.monotonic()
        probe.spin_until(lambda: status[-1][0] > t_sent + 0.1, 5.0, "a status after the commands")
        last = json.loads(status[-1][1].data)
        assert last["commands_received"] > 0
        assert last["rejected_commands"] == 0, last
        assert stop_bridge(bridge) == 0
    finally:
        stop_bridge(bridge)
        emulator.stop()
