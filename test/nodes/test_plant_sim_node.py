"""Tests of the ``plant_sim`` node in separate processes (DDS isolation: test/conftest.py).

``plant_sim`` runs as ``python -m flexarm_ros.nodes.plant_sim`` and the echo controller
(test/nodes/echo_controller.py) as another process; the test process itself only talks to the
node's parameter services and status topic.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import RomFamily, build_family
from flexarm_ros.model.plant import Plant, save_plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
PARAMS_FILE = ROOT / "config" / "plant_sim.yaml"
ECHO = Path(__file__).resolve().parent / "echo_controller.py"
NODE_CMD = [sys.executable, "-m", "flexarm_ros.nodes.plant_sim", "--ros-args",
            "--params-file", str(PARAMS_FILE)]
# The echo controller must get every sample (reliable, --reliable): histories that hold a whole
# run (a keep-last writer drops the oldest samples its readers have not acknowledged).
LOCK_STEP = ["-p", "timing_mode:=lock_step", "-p", "realism.encoder_bits:=0",
             "-p", "qos_overrides./joint_states.publisher.depth:=10000",
             "-p", "qos_overrides./accel.publisher.depth:=10000"]


def _env() -> dict[str, str]:
    env = dict(os.environ)  # ROS_DOMAIN_ID etc. from test/conftest.py
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])]
    )
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Callable[..., subprocess.Popen[bytes]]]:
    """Start processes (logs in tmp_path); stop exactly those at teardown: SIGINT, then kill."""
    started: list[subprocess.Popen[bytes]] = []

    def start(cmd: list[str], name: str) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=_env(),
            stdout=(tmp_path / f"{name}.out").open("wb"),
            stderr=(tmp_path / f"{name}.err").open("wb"),
        )
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in started:
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


def _node_config() -> dict[str, Any]:
    return read_ros_parameters(PARAMS_FILE, "plant_sim")


def _family() -> RomFamily:
    """The ROM family the node builds from config/plant_sim.yaml and config/arm.yaml."""
    model = _node_config()["model"]
    return build_family(
        load_arm_parameters(ROOT / "config" / "arm.yaml"),
        tuple(model["positions"]),
        n_modes=int(model["n_modes"]),
        cutoff=float(model["cutoff"]),
        damping=float(model["damping"]),
        actuator=ActuatorModel(
            bandwidth=float(model["actuator_bandwidth"]), damping=float(model["actuator_damping"])
        ),
    )


def _run_echo(
    tmp_path: Path, steps: int, *extra: str, name: str = "echo", timeout: float = 25.0
) -> dict[str, np.ndarray]:
    out = tmp_path / f"{name}.npz"
    cmd = [sys.executable, str(ECHO), "--steps", str(steps), "--out", str(out), "--reliable",
           "--timeout", str(timeout), *extra]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, timeout=timeout + 15)
    assert proc.returncode == 0, proc.stderr.decode()[-2000:] + proc.stdout.decode()[-500:]
    with np.load(out) as data:
        return {k: data[k] for k in data.files}


def _offline(plant: Plant, record: dict[str, np.ndarray]) -> np.ndarray:
    """Outputs y[0..N] of the plant driven by the applied torques (effort[k] = u[k-1])."""
    effort = record["effort"]
    u = np.append(effort[1:], 0.0)  # u[k] held over [kT, (k+1)T); u[N] does not matter (D = 0)
    return DiscretePlant(plant, 1.0 / float(_node_config()["sample_rate"])).simulate(u)


def _assert_equal_outputs(plant: Plant, record: dict[str, np.ndarray]) -> None:
    ref = _offline(plant, record)
    for key, name in (("position", "motor_angle"), ("velocity", "motor_velocity"),
                      ("accel", "arm_acceleration")):
        got = record[key]
        r = ref[:, plant.output_index(name)]
        missing = np.flatnonzero(~np.isfinite(got))
        assert missing.size == 0, f"{key}: samples missing at {missing}"
        err = np.max(np.abs(got - r)) / np.max(np.abs(r))
        assert err <= 1e-12, f"{key}: relative difference {err:.2e}"


# ------------------------------------------------------------------- the test's ROS side


class _RosSide:
    """rclpy in the test process, in its own context: status topic and parameter client."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("plant_sim_test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: list[dict[str, Any]] = []
        self.node.create_subscription(
            String, "/plant_sim/status", lambda m: self.status.append(json.loads(m.data)), 10
        )

    def wait_status(
        self, predicate: Callable[[dict[str, Any]], bool], timeout: float
    ) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
            for status in reversed(self.status):
                if predicate(status):
                    return status
        last = self.status[-1] if self.status else None
        raise AssertionError(f"no matching status within {timeout} s; last {last!r}")

    def set_parameter(self, name: str, value: float) -> Any:
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, "plant_sim")
        assert client.wait_for_services(timeout_sec=15.0), "plant_sim parameter services missing"
        future = client.set_parameters([Parameter(name, Parameter.Type.DOUBLE, value)])
        self.executor.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done(), "set_parameters did not answer"
        return future.result().results[0]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros() -> Iterator[_RosSide]:
    side = _RosSide()
    yield side
    side.close()


