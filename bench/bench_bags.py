"""Benchmark: read a bag of >= 1 million encoder samples (sensor_msgs/JointState).

Writes a bag with ``--messages`` JointState samples at 5 kHz (one joint, position/velocity/effort)
with :class:`flexarm_ros.io.bags.BagWriter`, then in the same run reads it

* with :func:`flexarm_ros.io.bags.read_bag` (vectorised CDR decoding), and
* with a plain rosbags loop: ``AnyReader`` + ``deserialize`` of every message, collecting
  position/velocity/effort into NumPy arrays,

checks that both give the same numbers, and prints messages per second for each
(and the write rate). Usage::

    .venv/bin/python bench/bench_bags.py [--messages 1000000] [--storage mcap|sqlite3] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from flexarm_ros.io.bags import BagWriter, read_bag


def write_bag(path: Path, n: int, storage: str) -> float:
    """Write n JointState samples at 5 kHz; returns the write time [s]."""
    stamps = np.arange(n, dtype=np.int64) * 200_000 + 1_000_000_000
    t = (stamps - stamps[0]) / 1e9
    start = time.perf_counter()
    with BagWriter(path, storage=storage) as writer:
        writer.write_joint_states(
            "/joint_states", stamps, names=["motor_joint"],
            position=np.sin(2 * np.pi * 3 * t), velocity=np.cos(2 * np.pi * 3 * t),
            effort=0.01 * np.arange(n) % 1.0,
        )
    return time.perf_counter() - start


def read_ours(path: Path) -> tuple[float, np.ndarray, np.ndarray]:
    start = time.perf_counter()
    data = read_bag(path, ["/joint_states"])
    js = data["/joint_states"]
    elapsed = time.perf_counter() - start
    return elapsed, js.stamp, js["position"][:, 0]


def read_rosbags(path: Path) -> tuple[float, np.ndarray, np.ndarray]:
    start = time.perf_counter()
    stamps: list[int] = []
    pos: list[float] = []
    vel: list[float] = []
    eff: list[float] = []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            pos.append(msg.position[0])
            vel.append(msg.velocity[0])
            eff.append(msg.effort[0])
    out = np.asarray(stamps, dtype=np.int64), np.asarray(pos)
    np.asarray(vel)
    np.asarray(eff)
    return time.perf_counter() - start, *out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--messages", type=int, default=1_000_000)
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_bag"
        t_write = write_bag(path, args.messages, args.storage)
        size = sum(p.stat().st_size for p in path.iterdir())
        t_ours, s_ours, p_ours = read_ours(path)
        t_ref, s_ref, p_ref = read_rosbags(path)
    assert np.array_equal(s_ours, s_ref), "read_bag and rosbags disagree on the stamps"
    assert np.array_equal(p_ours, p_ref), "read_bag and rosbags disagree on the positions"
    n = args.messages
    result = {
        "messages": n,
        "storage": args.storage,
        "bag_bytes": size,
        "write_s": t_write,
        "write_msgs_per_s": n / t_write,
        "read_bag_s": t_ours,
        "read_bag_msgs_per_s": n / t_ours,
        "rosbags_loop_s": t_ref,
        "rosbags_loop_msgs_per_s": n / t_ref,
        "speedup": t_ref / t_ours,
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"bag: {n} JointState messages, {args.storage}, {size / 1e6:.1f} MB")
    print(f"write (BagWriter.write_joint_states): {t_write:7.2f} s  {n / t_write:12,.0f} msg/s")
    print(f"read_bag (vectorised CDR):            {t_ours:7.2f} s  {n / t_ours:12,.0f} msg/s")
    print(f"rosbags AnyReader + deserialize loop: {t_ref:7.2f} s  {n / t_ref:12,.0f} msg/s")
    print(f"read_bag / rosbags speed ratio: {t_ref / t_ours:.1f}; results identical")


if __name__ == "__main__":
    main()
