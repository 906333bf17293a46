"""Node tests of drive_bridge: the node, an emulated drive and this test as three processes.

Bus: python-can's ``virtual`` interface works within one process only and SocketCAN's vcan needs
a kernel module this machine does not have (no modprobe, ``ip link add ... type vcan`` fails), so
the bridge and the emulated drive (``python -m flexarm_ros.testing.cia402_emulator``) share a
``udp_multicast`` bus on the loopback (a random port per test, so runs do not hear each other).
The node runs unchanged, with no test-only code path.

Here the PI velocity loop is closed in this process on the bridge's topics and compared with
PlantSimulator directly (see test/io/test_cia402.py for the derivation of the quantisation
bound); test_bridge_vs_plant_sim.py runs the velocity_controller, excitation and frf_estimator
nodes against the bridge and against plant_sim.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from flexarm_ros.model.arm import load_arm_parameters  # noqa: E402
from flexarm_ros.model.family import build_family  # noqa: E402
from flexarm_ros.model.plant import save_plant  # noqa: E402
from flexarm_ros.model.rom import ActuatorModel  # noqa: E402
from flexarm_ros.sim.plant_simulator import PlantSimulator  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
GROUP = "239.74.163.2"
T = 1e-3
VELOCITY_UNIT = 2.0 * math.pi / 60.0 * 0.01  # 0.01 rpm
RATED_TORQUE = 4.8
TORQUE_QUANTUM = RATED_TORQUE / 1000.0


@pytest.fixture(scope="module")
def plant_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    params = load_arm_parameters(str(REPO / "config" / "arm.yaml"))
    family = build_family(
        params.replace(coupling_stiffness=math.inf),
        (0.19,),
        n_modes=2,
        damping=0.015,
        actuator=ActuatorModel(bandwidth=2.0 * math.pi * 800.0, damping=0.7),
    )
    path = tmp_path_factory.mktemp("plant") / "rigid2.npz"
    save_plant(path, family.at(0.19).plant)
    return path


class Emulator:
    """The emulated drive as a process, driven through its standard input."""

    def __init__(self, port: int, plant_file: Path, sample_rate: float) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "flexarm_ros.testing.cia402_emulator", "--interface", "udp_multicast",
             "--channel", GROUP, "--port", str(port), "--plant-file", str(plant_file),
             "--sample-rate", str(sample_rate), "--velocity-unit", repr(VELOCITY_UNIT),
             "--rated-torque", repr(RATED_TORQUE)],
            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        assert self.proc.stdout is not None
        assert self.proc.stdout.readline().strip() == "READY"

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def status(self) -> dict:
        self.send("status")
        assert self.proc.stdout is not None
        return json.loads(self.proc.stdout.readline())

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(5)


def start_bridge(tmp_path: Path, port: int, **params: object) -> subprocess.Popen:
    base = {
        "can": {"interface": "udp_multicast", "channel": GROUP, "port": port},
        "scaling": {"velocity_unit": VELOCITY_UNIT, "rated_torque": 0.0},
        "accel": {"object": "0x2100:00"},
        "sample_rate": 1.0 / T,
    }
    base.update(params)
    path = tmp_path / f"drive_bridge_{port}.yaml"
    path.write_text(json.dumps({"drive_bridge": {"ros__parameters": base}}))  # JSON is YAML
    return subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.nodes.drive_bridge", "--ros-args", "--params-file", str(path)],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def stop_bridge(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            return -9
    return int(proc.returncode)


class Client(Node):
    """The test's side of the graph."""

    def __init__(self, context, *, reliable: bool) -> None:  # noqa: ANN001
        super().__init__(f"drive_bridge_test_{os.getpid()}", context=context)
        qos = (QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
               if reliable else qos_profile_sensor_data)
        self.samples: list[JointState] = []
        self.accel: list[Imu] = []
        self.status: dict = {}
        self.faults: list[dict] = []
        self.on_sample = None
        self.create_subscription(JointState, "joint_states", self._on_joint, qos)
        self.create_subscription(Imu, "accel", self.accel.append, qos)
        self.status_log: list[tuple[float, dict]] = []  # (receipt time, status)
        self.create_subscription(String, "drive_bridge/status", self._on_status, 10)
        faults_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(String, "drive_bridge/faults", lambda m: self.faults.append(json.loads(m.data)), faults_qos)
        self.pub = self.create_publisher(JointState, "torque_cmd", QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.enable = self.create_client(Trigger, "drive_bridge/enable")

    def _on_status(self, msg: String) -> None:
        self.status = json.loads(msg.data)
        self.status_log.append((time.monotonic(), self.status))

    def _on_joint(self, msg: JointState) -> None:
        self.samples.append(msg)
        if self.on_sample is not None:
            self.on_sample(msg)

    def command(self, torque: float, stamp=None) -> None:  # noqa: ANN001
        msg = JointState()
        msg.name = ["motor_joint"]
        msg.effort = [float(torque)]
        if stamp is not None:
            msg.header.stamp = stamp
        self.pub.publish(msg)


def spin_until(executor, predicate, timeout: float) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.01)
    return predicate()


