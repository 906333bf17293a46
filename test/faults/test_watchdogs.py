"""Fault injection: lost or bad feedback and a lost command stream must end in zero torque.

Issue 13, sec. 1. Each test starts the nodes with their shipped YAML (config/), injects one fault
and measures the wall time from the fault to the first zero torque against the configured
timeout (printed; run with ``-s`` to see the figures). The nodes run as separate processes
(test/nodes/nodeproc.py; DDS isolation: test/conftest.py); the test process is a probe.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from faultkit import reliable
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONTROLLER_CONFIG = ROOT / "config" / "velocity_controller.yaml"
PLANT_CONFIG = ROOT / "config" / "plant_sim.yaml"
PERIOD_NS = 200_000
U_MAX = 14.4  # gains.u_clamp_max of config/velocity_controller.yaml [N m]


def _ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_feedback_stream_trips_the_watchdog_within_its_timeout(
    procs: Processes, probe: Probe, bad: float
) -> None:
    """Saturated torque, then the encoder sends only NaN (or inf) velocities: zero torque
    within ``watchdog.timeout`` of the last valid sample, held while the bad stream goes on."""
    timeout = 0.5  # (a loaded 2-core machine stalls processes for a few 100 ms)
    commands = probe.record("/torque_cmd", JointState, reliable())
    status: list[tuple[float, Any]] = probe.record("/velocity_controller/status", String,
                                                  reliable(100))
    # A large step reference: the controller output sits at its clamp, 14.4 N m.
    procs.start(node_command("velocity_controller",
                             *params(timing_mode="lock_step", reference__profile="step",
                                     reference__amplitude=1000.0, watchdog__timeout=timeout),
                             params_file=CONTROLLER_CONFIG), "velocity_controller")
    probe.wait_for_endpoints(publishers={"/torque_cmd": 1})
    pub = probe.publisher("/joint_states", JointState, reliable(100))
    probe.wait_matched(pub)
    msg = JointState()
    msg.name = ["motor_joint"]
    sent: dict[int, float] = {}

    def play(ks: range, value: float) -> None:
        for k in ks:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
            msg.velocity = [value]
            sent[k] = time.monotonic()
            pub.publish(msg)
            probe.spin_for(0.003)

    play(range(100), 0.0)  # valid samples at about 300 Hz
    probe.spin_until(lambda: any(_ns(m) == 99 * PERIOD_NS for _, m in commands), 10.0,
                     "the answer to the last valid sample")
    assert commands[-1][1].effort[0] == pytest.approx(U_MAX)
    n_valid = len(commands)
    answered = len({_ns(m) for _, m in commands})
    play(range(100, 800), bad)  # 2.1 s of non-finite feedback at the same rate
    after = commands[n_valid:]
    zeros = [(t, m) for t, m in after if m.effort[0] == 0.0]
    assert zeros, f"no zero torque in {sent[799] - sent[99]:.2f} s of {bad} feedback"
    t_zero = zeros[0][0]
    reaction = t_zero - sent[99]
    print(f"\n{bad} feedback: zero torque {reaction:.3f} s after the last valid sample "
          f"(watchdog.timeout {timeout} s)")
    assert timeout <= reaction <= 1.1 * timeout + 0.25, reaction
    # No command but zero after the last valid answer (a bad sample is no sample), and the
    # zeros repeat the last valid sample's stamp.
    assert all(m.effort[0] == 0.0 for _, m in after)
    assert all(_ns(m) == 99 * PERIOD_NS for _, m in after)
    # It kept commanding zero while the bad stream went on (every timeout/10).
    assert sent[799] - t_zero > 1.0
    assert len(after) >= 0.5 * (sent[799] - t_zero) / (timeout / 10.0)
    probe.spin_until(lambda: bool(status) and json.loads(status[-1][1].data)[
        "rejected_samples"] >= 600, 5.0, "the rejected samples in ~/status")
    last = json.loads(status[-1][1].data)
    assert last["held"] is True and last["watchdog_trips"] == 1 and last["samples"] == answered

def test_killed_controller_leaves_plant_sim_at_zero_torque_within_its_command_timeout(
    procs: Processes, probe: Probe
) -> None:
    """Real time: the controller drives 14.4 N m, then is killed (SIGKILL) and a stray source
    sends only NaN commands: plant_sim applies zero torque within ``command_timeout``."""
    from rclpy.qos import qos_profile_sensor_data

    # The YAML's 50 ms (a drive's) trips now and then on a loaded 2-core machine, whose
    # processes stall for a few 100 ms: the test sets a longer one.
    timeout = 0.5
    joints = probe.record("/joint_states", JointState, qos_profile_sensor_data)
    status: list[tuple[float, Any]] = probe.record("/plant_sim/status", String, reliable(100))
    procs.start(node_command("plant_sim", *params(command_timeout=timeout),
                             params_file=PLANT_CONFIG), "plant_sim")
    controller = procs.start(
        node_command("velocity_controller",
                     *params(reference__profile="step", reference__amplitude=1000.0),
                     params_file=CONTROLLER_CONFIG),
        "velocity_controller",
    )
    probe.spin_until(lambda: len(joints) > 50 and all(
        m.effort[0] == pytest.approx(U_MAX) for _, m in joints[-50:]), 90.0,
        "the plant running at the controller's 14.4 N m")
    probe.spin_until(lambda: bool(status) and json.loads(status[-1][1].data)[
        "commands_received"] > 0, 30.0, "a status of the running loop")
    probe.spin_until(lambda: not json.loads(status[-1][1].data).get("command_timed_out"), 30.0,
                     "a status without a command timeout")

    stray = probe.publisher("/torque_cmd", JointState, qos_profile_sensor_data)
    probe.wait_matched(stray)  # (a stray source that will send only NaN commands)
    controller.kill()  # SIGKILL: no last command, no clean-up
    t_kill = time.monotonic()
    controller.wait(timeout=5.0)
    nan_cmd = JointState()
    nan_cmd.name = ["motor_joint"]
    nan_cmd.effort = [math.nan]
    n_before = len(joints)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:  # a source that sends only invalid commands
        stray.publish(nan_cmd)
        probe.spin_for(0.005)
    after = joints[n_before:]
    zeros = [t for t, m in after if m.effort[0] == 0.0]
    assert zeros, f"plant_sim still applies {after[-1][1].effort[0]!r} N m 3 s after the kill"
    reaction = zeros[0] - t_kill
    print(f"\ncontroller killed: plant_sim torque zero after {reaction:.3f} s "
          f"(command_timeout {timeout} s)")
    assert reaction <= timeout + 0.25, reaction
    # From then on zero, while the NaN commands kept coming (a rejected command is no command).
    first = next(i for i, (_, m) in enumerate(after) if m.effort[0] == 0.0)
    assert all(m.effort[0] == 0.0 for _, m in after[first:])
    assert after[-1][0] - zeros[0] > 2.0
    probe.spin_for(1.0)
    last = json.loads(status[-1][1].data)
    assert last["command_timed_out"] is True
    assert last["command_timeouts"] >= 1
    assert last["rejected_commands"] > 0  # (best effort: some of the ~600 NaN commands came)
