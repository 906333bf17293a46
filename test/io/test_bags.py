"""Tests of the bag writer, reader, recovery and CDR codecs (flexarm_ros.io.bags, .cdr)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from flexarm_ros.errors import BagError
from flexarm_ros.io import cdr
from flexarm_ros.io.bags import (
    RELIABLE_QOS,
    SENSOR_QOS,
    BagWriter,
    find_msgdef,
    read_bag,
    recover,
)

REPO = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)
JS = "sensor_msgs/msg/JointState"
IMU = "sensor_msgs/msg/Imu"
PE = "rcl_interfaces/msg/ParameterEvent"
DT_NS = 200_000  # 5 kHz


def _stamps(n: int, t0: int = 1_000_000_000) -> np.ndarray:
    return t0 + DT_NS * np.arange(n, dtype=np.int64)


def _rosbags_joint_state(stamp: int, names: list[str], pos, vel, eff, frame: str = "") -> bytes:
    t = TS.types
    msg = t[JS](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
            frame_id=frame,
        ),
        name=names,
        position=np.asarray(pos, float), velocity=np.asarray(vel, float),
        effort=np.asarray(eff, float),
    )
    return bytes(TS.serialize_cdr(msg, JS))


# ------------------------------------------------------------------------------- CDR codecs
def test_encoders_produce_rosbags_bytes():
    rng = np.random.default_rng(0)
    st = _stamps(4)
    pos, vel, eff = rng.normal(size=(3, 4, 2))
    rows = cdr.encode_joint_states(st, names=["a", "motor_joint"], position=pos, velocity=vel,
                                   effort=eff, frame_id="base")
    for k in range(4):
        ref = _rosbags_joint_state(int(st[k]), ["a", "motor_joint"], pos[k], vel[k], eff[k],
                                   "base")
        assert rows[k].tobytes() == ref
    acc = rng.normal(size=(4, 3))
    imu = cdr.encode_imu(st, linear_acceleration=acc, frame_id="arm_accelerometer")
    for k in range(4):
        back = TS.deserialize_cdr(imu[k].tobytes(), IMU)
        assert bytes(TS.serialize_cdr(back, IMU)) == imu[k].tobytes()
        assert back.linear_acceleration.y == acc[k, 1]
        assert back.orientation_covariance[0] == -1.0
        assert back.angular_velocity_covariance[0] == -1.0
    fma = cdr.encode_float64_multi_array(acc, labels=["axis"])
    back = TS.deserialize_cdr(fma[2].tobytes(), "std_msgs/msg/Float64MultiArray")
    np.testing.assert_array_equal(back.data, acc[2])
    assert (back.layout.dim[0].label, back.layout.dim[0].size) == ("axis", 3)
    clk = TS.deserialize_cdr(cdr.encode_clock(st)[1].tobytes(), "rosgraph_msgs/msg/Clock")
    assert clk.clock.sec * 10**9 + clk.clock.nanosec == st[1]
    assert TS.deserialize_cdr(cdr.encode_string('{"a": 1}'), "std_msgs/msg/String").data == \
        '{"a": 1}'


def test_decoder_matches_rosbags_deserializer_for_mixed_layouts():
    """Varying joint sets, empty arrays, frame ids: every message decoded like rosbags does."""
    rng = np.random.default_rng(1)
    cases = [(["m"], 1, 1, 1, ""), (["m", "b"], 2, 2, 0, "f"), (["b"], 1, 0, 1, "frame_x"),
             (["m"], 1, 1, 1, "")]
    raws, refs = [], []
    for k in range(40):
        names, npos, nvel, neff, frame = cases[k % 4]
        values = rng.normal(size=3 * len(names))
        pos, vel, eff = values[:npos], values[len(names):len(names) + nvel], values[-neff:] \
            if neff else []
        raw = _rosbags_joint_state(10**9 + k * DT_NS, names, pos, vel, eff, frame)
        raws.append(raw)
        refs.append(TS.deserialize_cdr(raw, JS))
    out = cdr.decode_messages(JS, raws)
    assert out.invalid == {}
    fields = out.fields
    assert fields["name"] == ("m", "b")
    for k, ref in enumerate(refs):
        assert fields["stamp"][k] == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
        assert fields["frame_id"][k] == ref.header.frame_id
        for key in ("position", "velocity", "effort"):
            values = getattr(ref, key)
            for j, nm in enumerate(ref.name):
                col = fields["name"].index(nm)
                expected = values[j] if j < len(values) else np.nan
                np.testing.assert_equal(fields[key][k, col], expected)
            missing = [c for c, nm in enumerate(fields["name"]) if nm not in ref.name]
            assert np.all(np.isnan(fields[key][k, missing]))


def test_decoder_ignores_garbage_padding_and_trailing_bytes():
    """Fast-CDR leaves padding uninitialised and over-sizes messages with empty sequences."""
    st = _stamps(50)
    rows = cdr.encode_joint_states(st, names=["motor_joint"], position=np.arange(50.0),
                                   velocity=np.arange(50.0) * 2, effort=-np.arange(50.0))
    dirty = rows.copy()
    rng = np.random.default_rng(2)
    # padding bytes of this 84-byte layout: after the empty frame id (17..19) and between the
    # velocity and effort counts and their values (56..59, 72..75)
    for a, b in ((17, 20), (56, 60), (72, 76)):
        dirty[:, a:b] = rng.integers(0, 256, size=(50, b - a), dtype=np.uint8)
    dirty = np.hstack([dirty, rng.integers(0, 256, size=(50, 8), dtype=np.uint8)])
    out = cdr.decode_messages(JS, dirty)
    assert out.invalid == {}
    got = out.fields
    np.testing.assert_array_equal(got["stamp"], st)
    np.testing.assert_array_equal(got["position"][:, 0], np.arange(50.0))
    np.testing.assert_array_equal(got["velocity"][:, 0], np.arange(50.0) * 2)
    np.testing.assert_array_equal(got["effort"][:, 0], -np.arange(50.0))


def test_decoder_reports_truncated_and_foreign_encoding():
    rows = cdr.encode_joint_states(_stamps(3), names=["m"], position=[1.0, 2.0, 3.0])
    msgs = [rows[0].tobytes(), rows[1].tobytes()[:30], b"\x00\x07\x00\x00" + b"\x00" * 40]
    out = cdr.decode_messages(JS, msgs)
    assert sorted(out.invalid) == [1, 2]
    assert "truncated" in out.invalid[1]
    assert "encapsulation" in out.invalid[2]
    assert out.fields["position"][0, 0] == 1.0


# ------------------------------------------------------------------------- write and read
def _write_demo_bag(path: Path, storage: str, n: int = 3000) -> dict[str, np.ndarray]:
    st = _stamps(n)
    t = (st - st[0]) / 1e9
    data = {
        "pos": np.sin(7 * t), "vel": 7 * np.cos(7 * t), "eff": 0.1 * np.sign(np.sin(30 * t)),
        "acc": np.c_[np.zeros(n), -49 * np.sin(7 * t), np.full(n, 9.81)], "stamps": st,
    }
    with BagWriter(path, storage=storage) as w:
        w.write_joint_states("joint_states", st, names=["motor_joint"], position=data["pos"],
                             velocity=data["vel"], effort=data["eff"])
        w.write_imu("accel", st, linear_acceleration=data["acc"], frame_id="arm_accelerometer")
        w.write_clock(st[::5])
        w.write_strings("excitation/design", st[:2], ['{"kind": "multisine"}', '{"n": 2}'])
        w.write_float64_multi_array("velocity_controller/state", st[::100],
                                    np.arange(3 * (n // 100)).reshape(-1, 3) * 0.5,
                                    labels=["e", "u", "i"])
    return data


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_round_trip_with_numpy_fields(tmp_path, storage):
    data = _write_demo_bag(tmp_path / "bag", storage)
    bag = read_bag(tmp_path / "bag")
    assert bag.issues == ()
    assert bag.storage == storage
    js = bag["joint_states"]
    assert js.msgtype == JS and js.count == 3000
    np.testing.assert_array_equal(js.stamp, data["stamps"])
    np.testing.assert_array_equal(js.log_time, data["stamps"])
    np.testing.assert_array_equal(js.joint("motor_joint")["position"], data["pos"])
    np.testing.assert_array_equal(js["velocity"][:, 0], data["vel"])
    np.testing.assert_array_equal(js["effort"][:, 0], data["eff"])
    assert js.offered_qos_profiles[0]["reliability"] == "best_effort"
    np.testing.assert_array_equal(bag["/accel"]["linear_acceleration"], data["acc"])
    assert bag["accel"]["frame_id"][0] == "arm_accelerometer"
    np.testing.assert_array_equal(bag["/clock"].stamp, data["stamps"][::5])
    assert bag["excitation/design"].json() == [{"kind": "multisine"}, {"n": 2}]
    state = bag["velocity_controller/state"]
    assert state["data"].shape == (30, 3)
    assert state["dim"][0] == ("e", 3, 3)
    np.testing.assert_array_equal(state["data"][-1], [43.5, 44.0, 44.5])
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    meta = info["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == storage
    assert meta["message_count"] == 3000 + 3000 + 600 + 2 + 30
    assert meta["duration"]["nanoseconds"] == data["stamps"][-1] - data["stamps"][0]
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/joint_states"]["message_count"] == 3000
    assert topics["/joint_states"]["topic_metadata"]["type_description_hash"] == \
        TS.hash_rihs01(JS)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbags_reads_our_bags_identically(tmp_path, storage):
    """An independent reader (rosbags AnyReader) sees the same messages and definitions."""
    data = _write_demo_bag(tmp_path / "bag", storage, n=500)
    with AnyReader([tmp_path / "bag"], default_typestore=TS) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/joint_states"] == 500 and counts["/accel"] == 500
        pos = [reader.deserialize(raw, c.msgtype).position[0]
               for c, _, raw in reader.messages([c for c in reader.connections
                                                 if c.topic == "/joint_states"])]
        assert all(c.msgdef.data.startswith("std_msgs/Header header") for c in
                   reader.connections if c.topic == "/joint_states")
    np.testing.assert_array_equal(pos, data["pos"])


def test_mcap_library_reads_summary_and_ros2_channel_metadata(tmp_path):
    _write_demo_bag(tmp_path / "bag", "mcap", n=200)
    with (tmp_path / "bag" / "bag_0.mcap").open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        assert summary.statistics.message_count == 200 + 200 + 40 + 2 + 2
        channels = {c.topic: c for c in summary.channels.values()}
        meta = channels["/joint_states"].metadata
        assert yaml.safe_load(meta["offered_qos_profiles"])[0]["reliability"] == "best_effort"
        assert meta["topic_type_hash"] == TS.hash_rihs01(JS)
        schema = summary.schemas[channels["/joint_states"].schema_id]
        assert (schema.name, schema.encoding) == (JS, "ros2msg")
        assert b"MSG: builtin_interfaces/Time" in schema.data
        logs = [m.log_time for _, ch, m in reader.iter_messages(topics=["/joint_states"])]
        assert logs == _stamps(200).tolist()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "serialized_metadata" in metadata["rosbag2"]


def test_bag_written_by_the_mcap_ros2_writer_is_read(tmp_path):
    """A foreign writer (mcap_ros2, zstd chunks, schemas inside chunks), as ros2 bag record."""
    from mcap_ros2.writer import Writer as Ros2Writer

    bag = tmp_path / "foreign"
    bag.mkdir()
    file = bag / "foreign_0.mcap"
    js_def, _ = TS.generate_msgdef(JS, ros_version=2)
    imu_def, _ = TS.generate_msgdef(IMU, ros_version=2)
    n = 700
    st = _stamps(n)
    rng = np.random.default_rng(5)
    pos = rng.normal(size=n)
    acc = rng.normal(size=(n, 3))
    with file.open("wb") as fh:
        w = Ros2Writer(fh)
        s_js = w.register_msgdef(JS, js_def)
        s_imu = w.register_msgdef(IMU, imu_def)
        for k in range(n):
            sec, nsec = divmod(int(st[k]), 10**9)
            header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": ""}
            w.write_message("/joint_states", s_js, {
                "header": header, "name": ["motor_joint"], "position": [pos[k]],
                "velocity": [2 * pos[k]], "effort": [0.0]}, log_time=int(st[k]) + 5000,
                publish_time=int(st[k]))
            w.write_message("/accel", s_imu, {
                "header": {"stamp": {"sec": sec, "nanosec": nsec},
                           "frame_id": "arm_accelerometer"},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
                "angular_velocity_covariance": [-1.0] + [0.0] * 8,
                "linear_acceleration": {"x": acc[k, 0], "y": acc[k, 1], "z": acc[k, 2]},
                "linear_acceleration_covariance": [0.0] * 9}, log_time=int(st[k]) + 7000)
        w.finish()
    # metadata.yaml as rosbag2 writes it
    meta = {"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "mcap", "relative_file_paths": [file.name],
        "duration": {"nanoseconds": int(st[-1] - st[0])},
        "starting_time": {"nanoseconds_since_epoch": int(st[0])}, "message_count": 2 * n,
        "topics_with_message_count": [
            {"topic_metadata": {"name": "/joint_states", "type": JS,
                                "serialization_format": "cdr", "offered_qos_profiles": [],
                                "type_description_hash": TS.hash_rihs01(JS)},
             "message_count": n},
            {"topic_metadata": {"name": "/accel", "type": IMU, "serialization_format": "cdr",
                                "offered_qos_profiles": [],
                                "type_description_hash": TS.hash_rihs01(IMU)},
             "message_count": n}],
        "compression_format": "", "compression_mode": "", "files": [], "custom_data": {},
        "ros_distro": "jazzy"}}
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    for path in (bag, file):  # the bag directory, and the bare .mcap file
        data = read_bag(path)
        assert data.issues == (), data.report()
        assert data.info["message_count"] == 2 * n
        js = data["/joint_states"]
        np.testing.assert_array_equal(js.stamp, st)
        np.testing.assert_array_equal(js.log_time, st + 5000)
        np.testing.assert_array_equal(js.publish_time, st)
        np.testing.assert_array_equal(js["position"][:, 0], pos)
        np.testing.assert_array_equal(js["velocity"][:, 0], 2 * pos)
        np.testing.assert_array_equal(data["/accel"]["linear_acceleration"], acc)
        np.testing.assert_array_equal(data["/accel"]["orientation"][:, 3], 1.0)


def test_split_bag_reads_all_files(tmp_path):
    st = _stamps(1000)
    with BagWriter(tmp_path / "bag") as w:
        w.write_joint_states("joint_states", st[:600], names=["m"], position=np.arange(600.0))
        new_file = w.split()
        w.write_joint_states("joint_states", st[600:], names=["m"],
                             position=np.arange(600.0, 1000.0))
        assert new_file.name == "bag_1.mcap"
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    assert info["relative_file_paths"] == ["bag_0.mcap", "bag_1.mcap"]
    assert [f["message_count"] for f in info["files"]] == [600, 400]
    bag = read_bag(tmp_path / "bag")
    np.testing.assert_array_equal(bag["joint_states"]["position"][:, 0], np.arange(1000.0))
    assert bag.issues == ()


def test_unknown_types_decoded_with_rosbags_and_share_lookup(tmp_path):
    share = tmp_path / "share"
    (share / "flexarm_test_msgs" / "msg").mkdir(parents=True)
    (share / "flexarm_test_msgs" / "msg" / "Gains.msg").write_text(
        "# controller gains\nstd_msgs/Header header\nGain[] gains\nfloat64 KP_MAX=10.0\n")
    (share / "flexarm_test_msgs" / "msg" / "Gain.msg").write_text("string name\nfloat64 value\n")
    msgdef, rihs01 = find_msgdef("flexarm_test_msgs/msg/Gains", search_paths=[share])
    assert "MSG: flexarm_test_msgs/Gain" in msgdef and "MSG: std_msgs/Header" in msgdef
    assert rihs01.startswith("RIHS01_")
    with pytest.raises(BagError, match="neither in the Jazzy typestore"):
        find_msgdef("flexarm_test_msgs/msg/Nope", search_paths=[share])
    # a Twist (typestore type without fast decoder) and the custom type (embedded definition)
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msgdef, "flexarm_test_msgs/msg/Gains"))
    t = store.types
    gains = t["flexarm_test_msgs/msg/Gains"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                                        frame_id=""),
        gains=[t["flexarm_test_msgs/msg/Gain"](name="p", value=0.25)])
    twist = t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=1.5, y=0, z=0),
                                        angular=t["geometry_msgs/msg/Vector3"](x=0, y=0, z=2.0))
    with BagWriter(tmp_path / "bag") as w:
        w.add_topic("gains", "flexarm_test_msgs/msg/Gains", msgdef=msgdef, rihs01=rihs01)
        w.write("gains", 5, bytes(store.serialize_cdr(gains, "flexarm_test_msgs/msg/Gains")))
        w.add_topic("cmd_vel", "geometry_msgs/msg/Twist")
        w.write("cmd_vel", 6, bytes(store.serialize_cdr(twist, "geometry_msgs/msg/Twist")))
    bag = read_bag(tmp_path / "bag")
    assert bag.issues == ()
    assert bag["gains"]["messages"][0].gains[0].value == 0.25
    assert bag["cmd_vel"]["messages"][0].angular.z == 2.0


# ------------------------------------------------------------------------- bad input
def test_missing_and_empty_topics_are_reported(tmp_path):
    with BagWriter(tmp_path / "bag") as w:
        w.write_joint_states("joint_states", _stamps(10), names=["m"], position=np.zeros(10))
        w.add_topic("accel", IMU, offered_qos=(SENSOR_QOS,))
    bag = read_bag(tmp_path / "bag", ["joint_states", "accel", "tuner/result"])
    kinds = {(i.kind, i.topic) for i in bag.issues}
    assert kinds == {("empty_topic", "/accel"), ("missing_topic", "/tuner/result")}
    missing = bag.issues_of("missing_topic")[0].message
    assert "'/tuner/result' is not in the bag" in missing
    assert "'/joint_states': 10" in missing
    assert bag["joint_states"].count == 10
    with pytest.raises(BagError, match="has no messages on '/accel'"):
        bag["accel"]


def test_out_of_order_duplicate_and_gap_stamps_are_reported(tmp_path):
    st = _stamps(1000)
    st = np.delete(st, np.r_[300:340, 700:705])  # two gaps: 40 and 5 samples missing
    st[100], st[101] = st[101], st[100]  # one swap: one step backwards
    st[500] = st[499]  # one repeated stamp
    log = _stamps(st.size, t0=2 * 10**9)  # log times regular: the disorder is in the stamps
    with BagWriter(tmp_path / "bag") as w:
        w.write_joint_states("joint_states", st, names=["m"],
                             position=np.arange(st.size, dtype=float), log_time=log)
    bag = read_bag(tmp_path / "bag")
    by_kind = {i.kind: i.message for i in bag.issues}
    assert set(by_kind) == {"out_of_order", "duplicate_stamps", "gaps"}
    assert by_kind["out_of_order"].startswith("1 of 955 messages")
    assert "first at index 101" in by_kind["out_of_order"]
    assert by_kind["duplicate_stamps"].startswith("1 of 955 messages")
    # steps of 41T and 6T (40 + 5 missing), plus three 2T steps around the swap (s99 -> s101,
    # s100 -> s102) and after the repeated stamp (1 "missing" each): 5 gaps, 48 missing
    assert "5 gaps" in by_kind["gaps"] and "about 48 messages missing" in by_kind["gaps"]
    assert "the largest, 8.2 ms" in by_kind["gaps"]
    assert bag["joint_states"].count == 955  # all read, in log-time order
    np.testing.assert_array_equal(bag["joint_states"]["position"][:, 0], np.arange(955.0))


def test_log_time_disorder_is_sorted_and_reported(tmp_path):
    st = _stamps(100)
    order = np.r_[0:50, 60:100, 50:60]  # 10 messages stored late
    with BagWriter(tmp_path / "bag") as w:
        w.write_joint_states("joint_states", st[order], names=["m"],
                             position=order.astype(float))
    bag = read_bag(tmp_path / "bag")
    assert [i.kind for i in bag.issues] == ["log_time_order"]
    assert bag.issues[0].message.startswith("1 messages on '/joint_states' were stored")
    np.testing.assert_array_equal(bag["joint_states"].log_time, st)
    np.testing.assert_array_equal(bag["joint_states"]["position"][:, 0], np.arange(100.0))


def test_undecodable_messages_are_dropped_and_reported(tmp_path):
    rows = cdr.encode_joint_states(_stamps(20), names=["m"], position=np.arange(20.0))
    with BagWriter(tmp_path / "bag") as w:
        tid = w.add_topic("joint_states", JS)
        for k in range(20):
            w.write(tid, k, rows[k].tobytes()[: 30 if k == 7 else None])
    bag = read_bag(tmp_path / "bag")
    assert [i.kind for i in bag.issues] == ["undecodable", "gaps"]  # the dropped one is a gap
    assert "1 gaps" in bag.issues[1].message and "about 1 messages missing" in \
        bag.issues[1].message
    issue = bag.issues[0]
    assert issue.message.startswith("1 of 20 messages on '/joint_states' cannot be decoded")
    assert "the other 19 were read" in issue.message
    np.testing.assert_array_equal(bag["joint_states"]["position"][:, 0], np.delete(
        np.arange(20.0), 7))


def _chunked_bag(path: Path, n: int, per_chunk: int) -> None:
    rows = cdr.encode_joint_states(_stamps(n), names=["m"], position=np.arange(float(n)))
    with BagWriter(path) as w:
        tid = w.add_topic("joint_states", JS)
        for k in range(n):
            w.write(tid, int(_stamps(n)[k]), rows[k].tobytes())
            if (k + 1) % per_chunk == 0:
                w.flush()


def test_truncated_bag_without_metadata_is_recovered(tmp_path):
    bag = tmp_path / "bag"
    _chunked_bag(bag, 1000, 100)
    file = bag / "bag_0.mcap"
    (bag / "metadata.yaml").unlink()
    # cut inside the 8th chunk: 7 complete chunks (700 messages) survive
    with file.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = chunks[7].chunk_start_offset + chunks[7].chunk_length // 2
    with file.open("r+b") as fh:
        fh.truncate(cut)
    data = read_bag(bag)
    (issue,) = data.issues
    assert issue.kind == "recovered"
    assert "700 messages in 7 complete chunks" in issue.message
    assert "bytes of an incomplete record cut off" in issue.message
    np.testing.assert_array_equal(data["joint_states"]["position"][:, 0], np.arange(700.0))
    # the file is a complete MCAP again and metadata.yaml is back
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 700
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 700
    assert read_bag(bag).issues == ()


def test_truncated_file_with_stale_metadata_is_reported_not_changed(tmp_path):
    bag = tmp_path / "bag"
    _chunked_bag(bag, 500, 100)
    file = bag / "bag_0.mcap"
    size = file.stat().st_size
    with file.open("r+b") as fh:
        fh.truncate(size // 2)
    data = read_bag(bag)
    kinds = sorted(i.kind for i in data.issues)
    assert kinds == ["count_mismatch", "truncated"]
    got = data["joint_states"].count
    assert 100 <= got < 500 and got % 100 == 0
    assert f"holds {got} ({500 - got:+d} missing)" in data.issues_of("count_mismatch")[0].message
    assert f"read {got} messages in {got // 100} complete chunks" in \
        data.issues_of("truncated")[0].message
    assert file.stat().st_size == size // 2  # not repaired: metadata.yaml exists


def test_bag_being_recorded_is_read_without_changes(tmp_path):
    w = BagWriter(tmp_path / "bag").open()
    rows = cdr.encode_joint_states(_stamps(300), names=["m"], position=np.arange(300.0))
    tid = w.add_topic("joint_states", JS)
    for k in range(300):
        w.write(tid, k, rows[k].tobytes())
        if k == 199:
            w.flush()
    data = read_bag(tmp_path / "bag")
    assert [i.kind for i in data.issues] == ["recording", "truncated"]
    assert data["joint_states"].count == 200
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["message_count"] == 200  # the first flush writes
    with AnyReader([tmp_path / "bag"], default_typestore=TS) as reader:  # opens while recorded
        assert sum(1 for _ in reader.messages()) == 200
    with pytest.raises(BagError, match="still being recorded"):
        recover(tmp_path / "bag")
    w.close()
    assert read_bag(tmp_path / "bag")["joint_states"].count == 300


_CRASH = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from flexarm_ros.io import cdr
    from flexarm_ros.io.bags import BagWriter
    w = BagWriter(sys.argv[1], storage=sys.argv[2]).open()
    tid = w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    clock = w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    n = 5350
    st = 10**9 + 200000 * np.arange(n)
    rows = cdr.encode_joint_states(st, names=["m"], position=np.arange(float(n)))
    clocks = cdr.encode_clock(st)
    for k in range(n):
        w.write(tid, int(st[k]), rows[k].tobytes())
        w.write(clock, int(st[k]), clocks[k].tobytes())
        if k % 1000 == 999:
            w.flush()
    print(w.flushed_count, w.message_count, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_killed_writer_loses_only_what_followed_the_last_flush(tmp_path, storage):
    bag = tmp_path / "bag"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", _CRASH, str(bag), storage], env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    flushed, written = map(int, proc.stdout.split())
    assert (flushed, written) == (10000, 10700)
    # the killed bag opens as it stands (live summary + interim metadata.yaml), up to the last
    # flush, before anything repaired it
    interim = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert interim["custom_data"] == {"flexarm_ros.writer": "recording"}
    assert {t["topic_metadata"]["name"] for t in interim["topics_with_message_count"]} == {
        "/joint_states", "/clock"}
    assert interim["message_count"] <= 10000  # rewritten at most once a second: may lag
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 10000
    data = read_bag(bag)
    assert data.issues_of("recovered")
    js = data["joint_states"]
    # exactly the flushed prefix: 5000 samples per topic, none of the 350 after the last flush
    np.testing.assert_array_equal(js["position"][:, 0], np.arange(5000.0))
    assert data["/clock"].count == 5000
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 10000
    assert info["custom_data"] == {}
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 10000
    if storage == "mcap":
        # recovered: a plain MCAP file again (no live tail), readable by a linear stream reader
        with (bag / "bag_0.mcap").open("rb") as fh:
            assert sum(1 for _ in make_reader(fh).iter_messages()) == 10000
        with (bag / "bag_0.mcap").open("rb") as fh:
            from mcap.stream_reader import StreamReader

            kinds = [type(r).__name__ for r in StreamReader(fh).records]
        assert kinds.count("Footer") == 1 and kinds[-1] == "Footer"
        assert kinds.count("DataEnd") == 1


_CHURN = textwrap.dedent("""
    import sys, time
    import numpy as np
    from flexarm_ros.io import cdr
    from flexarm_ros.io.bags import BagWriter
    w = BagWriter(sys.argv[1], chunk_size=int(sys.argv[2])).open()
    tid = w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    n = 400_000  # more than the writer gets through before it is killed (< 1 s)
    st = 10**9 + 200000 * np.arange(n)
    rows = cdr.encode_joint_states(st, names=["m"], position=np.arange(float(n)))
    k = 0
    while k < n:  # until killed: a flush every 7 messages, so most of the time is spent in one
        w.write(tid, int(st[k]), rows[k].tobytes())
        k += 1
        if k % 7 == 0:
            w.flush()
            if k == 7:
                print("flushing", flush=True)
