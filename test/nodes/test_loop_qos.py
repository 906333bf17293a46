"""The loop topics' QoS in a running graph (issue 12, item 1).

One rule (:func:`flexarm_ros.io.loop_topics.loop_qos`) of (topic role, timing mode) for every
node: the real-time graph started as ``flexarm_sim.launch.py timing_mode:=real_time`` starts it
(each node's YAML, then ``demo.yaml``, then the graph's ``timing_mode`` / ``sample_rate``)
delivers samples to the controller and commands to the plant, and a node whose loop
subscription cannot match a publisher says so once, naming topic and policies.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexarm_ros.model.arm import read_ros_parameters

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
RATE = float(read_ros_parameters(CONFIG / "plant_sim.yaml", "plant_sim")["sample_rate"])


def _launch_like(procs: Processes, node: str, *extra: str) -> None:
    """``node`` as the sim launch file starts it, in real time."""
    procs.start(node_command(
        node, "--params-file", str(CONFIG / "demo.yaml"),
        *params(timing_mode="real_time", sample_rate=RATE), *extra,
        params_file=CONFIG / f"{node}.yaml"), node)


def _last(records: list[tuple[float, Any]]) -> dict[str, Any]:
    return json.loads(records[-1][1].data) if records else {}


def test_real_time_graph_with_the_shipped_yaml_files_delivers_samples_and_commands(
    tmp_path: Path,
) -> None:
    procs = Processes(tmp_path)
    probe = Probe("loop_qos_probe")
    try:
        plant = probe.record("/plant_sim/status", String, 100)
        ctrl = probe.record("/velocity_controller/status", String, 100)
        est = probe.record("/frf_estimator/status", String, 100)
        exc = probe.record("/excitation/status", String, 100)
        _launch_like(procs, "plant_sim")
        _launch_like(procs, "velocity_controller", "-r", "torque_offset:=excitation/signal")
        _launch_like(procs, "excitation")
        _launch_like(procs, "frf_estimator")

        # (start-up builds ROM families and a crest-factor design: minutes on a loaded machine)
        probe.spin_until(lambda: all((plant, ctrl, est, exc)), 300.0, "the four nodes' status")

        def flowing() -> bool:
            received = _last(est).get("received", {})
            return (_last(ctrl).get("samples", 0) > 200
                    and _last(plant).get("commands_received", 0) > 10
                    and min(received.values(), default=0) > 200
                    and _last(exc).get("last_sample") is not None)

        try:
            probe.spin_until(flowing, 60.0, "samples and commands")
        except AssertionError as err:
            msg = (f"{err}: plant {_last(plant)}, controller {_last(ctrl)}, estimator "
                   f"{_last(est).get('received')}, excitation {_last(exc)}")
            raise AssertionError(msg) from None
        for node in ("plant_sim", "velocity_controller", "excitation", "frf_estimator"):
            assert "incompatible QoS" not in procs.log(node), procs.log(node)
    finally:
        probe.close()
        procs.stop_all()


def test_an_incompatible_publisher_is_reported_once_naming_topic_and_policies(
    tmp_path: Path,
) -> None:
    from rclpy.qos import qos_profile_sensor_data

    procs = Processes(tmp_path)
    probe = Probe("loop_qos_mismatch_probe")
    try:
        ctrl = probe.record("/velocity_controller/status", String, 100)
        # a lock-step (reliable) controller against two best-effort encoder publishers
        procs.start(node_command("velocity_controller", *params(timing_mode="lock_step"),
                                 params_file=CONFIG / "velocity_controller.yaml"),
                    "velocity_controller")
        probe.spin_until(lambda: bool(ctrl), 300.0, "the controller's status")
        pubs = [probe.publisher("/joint_states", JointState, qos_profile_sensor_data)
                for _ in range(2)]
        msg = JointState(name=["motor_joint"], position=[0.0], velocity=[0.0], effort=[0.0])

        def warned() -> bool:
            for pub in pubs:
                pub.publish(msg)
            return "incompatible QoS" in procs.log("velocity_controller")

        probe.spin_until(warned, 30.0, "the controller's incompatible-QoS warning")
        probe.spin_for(3.0)  # both publishers' events have arrived by now
        lines = [line for line in procs.log("velocity_controller").splitlines()
                 if "incompatible QoS" in line]
        assert len(lines) == 1, lines
        assert "WARN" in lines[0]
        assert "'/joint_states'" in lines[0]
        assert "RELIABILITY" in lines[0]
        assert "reliable" in lines[0] and "best effort" in lines[0]
        assert _last(ctrl)["samples"] == 0  # nothing arrives over an unmatched pair
    finally:
        probe.close()
        procs.stop_all()
