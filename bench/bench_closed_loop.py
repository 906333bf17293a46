"""Benchmark: lock-step closed-loop steps per second across processes, beside a raw ping-pong.

Run: ``.venv/bin/python bench/bench_closed_loop.py [--duration S] [--repeats R] [--no-state]``.

Closed loop: ``plant_sim`` (``timing_mode:=lock_step``, quantisation off) and
``velocity_controller`` (event-driven, ``timing_mode:=lock_step``, built-in step reference) as
two processes; every step is one round trip ``joint_states`` (+ ``accel``, ``/clock``) ->
controller -> ``torque_cmd`` (+ ``~/state`` unless ``--no-state``). The rate is read from
``plant_sim``'s ``~/status`` step counter (2 Hz) over a window of ``--duration`` seconds after
a warm-up, so this process adds no load to the loop itself.

Baseline, measured in the same run: a raw rclpy ping-pong between two processes of this script
with the loop's QoS and executor: ping = sensor_msgs/JointState published reliable keep-last 10
(``joint_states`` in lock-step) to a reliable subscriber (the controller's with
``timing_mode:=lock_step``), pong = JointState published reliable keep-last 10 (``command_qos()``) to
a best-effort subscriber (plant_sim's ``torque_cmd``), both processes spun by ``rclpy.spin`` (a
SingleThreadedExecutor, as both nodes' ``main``).
Ping-pong and closed loop alternate (A B A B) so that drifting machine load shows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexarm_ros.nodes._common import command_qos, sensor_qos

ROOT = Path(__file__).resolve().parents[1]
PERIOD_NS = 200_000


# ------------------------------------------------------------------------- ping-pong roles
def _pong() -> int:
    """Answer every ping with a pong carrying its stamp (the controller's part)."""
    rclpy.init()
    node = Node("bench_pong")
    msg = JointState()
    msg.name = ["motor_joint"]
    pub = node.create_publisher(JointState, "bench_pong", command_qos())

    def answer(ping: JointState) -> None:
        msg.header.stamp = ping.header.stamp
        msg.effort = [-ping.velocity[0]]
        pub.publish(msg)

    node.create_subscription(JointState, "bench_ping", answer, sensor_qos(reliable=True))
    with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
        rclpy.spin(node)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


class _Pinger:
    """Send ping k+1 on pong k (the simulator's part); print the statistics as JSON."""

    def __init__(self, duration: float) -> None:
        self.duration = duration
        self.node = Node("bench_ping")
        self.msg = JointState()
        self.msg.name = ["motor_joint"]
        self.pub = self.node.create_publisher(JointState, "bench_ping", sensor_qos(reliable=True))
        self.node.create_subscription(JointState, "bench_pong", self.on_pong,
                                      qos_profile_sensor_data)
        self.node.create_timer(0.05, self.kick)
        self.k = 0
        self.sent = 0.0
        self.start: float | None = None
        self.rtt: list[float] = []
        self.resent = 0

    def send(self) -> None:
        self.msg.header.stamp.sec, self.msg.header.stamp.nanosec = divmod(
            self.k * PERIOD_NS, 1_000_000_000
        )
        self.msg.velocity = [float(self.k)]
        self.sent = time.perf_counter()
        self.pub.publish(self.msg)

    def on_pong(self, pong: JointState) -> None:
        now = time.perf_counter()
        k = (pong.header.stamp.sec * 1_000_000_000 + pong.header.stamp.nanosec) // PERIOD_NS
        if k != self.k:
            return
        if self.start is None:
            self.start = now
        else:
            self.rtt.append(now - self.sent)
        if now - self.start >= self.duration:
            rclpy.try_shutdown()
            return
        self.k = k + 1
        self.send()

    def kick(self) -> None:
        """Start once connected; re-send a ping lost on the best-effort return path."""
        connected = self.pub.get_subscription_count() and self.node.count_publishers("bench_pong")
        if connected and time.perf_counter() - self.sent > 0.2:
            self.resent += self.start is not None
            self.send()

    def summary(self) -> dict[str, float]:
        rtt = sorted(self.rtt)
        if not rtt or self.start is None:
            return {"round_trips": 0, "rate": math.nan, "median_rtt_us": math.nan,
                    "p99_rtt_us": math.nan, "resent": self.resent}
        return {
            "round_trips": len(rtt),
            "rate": len(rtt) / (time.perf_counter() - self.start),
            "median_rtt_us": 1e6 * rtt[len(rtt) // 2],
            "p99_rtt_us": 1e6 * rtt[int(0.99 * (len(rtt) - 1))],
            "resent": self.resent,
        }


def _ping(duration: float) -> int:
    rclpy.init()
    pinger = _Pinger(duration)
    with contextlib.suppress(KeyboardInterrupt, ExternalShutdownException):
        rclpy.spin(pinger.node)
    print(json.dumps(pinger.summary()), flush=True)
    return 0


# ------------------------------------------------------------------------------ harness
def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 199)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def ping_pong(env: dict[str, str], duration: float) -> dict[str, Any]:
    """Round trips per second between two rclpy processes (see the module docstring)."""
    me = [sys.executable, str(Path(__file__).resolve())]
    pong = subprocess.Popen([*me, "--role", "pong"], env=env, cwd=ROOT)  # noqa: S603
    try:
        out = subprocess.run([*me, "--role", "ping", "--duration", str(duration)], env=env,  # noqa: S603
                             cwd=ROOT, capture_output=True, timeout=duration + 120, check=True)
    finally:
        _stop([pong])
    return json.loads(out.stdout.decode().strip().splitlines()[-1])


def closed_loop(env: dict[str, str], duration: float, *, state: bool) -> dict[str, Any]:
    """Lock-step steps per second of plant_sim + velocity_controller (module docstring)."""
    config = ROOT / "config"
    plant = subprocess.Popen(  # noqa: S603 - our interpreter and modules
        [sys.executable, "-m", "flexarm_ros.nodes.plant_sim", "--ros-args",
         "--params-file", str(config / "plant_sim.yaml"), "-p", "timing_mode:=lock_step",
         "-p", "realism.encoder_bits:=0"],
        env=env, cwd=ROOT, stderr=subprocess.DEVNULL)
    controller = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "flexarm_ros.nodes.velocity_controller", "--ros-args",
         "--params-file", str(config / "velocity_controller.yaml"),
         "-p", "timing_mode:=lock_step",
         "-p", "reference.profile:=step", "-p", "reference.amplitude:=10.0",
         "-p", f"state.publish_every:={1 if state else 0}"],
        env=env, cwd=ROOT, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_closed_loop", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    status: list[tuple[float, int, int]] = []

    def on_status(msg: String) -> None:
        data = json.loads(msg.data)
        status.append((time.perf_counter(), int(data["step"]), int(data["lock_step_timeouts"])))

    node.create_subscription(String, "/plant_sim/status", on_status, 10)
    try:
        deadline = time.monotonic() + 120.0
        # Warm-up: wait until the loop runs (steps advance) for 1 s.
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            if len(status) >= 3 and status[-1][1] > status[-3][1] + 100:
                break
        begin = status[-1]
        while time.monotonic() < deadline and status[-1][0] - begin[0] < duration:
            executor.spin_once(timeout_sec=0.1)
        end = status[-1]
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        _stop([controller, plant])
    wall = end[0] - begin[0]
    return {"steps": end[1] - begin[1], "wall": wall, "rate": (end[1] - begin[1]) / wall,
            "lock_step_timeouts": end[2] - begin[2]}


