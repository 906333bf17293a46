"""Gains and set-points that are accepted are safe (issue 13, sec. 2).

``velocity_controller`` is started with its shipped YAML only (as the drive launch does, without
the demo's overrides): the stability check against the ROM family is on, turning it off is an
explicit, logged choice, and set-points beyond the motor's maximum speed (12 000 rpm, Table 1
of the paper) are clamped.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from faultkit import reliable, wait_started
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "velocity_controller.yaml"
NODE = "velocity_controller"
LIMIT = 12_000.0 * 2.0 * math.pi / 60.0  # [rad/s]


def _start(procs: Processes, **values: object) -> Any:
    return procs.start(node_command(NODE, *params(**values), params_file=CONFIG), NODE)


def _started(procs: Processes, probe: Probe, **values: object) -> None:
    _start(procs, **values)
    wait_started(probe, NODE)


def test_shipped_yaml_rejects_gains_that_destabilise_the_rom_family(
    procs: Processes, probe: Probe
) -> None:
    _started(procs, probe)
    result = probe.set_parameters(NODE, {"gains.p": 1e6}, atomic=True)
    assert not result.successful
    assert "unstable" in result.reason and "load position" in result.reason, result.reason
    assert probe.get_parameters(NODE, ["gains.p"]) == {"gains.p": 0.15}


def test_turning_the_stability_check_off_is_explicit_and_logged(
    procs: Processes, probe: Probe
) -> None:
    _started(procs, probe, stability__model="none")
    result = probe.set_parameters(NODE, {"gains.p": 1e6}, atomic=True)
    assert result.successful, result.reason  # off means off ...
    assert "stability check OFF" in procs.log(NODE)  # ... and the log says so


def test_an_empty_stability_model_stops_the_node_with_a_reason(procs: Processes) -> None:
    proc = _start(procs, stability__model='""')  # (an empty -p value does not parse)
    assert proc.wait(timeout=150.0) == 2
    log = procs.log(NODE)
    assert "ERROR: velocity_controller cannot start" in log
    assert "stability.model" in log and "'none'" in log, log


def test_set_points_beyond_the_motor_speed_limit_are_clamped_with_a_warning(
    procs: Processes, probe: Probe
) -> None:
    state: list[tuple[float, Any]] = probe.record(f"/{NODE}/state", JointState, reliable())
    status: list[tuple[float, Any]] = probe.record(f"/{NODE}/status", String, reliable(100))
    _started(procs, probe, timing_mode="lock_step")
    encoder = probe.publisher("/joint_states", JointState, reliable(100))
    setpoint = probe.publisher("/velocity_setpoint", Float64, reliable(10))
    probe.wait_matched(encoder)
    probe.wait_matched(setpoint)
    # A step amplitude beyond the limit is refused, one at the limit accepted.
    result = probe.set_parameters(NODE, {"reference.amplitude": 1e9}, atomic=True)
    assert not result.successful and "reference.limit" in result.reason, result.reason
    assert probe.set_parameters(NODE, {"reference.amplitude": -LIMIT}, atomic=True).successful

    msg = JointState()
    msg.name = ["motor_joint"]
    msg.velocity = [0.0]
    references: dict[float, float] = {}
    for k, value in enumerate([1e9, -1e9, 100.0]):
        setpoint.publish(Float64(data=value))
        probe.spin_for(0.3)  # (the set-point is a level: it counts from the next sample on)
        msg.header.stamp.sec = k + 1
        encoder.publish(msg)
        probe.spin_until(lambda s=k + 1: any(m.header.stamp.sec == s for _, m in state), 10.0,
                         "the state of the sample")
        row = next(m for _, m in state if m.header.stamp.sec == k + 1)
        references[value] = row.position[0]  # field "reference"
    assert references == {1e9: pytest.approx(LIMIT, rel=1e-12),
                          -1e9: pytest.approx(-LIMIT, rel=1e-12), 100.0: 100.0}
    t = time.monotonic()
    probe.spin_until(lambda: status[-1][0] > t + 0.1, 5.0, "a status")
    assert json.loads(status[-1][1].data)["clamped_setpoints"] == 2
    assert "beyond reference.limit" in procs.log(NODE)


def test_locked_gains_change_only_with_the_controllers_token_as_the_tuner_sends_it(
    procs: Processes, probe: Probe
) -> None:
    _started(procs, probe, gains__locked=True)
    before = probe.get_parameters(NODE, ["gains.p", "gains.i", "notch.frequency"])
    for request in ({"gains.p": 0.1}, {"notch.frequency": 2500.0},
                    {"gains.p": 0.1, "gains.unlock": "guess"}):
        result = probe.set_parameters(NODE, request, atomic=True)
        assert not result.successful, request
        assert "gains.locked" in result.reason, result.reason
    assert probe.get_parameters(NODE, ["gains.p", "gains.i", "notch.frequency"]) == before
    token = probe.get_parameters(NODE, ["gains.token"])["gains.token"]
    assert len(token) >= 32  # drawn at start-up
    result = probe.set_parameters(NODE, {"gains.p": 0.1, "gains.unlock": token}, atomic=True)
    assert result.successful, result.reason
    assert probe.get_parameters(NODE, ["gains.p"]) == {"gains.p": 0.1}
    # Options other than the design stay live.
    assert probe.set_parameters(NODE, {"reference.amplitude": 1.0}, atomic=True).successful

    # The tuner's request carries the token: its verified gains are applied.
    procs.start(node_command("tuner", params_file=ROOT / "config" / "tuner.yaml"), "tuner")
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, "/tuner/tune")
    assert client.wait_for_service(timeout_sec=150.0), "/tuner/tune is not available"
    future = client.call_async(Trigger.Request())
    probe.executor.spin_until_future_complete(future, timeout_sec=120.0)
    assert future.done(), "/tuner/tune did not answer"
    assert future.result().success, future.result().message
    gains = probe.get_parameters(NODE, ["gains.p", "gains.i"])
    assert gains != {"gains.p": 0.1, "gains.i": before["gains.i"]}
