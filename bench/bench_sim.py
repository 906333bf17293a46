"""Benchmark of the simulator: ROM stepping throughput and the lock-step loop rate over ROS 2.

Run from the repository root::

    .venv/bin/python bench/bench_sim.py            # everything (about 1-2 minutes)
    .venv/bin/python bench/bench_sim.py --skip-ros # only the numerical part

Part 1 (no ROS): the paper-like ROM (config/arm.yaml family at 0.19 m, 11 flexible modes + rigid
mode + actuator = 26 states) at 5 kHz: ``DiscretePlant.simulate`` (batch) and
``DiscretePlant.step`` (per sample) against ``scipy.signal.dlsim`` on the same discrete model.

Part 2 (ROS): steps per second of the lock-step loop between ``plant_sim`` and the echo
controller (test/nodes/echo_controller.py) in another process, beside a raw rclpy ping-pong
measured in the same run: a "pong" process with the same topics, message type, QoS and
executor as ``plant_sim`` but no simulation (``--role pong``), driven by the same echo
controller. Each is run with a controller that reads ``joint_states`` only and with one that
reads all three published topics (``joint_states``, ``accel``, ``/clock``). Both executors
are measured: ``rclpy.experimental.EventsExecutor`` (what ``plant_sim``'s ``main()`` uses,
spun by ``flexarm_ros.nodes._common.spin_events``) and ``SingleThreadedExecutor``
(``--role plant_sim_single`` runs the unchanged ``PlantSimNode`` under ``rclpy.spin``).
The table gives medians over the repeats and, in %, the median ratio of each run to the
ping-pong run made just before it (paired, so that load changes between repeats cancel).

Targets: batch >= 1000x real time; step >= 50x real time (<= 4 us per 200 us sample);
plant_sim lock-step >= 70 % of the ping-pong rate with the same executor.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

ECHO = ROOT / "test" / "nodes" / "echo_controller.py"
DT = 2e-4  # 5 kHz
BATCH_TARGET = 1000.0  # x real time
STEP_TARGET = 50.0  # x real time
LOOP_TARGET = 0.70  # of ping-pong
#: Lock-step runs: raw ping-pong (joint_states only), plant_sim with a controller that reads
#: joint_states only (like velocity_controller), pong publishing all three topics, plant_sim with
#: a controller that reads all three (joint_states, accel, /clock).
KINDS = ("pong", "plant_sim", "pong3", "plant_sim3")


# ============================================================================ part 1: numbers


def _paper_rom():  # noqa: ANN202 - returns a Plant; imports kept local to the role
    import math as _m

    from flexarm_ros.model.arm import load_arm_parameters
    from flexarm_ros.model.family import build_family
    from flexarm_ros.model.rom import ActuatorModel

    family = build_family(
        load_arm_parameters(ROOT / "config" / "arm.yaml"), n_modes=11, damping=0.015,
        actuator=ActuatorModel(bandwidth=2 * _m.pi * 800.0, damping=0.7),
    )
    return family.at(0.19).plant


def _best(fn, repeats: int) -> float:  # noqa: ANN001
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


Row = tuple[str, str, str, str]


def bench_numbers(samples: int, step_samples: int, repeats: int) -> list[Row]:
    """Time batch simulate, per-sample step and scipy dlsim; return table rows."""
    import numpy as np
    import scipy.signal

    from flexarm_ros.sim.discrete import DiscretePlant

    plant = _paper_rom()
    dp = DiscretePlant(plant, DT)
    rng = np.random.default_rng(0)
    u = 0.1 + np.where(rng.random(samples) < 0.5, -1.0, 1.0)
    dp.simulate(u[:1000], x0=np.zeros(plant.n_states))  # build the lifted operators once

    t_batch = _best(lambda: dp.simulate(u, x0=np.zeros(plant.n_states)), repeats)
    y_batch = dp.simulate(u, x0=np.zeros(plant.n_states))

    system = (dp.Ad, dp.Bd, dp.Cd, dp.Dd, DT)
    dl_samples = min(samples, 50_000)
    t_dlsim = _best(lambda: scipy.signal.dlsim(system, u[:dl_samples]), max(1, repeats - 1))
    _, y_dl, _ = scipy.signal.dlsim(system, u[:dl_samples])
    err = float(np.max(np.abs(y_batch[:dl_samples] - y_dl) / np.max(np.abs(y_dl), axis=0)))

    step = dp.step
    us = [float(v) for v in u[:step_samples]]

    def run_steps() -> None:
        dp.reset()
        for v in us:
            step(v)

    t_step = _best(run_steps, repeats) / step_samples

    sim_time = samples * DT
    rtf_batch = sim_time / t_batch
    rtf_dlsim = dl_samples * DT / t_dlsim
    rtf_step = DT / t_step
    print(f"model: {plant.n_states} states, {plant.n_outputs} outputs, dt = {DT * 1e6:.0f} us; "
          f"batch vs dlsim max relative difference {err:.1e}")
    return [
        ("batch simulate", f"{samples} samples in {t_batch * 1e3:.1f} ms",
         f"{rtf_batch:,.0f}x real time",
         _verdict(rtf_batch >= BATCH_TARGET, f">= {BATCH_TARGET:.0f}x")),
        ("scipy dlsim (same model)", f"{dl_samples} samples in {t_dlsim * 1e3:.1f} ms",
         f"{rtf_dlsim:,.0f}x real time (batch is {rtf_batch / rtf_dlsim:.0f}x faster)", "-"),
        ("per-sample step", f"{t_step * 1e6:.2f} us per sample",
         f"{rtf_step:,.0f}x real time",
         _verdict(rtf_step >= STEP_TARGET, f">= {STEP_TARGET:.0f}x, <= 4 us")),
    ]


def _verdict(ok: bool, target: str) -> str:
    return f"{'PASS' if ok else 'FAIL'} ({target})"


# ======================================================================= part 2: lock-step


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _server_cmd(kind: str, executor: str) -> list[str]:
    ros_args = ["--ros-args", "--params-file", str(ROOT / "config" / "plant_sim.yaml"),
                "-p", "timing_mode:=lock_step", "-p", "realism.encoder_bits:=0"]
    if kind.startswith("plant_sim"):
        if executor == "events":  # the node's own main(): EventsExecutor (spin_events)
            return [sys.executable, "-m", "flexarm_ros.nodes.plant_sim", *ros_args]
        return [sys.executable, __file__, "--role", "plant_sim_single", *ros_args]
    topics = "3" if kind == "pong3" else "1"
    return [sys.executable, __file__, "--role", "pong", "--topics", topics, "--executor", executor]


def run_loop(kind: str, executor: str, steps: int, domain: int, workdir: Path) -> dict:
    """One lock-step run: server process (plant_sim or pong) + echo controller process."""
    env = _env(domain)
    log = (workdir / f"{kind}_{executor}.log").open("wb")
    server = subprocess.Popen(_server_cmd(kind, executor), cwd=ROOT, env=env,
                              stdout=log, stderr=subprocess.STDOUT)
    try:
        out = workdir / f"echo_{kind}_{executor}.npz"
        echo_args = [sys.executable, str(ECHO), "--steps", str(steps), "--out", str(out),
                     "--timeout", "60", "--executor", executor]
        if kind in ("pong", "plant_sim"):  # the controller reads joint_states only
            echo_args += ["--no-accel", "--no-clock"]
        proc = subprocess.run(echo_args, cwd=ROOT, env=env, capture_output=True, timeout=90)
        if proc.returncode != 0:
            raise RuntimeError(f"echo controller failed: {proc.stderr.decode()[-1500:]}")
        return json.loads(proc.stdout.decode().strip().splitlines()[-1])
    finally:
        if server.poll() is None:
            server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=5)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log.close()


def bench_loops(steps: int, repeats: int, executors: list[str]) -> list[Row]:
    """Lock-step rates of plant_sim and of the raw ping-pong, interleaved; medians of repeats."""
    domain = 101 + os.getpid() % 100  # 101..200: clear of test/conftest.py's 1..100
    rates: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        for _ in range(repeats):
            for executor in executors:
                for kind in KINDS:
                    summary = run_loop(kind, executor, steps, domain, Path(tmp))
                    rates.setdefault((kind, executor), []).append(summary["steps_per_s"])
                    print(f"  {kind:10s} {executor:6s}: {summary['steps_per_s']:7.0f} steps/s "
                          f"({summary['received']} samples, completed={summary['completed']})",
                          flush=True)
    rows = []
    for executor in executors:
        med = {kind: statistics.median(rates[(kind, executor)]) for kind in KINDS}

        def paired(num: str, den: str, ex: str = executor) -> float:
            """Median over the repeats of the ratio of two runs made back to back."""
            pairs = zip(rates[(num, ex)], rates[(den, ex)], strict=True)
            return statistics.median(a / b for a, b in pairs)

        name = {"single": "SingleThreadedExecutor", "events": "EventsExecutor"}[executor]
        r_sim, r_pong3, r_sim3 = paired("plant_sim", "pong"), paired("pong3", "pong"), paired(
            "plant_sim3", "pong")
        rows.append((f"ping-pong, {name}", "JointState each way",
                     f"{med['pong']:,.0f} steps/s", "-"))
        rows.append((f"plant_sim, {name}", f"{steps} steps, controller reads joint_states",
                     f"{med['plant_sim']:,.0f} steps/s ({r_sim:.0%})",
                     _verdict(r_sim >= LOOP_TARGET, f">= {LOOP_TARGET:.0%}")))
        rows.append((f"pong + accel + /clock, {name}", "controller reads all three",
                     f"{med['pong3']:,.0f} steps/s ({r_pong3:.0%})", "-"))
        rows.append((f"plant_sim, {name}", f"{steps} steps, controller reads all three",
                     f"{med['plant_sim3']:,.0f} steps/s ({r_sim3:.0%}; "
                     f"{paired('plant_sim3', 'pong3'):.0%} of pong3)",
                     _verdict(r_sim3 >= LOOP_TARGET, f">= {LOOP_TARGET:.0%}")))
    return rows


# ============================================================================ process roles


def role_pong(topics: int, executor_kind: str) -> None:
    """plant_sim's lock-step protocol without the simulation: same topics, types, QoS."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Imu, JointState

    from flexarm_ros.nodes._common import MOTOR_JOINT, sensor_qos, stamp_to_ns

    class Pong(Node):
        def __init__(self) -> None:
            super().__init__("pong")
            qos = sensor_qos(True)
            self.pub = self.create_publisher(JointState, "joint_states", qos)
            self.pub_accel = self.create_publisher(Imu, "accel", qos) if topics == 3 else None
            self.pub_clock = self.create_publisher(Clock, "/clock", 10) if topics == 3 else None
            self.create_subscription(
                JointState, "torque_cmd", self.on_cmd, qos_profile_sensor_data
            )
            self.msg = JointState()
            self.msg.name = [MOTOR_JOINT]
            self.imu = Imu()
            self.clock = Clock()
            self.k = 0
            self.started = False
            self.answered = False
            self.last = 0.0
            self.ready = 0.0
            self.create_timer(0.005, self.poll)

        def publish(self) -> None:
            sec, nsec = divmod(self.k * 200_000, 1_000_000_000)
            self.msg.header.stamp.sec, self.msg.header.stamp.nanosec = sec, nsec
            self.msg.position = [float(self.k)]
            self.msg.velocity = [0.0]
            self.msg.effort = [0.0]
            self.pub.publish(self.msg)  # same order as plant_sim: joint, accel, clock
            if self.pub_accel is not None:
                self.imu.header.stamp = self.msg.header.stamp
                self.pub_accel.publish(self.imu)
            if self.pub_clock is not None:
                self.clock.clock = self.msg.header.stamp
                self.pub_clock.publish(self.clock)
            self.last = time.monotonic()

        def on_cmd(self, msg: JointState) -> None:
            if stamp_to_ns(msg.header.stamp) != self.k * 200_000:
                return
            self.answered = True
            self.k += 1
            self.publish()

        def poll(self) -> None:  # same start-up as plant_sim (settle 0.1 s, re-send 0.5 s)
            now = time.monotonic()
            if not self.started:
                if self.count_publishers("torque_cmd") and self.count_subscribers("joint_states"):
                    self.ready = self.ready or now
                    if now - self.ready >= 0.1:
                        self.started = True
                        self.publish()
            elif not self.answered and now - self.last > 0.5:
                self.publish()

    if executor_kind == "events":  # spun exactly as plant_sim's main() does
        from rclpy.signals import SignalHandlerOptions

        from flexarm_ros.nodes._common import spin_events

        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    else:
        rclpy.init()
    node = Pong()
    try:
        if executor_kind == "events":
            spin_events(node)
        else:
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def role_plant_sim_single(argv: list[str]) -> None:
    """The unchanged PlantSimNode spun by ``rclpy.spin`` (SingleThreadedExecutor)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from flexarm_ros.nodes.plant_sim import PlantSimNode

    rclpy.init(args=argv)
    node = PlantSimNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


# ===================================================================================== main


def _table(rows: list[Row]) -> str:
    header = ("benchmark", "measured", "rate", "target")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(4)]
    line = "+-" + "-+-".join("-" * w for w in widths) + "-+"
    fmt = "| " + " | ".join(f"{{:{w}s}}" for w in widths) + " |"
    return "\n".join([line, fmt.format(*header), line, *(fmt.format(*r) for r in rows), line])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=("bench", "numbers", "pong", "plant_sim_single"),
                        default="bench")
    parser.add_argument("--topics", type=int, choices=(1, 3), default=1)
    parser.add_argument("--executor", choices=("single", "events"), default="single")
    parser.add_argument("--samples", type=int, default=250_000, help="batch samples (50 s)")
    parser.add_argument("--step-samples", type=int, default=50_000)
    parser.add_argument("--steps", type=int, default=3000, help="lock-step steps per run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--executors", default="single,events")
    parser.add_argument("--skip-ros", action="store_true")
    args, rest = parser.parse_known_args(argv)
    if args.role == "pong":
        role_pong(args.topics, args.executor)
        return 0
    if args.role == "plant_sim_single":
        role_plant_sim_single([sys.argv[0], *rest])
        return 0
    if args.role == "numbers":  # child run (e.g. with OPENBLAS_NUM_THREADS=1): JSON rows
        rows = bench_numbers(args.samples, args.step_samples, max(args.repeats, 2) + 1)
        print(json.dumps(rows))
        return 0
    print(f"bench_sim: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(default)')}")
    rows = bench_numbers(args.samples, args.step_samples, max(args.repeats, 2) + 1)
    if "OPENBLAS_NUM_THREADS" not in os.environ:
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        child = subprocess.run(
            [sys.executable, __file__, "--role", "numbers", "--samples", str(args.samples),
             "--step-samples", str(args.step_samples), "--repeats", str(args.repeats)],
            env=env, capture_output=True, text=True, timeout=600, check=True,
        )
        extra = json.loads(child.stdout.strip().splitlines()[-1])
        rows += [(f"{r[0]}, 1 BLAS thread", *r[1:]) for r in extra if r[0] != "per-sample step"]
    if not args.skip_ros:
        print("lock-step runs (table: medians over the repeats; % = median ratio to the "
              "ping-pong run made just before):")
        rows += bench_loops(args.steps, args.repeats, args.executors.split(","))
    print(_table(rows))
    failed = [r for r in rows if r[3].startswith("FAIL")]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