@pytest.fixture
def ros():  # noqa: ANN201
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def _pi_loop(plant, reference, kp, ki, *, meas_noise=None, torque_noise=None):  # noqa: ANN001, ANN202
    """PlantSimulator with a PI on the velocity and the drive's one-sample command delay."""
    n = len(reference)
    nm = np.zeros(n) if meas_noise is None else meas_noise
    nt = np.zeros(n) if torque_noise is None else torque_noise
    sim = PlantSimulator(plant, T)
    integral, held, v_out = 0.0, 0.0, np.zeros(n)
    for k in range(n):
        v = sim.measure().velocity
        v_out[k] = v
        e = reference[k] - (v + nm[k])
        integral += ki * T * e
        sim.apply(held + nt[k])
        sim.advance()
        held = kp * e + integral
    return v_out


def test_lock_step_velocity_step_matches_plant_simulator_and_ctrl_c_disables(
    tmp_path: Path, plant_file: Path, ros  # noqa: ANN001
) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from flexarm_ros.model.plant import load_plant

    port = random.randint(40000, 60000)
    emulator = Emulator(port, plant_file, 1.0 / T)
    bridge = start_bridge(tmp_path, port, timing_mode="lock_step", lock_step={"timeout": 0.5},
                          watchdog={"command_timeout": 2.0, "quick_stop_delay": 1.0, "feedback_timeout": 1.0})
    client = Client(ros, reliable=True)
    executor = SingleThreadedExecutor(context=ros)
    executor.add_node(client)
    kp, ki, n, lead = 1.0, 10.0, 400, 20
    reference = np.r_[np.zeros(lead), 2.0 * np.ones(n - lead)]
    state = {"integral": 0.0, "k": 0}

    def controller(msg: JointState) -> None:
        k = state["k"]
        if k >= n:
            return
        e = reference[k] - msg.velocity[0]
        state["integral"] += ki * T * e
        state["k"] = k + 1
        client.command(kp * e + state["integral"], msg.header.stamp)

    client.on_sample = controller
    try:
        assert spin_until(executor, lambda: len(client.samples) >= n, 60.0), (
            f"{len(client.samples)} samples, status {client.status}")
        samples = client.samples[:n]
        stamps = np.array([s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in samples])
        assert np.all(np.diff(stamps) == round(T * 1e9))  # lock-step: no sample skipped
        assert samples[0].name == ["motor_joint"]
        v_bridge = np.array([s.velocity[0] for s in samples])
        assert len(client.accel) > 0 and client.accel[-1].header.frame_id == "arm_accelerometer"

        plant = load_plant(plant_file)
        v_ref = _pi_loop(plant, reference, kp, ki)
        pulse = np.zeros(n)
        pulse[0] = 1.0
        h_v = _pi_loop(plant, np.zeros(n), kp, ki, meas_noise=pulse)
        h_t = _pi_loop(plant, np.zeros(n), kp, ki, torque_noise=pulse)
        bound = VELOCITY_UNIT / 2 * (1 + np.abs(h_v).sum()) + TORQUE_QUANTUM / 2 * np.abs(h_t).sum()
        error = np.abs(v_bridge - v_ref).max()
        print(f"lock-step step: max |v_bridge - v_ref| = {error:.3e} rad/s, bound {bound:.3e} rad/s")
        assert v_ref[-1] == pytest.approx(2.0, abs=0.1)
        assert error <= bound
        spin_until(executor, lambda: client.status.get("lock_step_timeouts") is not None, 2.0)
        status = emulator.status()
        assert status["state"] == "OPERATION ENABLED"
        # Ctrl-C: the node disables the drive and puts it to pre-operational
        assert stop_bridge(bridge) == 0
        status = emulator.status()
        assert status["state"] == "SWITCH ON DISABLED"
        assert status["nmt"] == "PRE-OPERATIONAL"
    finally:
        stop_bridge(bridge)
        emulator.stop()
        executor.shutdown()
        client.destroy_node()


