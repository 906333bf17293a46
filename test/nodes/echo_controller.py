"""Echo controller: the other side of a lock-step loop with ``plant_sim`` (tests and bench).

Run as a separate process::

    python test/nodes/echo_controller.py --steps 2000 --out /tmp/run.npz [--executor events]

It subscribes ``joint_states`` (sensor_msgs/JointState, ``qos_profile_sensor_data``; reliable
keep-last 10000 with ``--reliable``), ``accel`` (sensor_msgs/Imu, the same) and ``/clock``, and
answers every sample k < N on ``torque_cmd`` (sensor_msgs/JointState, reliable keep-last 10 =
``command_qos()``) with the sample's stamp and

    effort[k] = amplitude * prbs[k] - kp * velocity[k]        [N m]

(``prbs`` a seeded ±1 sequence, switching with probability 1/hold each sample). Steps listed in
``--nan-steps`` get effort NaN instead (to exercise the simulator's rejection). After sample N
has arrived (on ``joint_states``, ``accel`` and ``/clock``) it writes everything it received
and sent to an NPZ (arrays indexed by the sample number k = stamp / period; missing samples are
NaN) and exits 0; after ``--timeout`` seconds of wall time it writes what it has and exits 3.
Duplicate samples (``plant_sim`` re-sends sample 0 until the first command arrives) are
answered again.

The last line on stdout is a JSON summary: steps, wall time between sample 0 and sample N,
steps per second, counts of received messages.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.task import Future
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from flexarm_ros.nodes._common import MOTOR_JOINT, command_qos, stamp_to_ns


def prbs(steps: int, seed: int, hold: int) -> np.ndarray:
    """Seeded ±1 sequence that switches sign with probability 1/hold each sample."""
    rng = np.random.default_rng(seed)
    flips = rng.random(steps) < 1.0 / hold
    return np.where(np.cumsum(flips) % 2 == 0, 1.0, -1.0)


class EchoController(Node):
    """Answers each ``joint_states`` sample with a deterministic torque command."""

    def __init__(self, args: argparse.Namespace, done: Future) -> None:
        super().__init__("echo_controller")
        self.args = args
        self.done = done
        self.period_ns = round(1e9 / args.sample_rate)
        n = args.steps + 1
        self.excitation = args.amplitude * prbs(args.steps, args.seed, args.hold)
        self.nan_steps = set(args.nan_steps)
        self.position = np.full(n, math.nan)
        self.velocity = np.full(n, math.nan)
        self.effort = np.full(n, math.nan)
        self.accel = np.full(n, math.nan)
        self.command = np.full(n, math.nan)
        self.recv_time = np.full(n, math.nan)
        self.clock_ns: list[int] = []
        self.joint_msgs = 0
        self.accel_msgs = 0
        self.out_of_range = 0
        self._last_joint = False
        self._grace: object | None = None
        self._cmd = JointState()
        self._cmd.name = [MOTOR_JOINT]
        self.pub: Any = None  # start_answering(), once the subscriptions are matched
        # --reliable: a test that needs every sample (best effort may lose any of them)
        sensors = (QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
                   if args.reliable else qos_profile_sensor_data)
        self.create_subscription(JointState, "joint_states", self._on_joint, sensors)
        if not args.no_accel:
            self.create_subscription(Imu, "accel", self._on_accel, sensors)
        if not args.no_clock:
            self.create_subscription(Clock, "/clock", self._on_clock, QoSProfile(depth=100))

    def start_answering(self, executor: Any, timeout: float) -> None:
        """Create the ``torque_cmd`` publisher once every subscription has a matched publisher.

        plant_sim (lock-step) sends sample 0 when it sees a ``torque_cmd`` publisher and re-sends
        it only until the first answer: a reader that matches later never gets it.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not all(
                sub.get_publisher_count() > 0 for sub in self.subscriptions):
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 0.3  # (the writers' side of the match)
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        self.pub = self.create_publisher(JointState, "torque_cmd", command_qos())

    def _index(self, stamp: object) -> int | None:
        ns = stamp_to_ns(stamp)
        k, rest = divmod(ns, self.period_ns)
        if rest or not 0 <= k <= self.args.steps:
            self.out_of_range += 1
            return None
        return int(k)

    def _on_joint(self, msg: JointState) -> None:
        now = time.perf_counter()
        self.joint_msgs += 1
        k = self._index(msg.header.stamp)
        if k is None:
            return
        velocity = float(msg.velocity[0])
        self.position[k] = float(msg.position[0])
        self.velocity[k] = velocity
        self.effort[k] = float(msg.effort[0])
        self.recv_time[k] = now
        if k >= self.args.steps:
            self._last_joint = True
            self._maybe_done()
            if self._grace is None:  # accel N may be lost (best effort): do not wait forever
                self._grace = self.create_timer(0.5, self._finish)
            return
        if self.pub is None:
            return
        u = math.nan if k in self.nan_steps else self.excitation[k] - self.args.kp * velocity
        self.command[k] = u
        self._cmd.header.stamp = msg.header.stamp
        self._cmd.effort = [u]
        self.pub.publish(self._cmd)

    def _on_accel(self, msg: Imu) -> None:
        self.accel_msgs += 1
        k = self._index(msg.header.stamp)
        if k is not None:
            self.accel[k] = msg.linear_acceleration.y
            self._maybe_done()

    def _maybe_done(self) -> None:
        # Done when sample N has arrived on joint_states and (if subscribed) on accel and /clock.
        accel_ok = self.args.no_accel or math.isfinite(self.accel[self.args.steps])
        last_ns = self.args.steps * self.period_ns
        clock_ok = self.args.no_clock or (bool(self.clock_ns) and self.clock_ns[-1] >= last_ns)
        if self._last_joint and accel_ok and clock_ok:
            self._finish()

    def _finish(self) -> None:
        if not self.done.done():
            self.done.set_result(True)

    def _on_clock(self, msg: Clock) -> None:
        self.clock_ns.append(stamp_to_ns(msg.clock))
        self._maybe_done()

    def save(self, path: Path) -> dict[str, object]:
        """Write the record to ``path`` (NPZ) and return the summary."""
        received = np.flatnonzero(np.isfinite(self.recv_time))
        wall = steps_per_s = math.nan
        if received.size >= 2:
            first, last = received[0], received[-1]
            wall = float(self.recv_time[last] - self.recv_time[first])
            steps_per_s = float((last - first) / wall) if wall > 0 else math.nan
        summary = {
            "steps": int(self.args.steps),
            "received": int(received.size),
            "first": int(received[0]) if received.size else -1,
            "wall_time": wall,
            "steps_per_s": steps_per_s,
            "joint_msgs": self.joint_msgs,
            "accel_msgs": self.accel_msgs,
            "clock_msgs": len(self.clock_ns),
            "out_of_range": self.out_of_range,
            "completed": bool(self.done.done()),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            path,
            position=self.position,
            velocity=self.velocity,
            effort=self.effort,
            accel=self.accel,
            command=self.command,
            recv_time=self.recv_time,
            clock_ns=np.array(self.clock_ns, dtype=np.int64),
            period_ns=np.int64(self.period_ns),
            summary=np.array(json.dumps(summary)),
        )
        return summary


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000, help="commands to send (N)")
    parser.add_argument("--out", type=Path, required=True, help="NPZ record to write")
    parser.add_argument("--sample-rate", type=float, default=5000.0, help="plant_sim rate [Hz]")
    parser.add_argument("--amplitude", type=float, default=0.5, help="PRBS amplitude [N m]")
    parser.add_argument("--hold", type=int, default=20, help="PRBS mean hold [samples]")
    parser.add_argument("--kp", type=float, default=0.05, help="velocity feedback [N m s/rad]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--nan-steps", type=lambda s: [int(v) for v in s.split(",") if v],
                        default=[], help="comma-separated steps answered with NaN")
    parser.add_argument("--timeout", type=float, default=60.0, help="wall-time limit [s]")
    parser.add_argument("--executor", choices=("single", "events"), default="single")
    parser.add_argument("--no-accel", action="store_true", help="do not subscribe accel")
    parser.add_argument("--no-clock", action="store_true", help="do not subscribe /clock")
    parser.add_argument("--reliable", action="store_true",
                        help="subscribe joint_states and accel reliable (keep last 10000)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    rclpy.init()
    done = Future()
    node = EchoController(args, done)
    if args.executor == "events":
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        node.start_answering(executor, args.timeout)
        executor.spin_until_future_complete(done, timeout_sec=args.timeout)
    finally:
        summary = node.save(args.out)
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps(summary), flush=True)
    return 0 if summary["completed"] else 3


if __name__ == "__main__":
    sys.exit(main())
