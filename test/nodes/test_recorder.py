"""Tests of the recorder node (flexarm_ros.nodes.recorder): discovery, QoS, services, crash."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.interfaces import QosDurability, QosReliability  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from flexarm_ros.io.bags import read_bag  # noqa: E402
from flexarm_ros.nodes.recorder import RecorderNode, offered_qos  # noqa: E402

pytestmark = pytest.mark.ros
REPO = Path(__file__).resolve().parents[2]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def test_offered_qos_conversion_keeps_policies_and_infinite_durations():
    q = offered_qos(qos_profile_sensor_data)
    assert q.reliability == QosReliability.BEST_EFFORT and q.depth == 5
    assert q.durability == QosDurability.VOLATILE
    latched = offered_qos(QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert latched.reliability == QosReliability.RELIABLE
    assert latched.durability == QosDurability.TRANSIENT_LOCAL


def _spin_until(executor, condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
        if condition():
            return True
    return False


def _call(executor, node, name: str) -> Trigger.Response:
    client = node.create_client(Trigger, name)
    assert client.wait_for_service(timeout_sec=10.0)
    future = client.call_async(Trigger.Request())
    assert _spin_until(executor, future.done, 10.0)
    node.destroy_client(client)
    return future.result()


def _joint(k: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(1_000_000_000 + k * 1_000_000, 10**9)
    msg.name = ["motor_joint"]
    msg.position = [float(k)]
    msg.velocity = [0.0]
    msg.effort = [0.0]
    return msg


def test_recorder_discovers_types_honours_qos_and_serves_start_split_stop(tmp_path):
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        pub = rclpy.create_node("test_recorder_publisher", context=context)
        p_joint = pub.create_publisher(JointState, "joint_states", qos_profile_sensor_data)
        p_cmd = pub.create_publisher(  # its history holds all 300: none dropped
            JointState, "torque_cmd",
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        p_design = pub.create_publisher(
            String, "excitation/design",
            QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        p_design.publish(String(data=json.dumps({"kind": "multisine", "lines": 3})))
        rec = RecorderNode(context=context, parameter_overrides=[
            Parameter("output", value=str(tmp_path / "bag")),
            Parameter("autostart", value=False),
            Parameter("discovery_period", value=0.1),
            Parameter("flush_period", value=0.05),
        ])
        executor.add_node(pub)
        executor.add_node(rec)
        wanted = {"/joint_states", "/torque_cmd", "/excitation/design"}
        assert _spin_until(executor, lambda: wanted <= set(rec.status()["subscribed"]), 15.0)
        subscribed = rec.status()["subscribed"]
        assert subscribed["/joint_states"] == {"type": "sensor_msgs/msg/JointState",
                                               "reliability": "best_effort"}
        assert subscribed["/torque_cmd"]["reliability"] == "reliable"
        assert subscribed["/excitation/design"]["type"] == "std_msgs/msg/String"
        assert "/accel" in rec.status()["waiting"]
        assert _spin_until(executor, lambda: p_cmd.get_subscription_count() >= 1, 10.0)

        assert _call(executor, pub, "/recorder/stop").success is False  # not recording yet
        res = _call(executor, pub, "/recorder/start")
        assert res.success and res.message == str(tmp_path / "bag")
        assert _call(executor, pub, "/recorder/start").success is False  # already
        # the latched design arrives on the transient-local subscription after start? It was
        # received before start (ignored); publish it again while recording
        p_design.publish(String(data=json.dumps({"kind": "multisine", "lines": 3})))
        for k in range(300):
            p_joint.publish(_joint(k))
            p_cmd.publish(_joint(k))
            executor.spin_once(timeout_sec=0.002)
            if k == 149:
                _spin_until(executor, lambda: rec.status()["topic_counts"].get(
                    "/torque_cmd", 0) >= 150, 5.0)
                split = _call(executor, pub, "/recorder/split")
                assert split.success and split.message.endswith("bag_1.mcap")
        assert _spin_until(executor, lambda: rec.status()["topic_counts"].get(
            "/torque_cmd", 0) == 300, 10.0)
        _spin_until(executor, lambda: False, 0.3)  # let best-effort stragglers arrive
        stop = _call(executor, pub, "/recorder/stop")
        assert stop.success and stop.message.startswith(str(tmp_path / "bag"))
        again = _call(executor, pub, "/recorder/start")  # a second bag gets a suffix
        assert again.success and again.message == str(tmp_path / "bag_1")
        _call(executor, pub, "/recorder/stop")
        rec.destroy_node()
        pub.destroy_node()
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)

    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    meta = info["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["bag_0.mcap", "bag_1.mcap"]
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    offered = topics["/joint_states"]["topic_metadata"]["offered_qos_profiles"]
    assert [q["reliability"] for q in offered] == ["best_effort"]
    assert topics["/excitation/design"]["topic_metadata"]["offered_qos_profiles"][0][
        "durability"] == "transient_local"
    bag = read_bag(tmp_path / "bag", ["joint_states", "torque_cmd", "excitation/design"])
    cmd = bag["torque_cmd"]
    np.testing.assert_array_equal(cmd["position"][:, 0], np.arange(300.0))  # reliable: all
    js = bag["joint_states"]["position"][:, 0]
    # best effort guarantees no count: recorded, in order, each at most once, only what was sent
    assert js.size > 0 and np.all(np.diff(js) > 0) and set(js) <= set(np.arange(300.0))
    assert bag["excitation/design"].json() == [{"kind": "multisine", "lines": 3}]
    np.testing.assert_array_equal(bag["torque_cmd"].stamp,
                                  1_000_000_000 + 1_000_000 * np.arange(300))
    assert all(t.log_time[0] > 1.6e18 for t in bag.topics.values())  # wall clock log times


def _start_recorder(bag: Path, topic: str) -> subprocess.Popen:
    """The recorder node as a process of its own, recording ``topic`` to ``bag``."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.nodes.recorder", "--ros-args",
         "-p", f"output:={bag}", "-p", f"topics:=['{topic}']", "-p", "flush_period:=0.1",
         "-p", "discovery_period:=0.1"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def test_killed_recorder_leaves_a_bag_with_every_flushed_message(tmp_path):
    """kill -9 mid-recording: the bag is recovered with every message up to the last flush."""
    bag = tmp_path / "crash"
    proc = _start_recorder(bag, "joint_states")
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    statuses: list[dict] = []
    rate = 1000.0
    published = 0
    try:
        node = rclpy.create_node("test_recorder_crash", context=context)
        executor.add_node(node)
        # every message must reach the recorder: reliable, a history that holds all the ~3000
        # published (keep-last drops the oldest unacknowledged), matched before the first
        pub = node.create_publisher(
            JointState, "joint_states",
            QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(String, "/recorder/status",
                                 lambda m: statuses.append(json.loads(m.data)), 100)
        assert _spin_until(executor, lambda: bool(statuses) and "/joint_states" in statuses[-1][
            "subscribed"], 30.0), "the recorder did not subscribe"
        assert _spin_until(executor, lambda: pub.get_subscription_count() >= 1, 10.0)
        _spin_until(executor, lambda: False, 0.3)  # (the reader's side of the match)
        start = time.monotonic()
        while time.monotonic() - start < 3.0:
            due = int((time.monotonic() - start) * rate)
            while published < due:
                pub.publish(_joint(published))
                published += 1
            executor.spin_once(timeout_sec=0.0005)
        last = max((s["flushed_topic_counts"].get("/joint_states", 0) for s in statuses),
                   default=0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        node.destroy_node()
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    assert proc.returncode == -signal.SIGKILL
    # the killed bag opens with rosbags as it stands (live MCAP summary, interim metadata.yaml)
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        direct = [reader.deserialize(raw, c.msgtype).position[0]
                  for c, _, raw in reader.messages()]
    np.testing.assert_array_equal(direct, np.arange(len(direct), dtype=float))
    assert len(direct) >= last
    data = read_bag(bag)
    assert [i.kind for i in data.issues] == ["recovered"], data.report()
    pos = data["joint_states"]["position"][:, 0]
    # a contiguous prefix of what was published, at least everything reported as flushed
    np.testing.assert_array_equal(pos, np.arange(pos.size, dtype=float))
    assert pos.size >= last > 0.5 * published
    lost = published - pos.size
    window_ms = 1e3 * lost / rate
    print(f"\n[recorder crash] published {published}, last reported flushed {last}, read "
          f"{pos.size}, lost {lost} (= {window_ms:.0f} ms at {rate:g} Hz; flush period 100 ms)")
    assert lost <= rate * 0.6  # one flush period + DDS/executor latency on a loaded machine


def test_recorder_counts_messages_lost_before_it_got_them(tmp_path):
    """Stamp gaps on a per-sample topic are reported in ~/status and in metadata.yaml."""
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    sent = [k for k in range(400) if not 100 <= k < 107 and k != 300]  # 7 + 1 never sent
    try:
        pub = rclpy.create_node("test_recorder_loss_publisher", context=context)
        p_cmd = pub.create_publisher(JointState, "torque_cmd",
                                     QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        rec = RecorderNode(context=context, parameter_overrides=[
            Parameter("output", value=str(tmp_path / "bag")),
            Parameter("topics", value=["torque_cmd"]),
            Parameter("discovery_period", value=0.1),
            Parameter("flush_period", value=0.05),
        ])
        executor.add_node(pub)
        executor.add_node(rec)
        assert _spin_until(executor, lambda: "/torque_cmd" in rec.status()["subscribed"], 15.0)
        assert _spin_until(executor, lambda: p_cmd.get_subscription_count() > 0, 10.0)
        for k in sent:
            p_cmd.publish(_joint(k))
            executor.spin_once(timeout_sec=0.0)
        assert _spin_until(executor, lambda: rec.status()["topic_counts"].get(
            "/torque_cmd", 0) == len(sent), 20.0)
        losses = rec.status()["detected_losses"]["/torque_cmd"]
        rec.destroy_node()  # closes the bag
        pub.destroy_node()
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    assert losses["received"] == len(sent)
    assert (losses["missing"], losses["gaps"], losses["duplicates"]) == (8, 2, 0)
    assert losses["period"] == pytest.approx(1e-3)
    assert losses["first_gap_stamp"] == pytest.approx(1.099)
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    stored = json.loads(meta["rosbag2_bagfile_information"]["custom_data"][
        "flexarm_ros.detected_losses"])
    assert stored["/torque_cmd"]["missing"] == 8
    assert "flexarm_ros.writer" not in meta["rosbag2_bagfile_information"]["custom_data"]


def test_recorder_stopped_for_half_a_second_loses_no_command(tmp_path):
    """The process of the recorder is stopped (SIGSTOP) for 0.5 s while ``torque_cmd`` flows at
    1 kHz with the graph's command QoS: the publisher's history must hold what the stalled
    reader has not acknowledged, and the recorder confirms that nothing is missing."""
    from flexarm_ros.io.loop_topics import loop_qos
    from flexarm_ros.nodes._common import qos_profile

    # the QoS with which velocity_controller publishes torque_cmd (in either timing mode)
    command = qos_profile(loop_qos("command", "lock_step", "publisher"))
    assert command == qos_profile(loop_qos("command", "real_time", "publisher"))

    bag = tmp_path / "stall"
    proc = _start_recorder(bag, "torque_cmd")
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    statuses: list[dict] = []
    n = 1500
    try:
        node = rclpy.create_node("test_recorder_stall", context=context)
        executor.add_node(node)
        pub = node.create_publisher(JointState, "torque_cmd", command)
        node.create_subscription(String, "/recorder/status",
                                 lambda m: statuses.append(json.loads(m.data)), 100)
        assert _spin_until(executor, lambda: bool(statuses) and "/torque_cmd" in statuses[-1][
            "subscribed"], 30.0), "the recorder did not subscribe"
        assert _spin_until(executor, lambda: pub.get_subscription_count() > 0, 10.0)
        start = time.monotonic()
        published, stopped, resumed = 0, False, False
        while published < n:
            t = time.monotonic() - start
            if not stopped and t > 0.4:
                proc.send_signal(signal.SIGSTOP)
                stopped = True
            if stopped and not resumed and t > 0.9:
                proc.send_signal(signal.SIGCONT)
                resumed = True
            while published < min(n, int(t * 1000.0)):
                pub.publish(_joint(published))
                published += 1
            executor.spin_once(timeout_sec=0.0005)
        assert resumed
        done = _spin_until(executor, lambda: bool(statuses) and statuses[-1][
            "flushed_topic_counts"].get("/torque_cmd", 0) >= n, 20.0)
        last = statuses[-1]
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        node.destroy_node()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait(timeout=10)
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    losses = last["detected_losses"]["/torque_cmd"]
    print(f"\n[recorder stall] recorded {last['topic_counts'].get('/torque_cmd')} of {n}, "
          f"detected missing {losses['missing']} in {losses['gaps']} gaps")
    assert done, f"recorded {last['topic_counts']} of {n}; detected losses {losses}"
    assert losses["missing"] == 0 and losses["received"] == n
    data = read_bag(bag, ["torque_cmd"])
    np.testing.assert_array_equal(data["torque_cmd"]["position"][:, 0], np.arange(float(n)))