def test_real_time_fault_is_reported_and_lost_drive_trips_the_watchdog(
    tmp_path: Path, plant_file: Path, ros  # noqa: ANN001
) -> None:
    from rclpy.executors import SingleThreadedExecutor

    port = random.randint(40000, 60000)
    rate = 500.0
    emulator = Emulator(port, plant_file, rate)
    bridge = start_bridge(tmp_path, port, sample_rate=rate,
                          watchdog={"command_timeout": 0.5, "quick_stop_delay": 0.5, "feedback_timeout": 0.1})
    client = Client(ros, reliable=False)
    executor = SingleThreadedExecutor(context=ros)
    executor.add_node(client)
    client.create_timer(0.01, lambda: client.command(0.2))  # a live commander, 100 Hz
    try:
        assert spin_until(executor, lambda: client.status.get("state") == "OPERATION ENABLED", 30.0), client.status
        count0, t0, logged0 = len(client.samples), time.monotonic(), len(client.status_log)
        spin_until(executor, lambda: len(client.status_log) >= logged0 + 3, 5.0)
        rate_seen = (len(client.samples) - count0) / (time.monotonic() - t0)
        (ta, a), (tb, b) = client.status_log[logged0], client.status_log[-1]
        rate_drive = (b["samples_received"] - a["samples_received"]) / (tb - ta)
        print(f"real time at {rate:g} Hz: drive samples at {rate_drive:.0f} Hz, joint_states "
              f"received at {rate_seen:.0f} Hz, status {client.status}")
        # Best effort guarantees no delivery rate (a loaded 2-core machine drops many; the bench
        # measures it): the bridge's own count of drive samples (each published) shows real time.
        assert rate_drive > 0.3 * rate and rate_seen > 0
        assert client.samples[-1].effort[0] == pytest.approx(0.2, abs=TORQUE_QUANTUM)

        emulator.send("fault 0x2310")
        assert spin_until(executor, lambda: {("emcy", "0x2310"), ("drive", "0x2310")}
                          <= {(f["source"], f["code"]) for f in client.faults}, 5.0), client.faults
        spin_until(executor, lambda: False, 0.3)
        assert client.samples[-1].effort[0] == 0.0  # torque stopped although commands continue
        status = emulator.status()
        assert status["state"] == "FAULT" and status["applied_torque"] == 0.0
        assert spin_until(executor, lambda: client.status.get("state") == "FAULT", 2.0)

        assert client.enable.wait_for_service(5.0)
        future = client.enable.call_async(Trigger.Request())
        assert spin_until(executor, future.done, 5.0) and future.result().success
        assert spin_until(executor, lambda: client.status.get("state") == "OPERATION ENABLED", 5.0), client.status

        emulator.stop()  # the drive is gone
        assert spin_until(executor, lambda: any(f["source"] == "feedback" for f in client.faults), 5.0), client.faults
        assert spin_until(executor, lambda: client.status.get("tripped") == "feedback", 2.0), client.status
        assert stop_bridge(bridge) == 0
    finally:
        stop_bridge(bridge)
        emulator.stop()
        executor.shutdown()
        client.destroy_node()
