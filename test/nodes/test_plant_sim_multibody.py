"""``plant_sim`` with the multibody backend (``model.kind: multibody``) in separate processes.

The must-show of issue 15: the lock-step output of the node equals an offline run of the same
multibody plant (:class:`flexarm_ros.multibody.MultibodyBackend`, built from the same bench file)
fed the same command sequence, to 1e-9 (the run is deterministic: one thread, the regular Exudyn
module, the noise seeded). A 4-element copy of ``config/bench_arm.yaml`` keeps the run short
(every realism feature of the bench file stays on). Helpers: test/nodes/test_plant_sim_node.py.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flexarm_ros.multibody.backend import MultibodyBackend

from test_plant_sim_node import LOCK_STEP, NODE_CMD, ROOT, _node_config, _run_echo, _RosSide
from test_plant_sim_node import processes, ros  # noqa: F401 - pytest fixtures

pytestmark = pytest.mark.ros

BENCH = ROOT / "config" / "bench_arm.yaml"


def _bench_file(tmp_path: Path, name: str = "bench.yaml", **changes: dict[str, Any]) -> Path:
    """A copy of config/bench_arm.yaml with 4 elements and ``changes`` per block."""
    data = yaml.safe_load(BENCH.read_text())
    block = data["/**"]["ros__parameters"]
    block["arm"]["elements"] = 4
    for key, values in changes.items():
        target = block["arm"] if key == "arm" else block["multibody"][key]
        target.update(values)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _multibody(path: Path, *extra: str) -> list[str]:
    return [*NODE_CMD, *LOCK_STEP, "-p", "model.kind:=multibody", "-p",
            f"model.bench_file:={path}", *extra]


def _offline(path: Path, commands: np.ndarray, command_limit: float) -> np.ndarray:
    """Readings y[0..N] of the same backend offline for commands u[0..N-1] (NaN: rejected)."""
    config = _node_config()
    backend = MultibodyBackend.from_file(
        path, sample_time=1.0 / float(config["sample_rate"]),
        load_position=float(config["load_position"]), nominal_payload_position=0.19,
        command_limit=command_limit)
    rows = []
    for u in commands:
        m = backend.measure()
        rows.append((m.position, m.velocity, m.effort, m.acceleration))
        backend.apply(float(u))
        backend.advance()
    m = backend.measure()
    rows.append((m.position, m.velocity, m.effort, m.acceleration))
    return np.asarray(rows)


def test_multibody_lock_step_output_equals_the_offline_multibody_run(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]],  # noqa: F811
    ros: _RosSide,  # noqa: F811
) -> None:
    steps = 1200
    nan_steps = (200, 201, 700)
    path = _bench_file(tmp_path)
    node = processes(_multibody(path), "plant_sim")
    record = _run_echo(tmp_path, steps, "--nan-steps", ",".join(map(str, nan_steps)),
                       "--amplitude", "0.5", timeout=90.0)
    assert node.poll() is None, "plant_sim died"
    summary = json.loads(str(record["summary"]))
    assert summary["completed"] and summary["received"] == steps + 1

    command = record["command"][:steps]
    assert all(math.isnan(command[k]) for k in nan_steps)
    ref = _offline(path, command, float(_node_config()["command_limit"]))
    for j, key in enumerate(("position", "velocity", "effort", "accel")):
        got = record[key]
        assert np.all(np.isfinite(got)), f"{key}: samples missing"
        err = np.max(np.abs(got - ref[:, j])) / np.max(np.abs(ref[:, j]))
        assert err <= 1e-9, f"{key}: relative difference {err:.2e}"
    # the bench realism is on (so the comparison covers it): delay, current loop, noise, offset
    assert record["effort"][1] == 0.0 and record["effort"][2] != 0.0  # one sample of delay
    assert np.max(np.abs(record["velocity"])) > 0.5  # the arm moved
    # a different command sequence gives a different output (the check can fail)
    other = _offline(path, np.roll(command, 1), 28.8)
    assert np.max(np.abs(other[:, 1] - record["velocity"])) > 1e-3

    status = ros.wait_status(lambda s: s["commands_received"] >= steps, timeout=10.0)
    assert status["backend"] == "multibody" and status["state"] == "running"
    assert status["rejected_commands"] == len(nan_steps)
    assert status["step"] - status["lock_step_timeouts"] == steps
    assert status["payload_position"] == pytest.approx(0.1935, abs=1e-12)  # mounting offset
    assert status["load_position"] == 0.19 and status["elements"] == 4


def test_newton_failure_stops_the_plant_with_zero_torque_and_finite_samples(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]],  # noqa: F811
    ros: _RosSide,  # noqa: F811
) -> None:
    path = _bench_file(tmp_path, drive={"torque_limit": math.inf})
    node = processes(_multibody(path, "-p", "command_limit:=1.0e12"), "plant_sim")
    record = _run_echo(tmp_path, 40, "--amplitude", "1.0e9", timeout=60.0)
    assert node.poll() is None, "plant_sim died"
    for key in ("position", "velocity", "effort", "accel"):
        assert np.all(np.isfinite(record[key])), key  # never NaN
    assert np.all(record["effort"] == 0.0)  # the first sample failed: zero torque throughout
    status = ros.wait_status(lambda s: s.get("state") == "failed", timeout=10.0)
    assert "Newton" in status["reason"] and status["failed_steps"] == 1
    assert status["step"] >= 40  # the node keeps answering


@pytest.mark.parametrize(
    ("changes", "param", "words"),
    [
        ({"arm": {"payload_position": 0.3}}, "payload_position", "on the arm"),
        ({"arm": {"flexural_rigidity": 0.0}}, "flexural_rigidity", "positive"),
        ({"integrator": {"substeps": 2}}, "substeps", "too coarse"),
        ({"integrator": {"sample_time": 1e-4}}, "sample_time", "sample_rate"),
    ],
)
def test_bad_bench_file_stops_the_node_at_start_up(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]],  # noqa: F811
    changes: dict[str, Any], param: str, words: str,
) -> None:
    path = _bench_file(tmp_path, **changes)
    node = processes(_multibody(path), "plant_sim")
    assert node.wait(timeout=30.0) == 2
    lines = [ln for ln in (tmp_path / "plant_sim.err").read_text().splitlines() if ln.strip()]
    assert len(lines) == 1, lines  # one sentence, no traceback
    assert lines[0].startswith("ERROR: plant_sim cannot start") and repr(param) in lines[0]
    assert words in lines[0]


def test_unknown_model_kind_stops_the_node_at_start_up(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]],  # noqa: F811
) -> None:
    node = processes([*NODE_CMD, *LOCK_STEP, "-p", "model.kind:=abaqus"], "plant_sim")
    assert node.wait(timeout=30.0) == 2
    err = (tmp_path / "plant_sim.err").read_text()
    assert "ERROR: plant_sim cannot start" in err and "'model.kind'" in err


def test_real_time_mode_runs_the_multibody_backend_and_counts_its_overruns(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]],  # noqa: F811
    ros: _RosSide,  # noqa: F811
) -> None:
    path = _bench_file(tmp_path)
    node = processes([*NODE_CMD, "-p", "model.kind:=multibody", "-p",
                      f"model.bench_file:={path}"], "plant_sim")
    first = ros.wait_status(lambda s: s["step"] > 0, timeout=30.0)
    later = ros.wait_status(lambda s: s["time"] >= first["time"] + 0.05, timeout=30.0)
    assert node.poll() is None
    assert later["backend"] == "multibody" and later["state"] == "running"
    # ~400 samples/s of computation against 5000 due: it falls behind and says so
    assert later["real_time_overruns"] > 0