def main(argv: list[str] | None = None) -> int:
    """Print the measured rates; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="window per measurement [s]")
    parser.add_argument("--repeats", type=int, default=2, help="A B rounds")
    parser.add_argument("--no-state", action="store_true", help="controller ~/state off")
    parser.add_argument("--role", choices=("ping", "pong"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "pong":
        return _pong()
    if args.role == "ping":
        return _ping(args.duration)
    env = _env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    print(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")
    loops, pings = [], []
    for r in range(args.repeats):
        p = ping_pong(env, args.duration)
        pings.append(p["rate"])
        print(f"[{r}] ping-pong (JointState, loop QoS, rclpy.spin): "
              f"{p['rate']:8.0f} round trips/s, median RTT {p['median_rtt_us']:6.0f} us, "
              f"p99 {p['p99_rtt_us']:6.0f} us ({p['round_trips']} trips, {p['resent']} re-sent)")
        c = closed_loop(env, args.duration, state=not args.no_state)
        loops.append(c["rate"])
        print(f"[{r}] closed loop plant_sim + velocity_controller (lock-step): "
              f"{c['rate']:8.0f} steps/s ({c['steps']} steps in {c['wall']:.2f} s, "
              f"{c['lock_step_timeouts']} lock-step timeouts, "
              f"~/state {'off' if args.no_state else 'on'})")
    best_ping, best_loop = max(pings), max(loops)
    print(f"best: closed loop {best_loop:.0f} steps/s = {best_loop / best_ping:.2f} x ping-pong "
          f"{best_ping:.0f} round trips/s; real time needs 5000 steps/s "
          f"({best_loop / 5000:.2f} x real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