# --------------------------------------------------------------------------------- tests


def test_lock_step_outputs_equal_the_offline_simulation(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]], ros: _RosSide
) -> None:
    steps = 1500
    nan_steps = (300, 301, 900)
    node = processes([*NODE_CMD, *LOCK_STEP], "plant_sim")
    record = _run_echo(tmp_path, steps, "--nan-steps", ",".join(map(str, nan_steps)))
    assert node.poll() is None, "plant_sim died"
    summary = json.loads(str(record["summary"]))
    assert summary["completed"] and summary["first"] == 0 and summary["received"] == steps + 1

    # Published outputs = offline simulation of the same family fed the applied torques.
    family = _family()
    _assert_equal_outputs(family.at(0.19).plant, record)
    effort, command = record["effort"], record["command"]
    ok = np.isfinite(command[:-1])
    np.testing.assert_array_equal(effort[1:][ok], command[:-1][ok])  # accepted: applied as sent
    for k in nan_steps:  # rejected: the last good command is held
        assert math.isnan(command[k])
        assert effort[k + 1] == effort[k]
    assert np.max(np.abs(record["position"])) > 1e-3  # the arm moved

    # /clock: one message per sample, advancing by exactly 1/sample_rate.
    period_ns = round(1e9 / float(_node_config()["sample_rate"]))
    assert int(record["period_ns"]) == period_ns == 200_000
    clock = record["clock_ns"]
    assert clock.size >= steps + 1, clock.size
    # (sample 0 may come more than once: it is re-sent until the first command answers)
    start = int(np.argmax(clock > 0)) - 1
    assert start >= 0 and np.all(clock[: start + 1] == 0)
    np.testing.assert_array_equal(np.diff(clock[start:]), period_ns)
    assert clock[-1] == steps * period_ns

    # NaN commands rejected and counted. (Every effort above equals the command
    # sent for that sample, so no lock-step timeout happened during the run; once the controller
    # has gone, the node advances once per lock_step.timeout with the held command.)
    status = ros.wait_status(lambda s: s["commands_received"] >= steps, timeout=5.0)
    assert status["commands_received"] == steps
    assert status["rejected_commands"] == len(nan_steps)
    assert status["stale_commands"] <= 2  # answers to a re-sent sample 0, if any
    assert status["step"] - status["lock_step_timeouts"] == steps
    assert status["lock_step_timeouts"] <= 5
    assert status["time"] == pytest.approx(status["step"] * 2e-4, rel=1e-12)


def test_load_position_is_live_in_range_and_rejected_outside(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]], ros: _RosSide
) -> None:
    node = processes([*NODE_CMD, *LOCK_STEP], "plant_sim")
    accepted = ros.set_parameter("load_position", 0.195)
    assert accepted.successful, accepted.reason
    rejected = ros.set_parameter("load_position", 0.25)
    assert not rejected.successful
    assert "0.25" in rejected.reason and "outside the family's range" in rejected.reason
    # (statuses from before the change may still be queued: wait for the new value, then check
    # that a later one still has it, i.e. the rejected 0.25 changed nothing)
    ros.wait_status(lambda s: s["load_position"] == 0.195, timeout=5.0)
    ros.status.clear()
    assert ros.wait_status(lambda s: True, timeout=5.0)["load_position"] == 0.195
    # The accepted position is what the node now simulates.
    record = _run_echo(tmp_path, 400)
    assert node.poll() is None
    _assert_equal_outputs(_family().at(0.195).plant, record)
    with pytest.raises(AssertionError, match="relative difference"):
        _assert_equal_outputs(_family().at(0.19).plant, record)


def test_plant_file_is_simulated_as_given(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]]
) -> None:
    plant = _family().at(0.1825).plant
    path = save_plant(tmp_path / "plant.npz", plant)
    processes([*NODE_CMD, *LOCK_STEP, "-p", f"model.plant_file:={path}"], "plant_sim")
    record = _run_echo(tmp_path, 400)
    _assert_equal_outputs(plant, record)


@pytest.mark.parametrize("kind", ["missing", "not_npz"])
def test_invalid_plant_file_stops_the_node_at_start_up(
    tmp_path: Path, processes: Callable[..., subprocess.Popen[bytes]], kind: str
) -> None:
    path = tmp_path / f"{kind}_plant.npz"
    if kind == "not_npz":
        path.write_text("A: [[0, 1], [0, 0]]\n")
    node = processes([*NODE_CMD, *LOCK_STEP, "-p", f"model.plant_file:={path}"], "plant_sim")
    code = node.wait(timeout=25.0)
    stderr = (tmp_path / "plant_sim.err").read_text()
    assert code != 0
    assert code == 2
    assert "ERROR: plant_sim cannot start" in stderr
    assert str(path) in stderr
    assert ("does not exist" if kind == "missing" else "not a readable NPZ archive") in stderr
