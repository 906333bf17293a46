"""Tests of ``flexarm bag info`` and ``flexarm bag recover`` (flexarm_ros.cli.bag_cmd)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import yaml
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from flexarm_ros.cli.main import main

REPO = Path(__file__).resolve().parents[2]
TS = get_typestore(Stores.ROS2_JAZZY)

_KILLED = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from flexarm_ros.io import cdr
    from flexarm_ros.io.bags import BagWriter
    w = BagWriter(sys.argv[1]).open()
    tid = w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    st = 10**9 + 200000 * np.arange(1000)
    rows = cdr.encode_joint_states(st, names=["m"], position=np.arange(1000.0))
    for k in range(1000):
        if k == 40:
            continue  # one sample never written: a gap the report names
        w.write(tid, int(st[k]), rows[k].tobytes())
        if k == 599:
            w.flush()
    os.kill(os.getpid(), signal.SIGKILL)
""")


def run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _killed_bag(tmp_path: Path) -> Path:
    bag = tmp_path / "bag"
    proc = subprocess.run([sys.executable, "-c", _KILLED, str(bag)],
                          env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return bag


def test_info_reports_a_killed_bag_without_changing_it(tmp_path):
    bag = _killed_bag(tmp_path)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    code, out, err = run(["bag", "info", str(bag), "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["topics"]["/joint_states"]["count"] == 599  # the flushed 600 less the gap
    kinds = {i["kind"] for i in doc["issues"]}
    assert "gaps" in kinds
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    code, out, _ = run(["bag", "info", str(bag)])
    assert code == 0 and "/joint_states" in out and "599 messages" in out


def test_recover_closes_a_killed_bag(tmp_path):
    bag = _killed_bag(tmp_path)
    code, out, err = run(["bag", "recover", str(bag)])
    assert code == 0, err
    assert "bag_0.mcap: 599 messages in 1 complete chunks" in out
    assert out.strip().endswith(str(bag / "metadata.yaml"))
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 599
    assert info["custom_data"] == {}
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 599
    with (bag / "bag_0.mcap").open("rb") as fh:  # a plain MCAP file: no live tail left
        names = [type(r).__name__ for r in StreamReader(fh).records]
    assert names[-1] == "Footer" and names.count("Footer") == 1
    code, out, _ = run(["bag", "recover", str(bag)])  # again: nothing left to repair
    assert code == 0 and "bag_0.mcap: complete, 599 messages" in out


def test_recover_errors_are_one_sentence(tmp_path):
    code, out, err = run(["bag", "recover", str(tmp_path / "nope")])
    assert code == 2 and out == ""
    assert err.startswith("ERROR: Bag ") and "is not a directory" in err
    assert err.count("\n") == 1
    (tmp_path / "empty").mkdir()
    code, _, err = run(["bag", "recover", str(tmp_path / "empty")])
    assert code == 2 and "holds no .mcap or .db3 storage file" in err