""")


@pytest.mark.parametrize("chunk_size", [1 << 20, 4096])
def test_writer_killed_at_random_times_always_leaves_a_bag_rosbags_opens(tmp_path, chunk_size):
    """kill -9 at random instants of a writer that spends most of its time flushing: rosbags
    opens every killed bag directly (no recover), with a gap-free prefix of what was written.

    The small chunk size makes the live tail grow many times (each growth moves the footer).
    """
    import random

    rng = random.Random(12345)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    for trial in range(12):
        bag = tmp_path / f"bag{trial}"
        proc = subprocess.Popen([sys.executable, "-c", _CHURN, str(bag), str(chunk_size)],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "flushing", proc.stderr
            time.sleep(rng.uniform(0.05, 0.6))
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        with AnyReader([bag], default_typestore=TS) as reader:
            got = [reader.deserialize(raw, c.msgtype).position[0]
                   for c, _, raw in reader.messages()]
        assert len(got) >= 7, trial
        assert len(got) < 400_000, "the writer finished before it was killed"
        np.testing.assert_array_equal(got, np.arange(len(got), dtype=float))
        # our reader repairs it and finds the same gap-free prefix, plus the complete chunks
        # written after the last flush (a full chunk goes to disk at once; the flush commits it)
        data = read_bag(bag)
        assert [i.kind for i in data.issues] == ["recovered"], data.report()
        pos = data["joint_states"]["position"][:, 0]
        assert pos.size >= len(got)
        np.testing.assert_array_equal(pos, np.arange(pos.size, dtype=float))


def test_writer_argument_errors(tmp_path):
    with pytest.raises(BagError, match="storage must be 'mcap' or 'sqlite3', got 'rosbag'"):
        BagWriter(tmp_path / "x", storage="rosbag")
    with pytest.raises(BagError, match="compression must be"):
        BagWriter(tmp_path / "x", compression="gzip")
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "exists").open()
    with BagWriter(tmp_path / "ok") as w:
        w.add_topic("a", JS, offered_qos=(RELIABLE_QOS,))
        with pytest.raises(BagError, match="registered with type"):
            w.add_topic("/a", IMU)
        with pytest.raises(BagError, match="not registered"):
            w.write("b", 0, b"")
        with pytest.raises(BagError, match="as many log times"):
            w.write_batch("a", [1, 2], [b"x"])
    with pytest.raises(BagError, match="does not exist"):
        read_bag(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"holds no \.mcap or \.db3"):
        read_bag(tmp_path / "empty")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="no MCAP magic"):
        read_bag(bad)


def test_compressed_chunks_read(tmp_path):
    st = _stamps(2000)
    for comp in ("zstd", "lz4"):
        with BagWriter(tmp_path / comp, compression=comp, chunk_size=4096) as w:
            w.write_joint_states("js", st, names=["m"], position=np.arange(2000.0))
        bag = read_bag(tmp_path / comp)
        np.testing.assert_array_equal(bag["js"]["position"][:, 0], np.arange(2000.0))
        assert bag.issues == ()
    shutil.rmtree(tmp_path / "zstd")


def test_parameter_events_serialized_by_rclpy_are_decoded(tmp_path):
    # rclpy.serialization (Fast CDR) leaves padding after the last field, which rosbags'
    # deserialize_cdr refuses as a "size mismatch": the messages are still well-formed.
    rclpy_serialization = pytest.importorskip("rclpy.serialization")
    from builtin_interfaces.msg import Time
    from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue

    def event(k: int) -> bytes:
        msg = ParameterEvent(stamp=Time(sec=1_766_340_000 + k, nanosec=5),
                             node="/velocity_controller", changed_parameters=[Parameter(
                                 name="notch.frequency",
                                 value=ParameterValue(type=3, double_value=2500.0 + k))])
        return rclpy_serialization.serialize_message(msg)

    store = get_typestore(Stores.ROS2_JAZZY)
    raw = [event(k) for k in range(3)]
    good = bytes(store.serialize_cdr(_rosbags_event(store, 0), PE))
    assert len(raw[0]) > len(good)  # the trailing bytes this test is about
    with BagWriter(tmp_path / "bag") as w:
        tid = w.add_topic("/parameter_events", PE)
        for k, data in enumerate(raw):
            w.write(tid, 10 + k, data)
        w.write(tid, 20, raw[0][:40])  # truncated: really undecodable
    bag = read_bag(tmp_path / "bag")
    assert [i.kind for i in bag.issues] == ["undecodable"]
    assert "rcl_interfaces/msg/ParameterEvent" in bag.issues[0].message
    assert bag.issues[0].message.startswith("1 of 4 messages on '/parameter_events' cannot")
    msgs = bag["parameter_events"]["messages"]
    assert len(msgs) == 3
    assert [m.changed_parameters[0].value.double_value for m in msgs] == [2500.0, 2501.0, 2502.0]
    assert [m.stamp.sec for m in msgs] == [1_766_340_000, 1_766_340_001, 1_766_340_002]
    assert {m.node for m in msgs} == {"/velocity_controller"}


def _rosbags_event(store, k: int):  # noqa: ANN202 - rosbags message
    t = store.types
    return t["rcl_interfaces/msg/ParameterEvent"](
        stamp=t["builtin_interfaces/msg/Time"](sec=1_766_340_000 + k, nanosec=5),
        node="/velocity_controller", new_parameters=[], deleted_parameters=[],
        changed_parameters=[t["rcl_interfaces/msg/Parameter"](
            name="notch.frequency", value=t["rcl_interfaces/msg/ParameterValue"](
                type=3, bool_value=False, integer_value=0, double_value=2500.0 + k,
                string_value="", byte_array_value=np.zeros(0, np.uint8),
                bool_array_value=np.zeros(0, bool), integer_array_value=np.zeros(0, np.int64),
                double_array_value=np.zeros(0), string_array_value=[]))])


def test_exact_resends_are_read_once_and_real_duplicates_still_reported(tmp_path):
    # What a clean lock-step start-up records: plant_sim re-sends the unanswered sample 0
    # (twice here), the excitation re-publishes the values 0..20 it sent for it; and, later,
    # one real duplicate: sample 50 twice with different content.
    st = _stamps(100)
    joint_k = np.r_[0, 0, 0, 1:51, 50, 51:100]
    joint_pos = np.r_[0.0, 0.0, 0.0, np.arange(1.0, 51.0), 7.5, np.arange(51.0, 100.0)]
    signal_k = np.r_[0:21, 0:21, 21:100]
    with BagWriter(tmp_path / "bag") as w:
        w.write_joint_states("joint_states", st[joint_k], names=["m"], position=joint_pos,
                             log_time=_stamps(joint_k.size, t0=5 * 10**9))
        w.write_joint_states("excitation/signal", st[signal_k], names=["excitation"],
                             position=signal_k.astype(float), effort=np.sin(signal_k),
                             log_time=_stamps(signal_k.size, t0=5 * 10**9))
    bag = read_bag(tmp_path / "bag")
    assert [(i.kind, i.topic) for i in bag.issues] == [("duplicate_stamps", "/joint_states")]
    assert bag.issues[0].message.startswith("1 of 101 messages on '/joint_states'")
    np.testing.assert_array_equal(bag["joint_states"].stamp, st[np.r_[0:51, 50, 51:100]])
    np.testing.assert_array_equal(bag["joint_states"]["position"][:, 0],
                                  np.r_[np.arange(51.0), 7.5, np.arange(51.0, 100.0)])
    sig = bag["excitation/signal"]
    np.testing.assert_array_equal(sig.stamp, st)
    np.testing.assert_array_equal(sig["position"][:, 0], np.arange(100.0))
    np.testing.assert_array_equal(sig.log_time, _stamps(signal_k.size, t0=5 * 10**9)[
        np.r_[0:21, 42:121]])  # the first receipt of each message is kept


def test_an_unstamped_topic_keeps_its_repeated_messages(tmp_path):
    with BagWriter(tmp_path / "bag") as w:  # e.g. a command topic a foreign node never stamps
        w.write_joint_states("torque_cmd", np.zeros(50, dtype=np.int64), names=["m"],
                             effort=np.arange(50.0) % 3, log_time=_stamps(50))
    bag = read_bag(tmp_path / "bag")
    assert bag["torque_cmd"].count == 50
    np.testing.assert_array_equal(bag["torque_cmd"]["effort"][:, 0], np.arange(50.0) % 3)
