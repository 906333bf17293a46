"""``flexarm demo``: the main job — start the ROM simulator node and show it publishing.

The demo runs the ``plant_sim`` node as a separate process on an isolated DDS domain (a domain
id of its own, localhost discovery only), drives it with a torque pulse train on ``torque_cmd``
and reports what the node publishes (rates, motor velocity, arm acceleration). The figures are
printed and written to ``DIR/summary.json``.
"""

from __future__ import annotations

import argparse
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

from flexarm_ros.cli.paths import default_config_path

__all__ = ["add_parser", "run"]


def add_parser(subparsers: Any) -> None:
    """Register ``flexarm demo``."""
    parser = subparsers.add_parser(
        "demo",
        help="run the simulated demo (today: the ROM simulator node, publishing)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to listen [s]")
    parser.add_argument("--config-dir", type=Path, default=None, help="config directory")
    parser.set_defaults(func=run)


def _isolated_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 200) % 102))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


def run(args: argparse.Namespace) -> int:
    """Start plant_sim, excite it, listen, print and save a summary; returns the exit code."""
    env = _isolated_env()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    config = (args.config_dir / "plant_sim.yaml") if args.config_dir else default_config_path(
        "plant_sim.yaml"
    )
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    print(f"[demo] DDS domain {env['ROS_DOMAIN_ID']} (localhost only); config {config}")
    log = (out / "plant_sim.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.nodes.plant_sim", "--ros-args", "--params-file", str(config)],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        return _listen(proc, args.seconds, out)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


def _listen(proc: subprocess.Popen[bytes], seconds: float, out: Path) -> int:
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, JointState

    from flexarm_ros.nodes._common import MOTOR_JOINT, command_qos

    rclpy.init()
    node = rclpy.create_node("flexarm_demo")
    joints: list[tuple[float, float, float, float]] = []
    accels: list[float] = []
    node.create_subscription(
        JointState,
        "joint_states",
        lambda m: joints.append(
            (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.position[0], m.velocity[0], m.effort[0])
        ),
        qos_profile_sensor_data,
    )
    node.create_subscription(
        Imu, "accel", lambda m: accels.append(m.linear_acceleration.y), qos_profile_sensor_data
    )
    pub = node.create_publisher(JointState, "torque_cmd", command_qos())
    cmd = JointState()
    cmd.name = [MOTOR_JOINT]
    try:
        deadline = time.monotonic() + 30.0
        while not joints and time.monotonic() < deadline and proc.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.1)
        if not joints:
            print("ERROR: plant_sim published nothing (see plant_sim.log).", file=sys.stderr)
            return 1
        print("[demo] plant_sim is publishing; driving a 0.5 N m torque pulse train...")
        start = time.monotonic()
        n0 = len(joints)
        next_print = start
        while time.monotonic() - start < seconds and proc.poll() is None:
            t = time.monotonic() - start
            cmd.effort = [0.5 if math.sin(2.0 * math.pi * 1.0 * t) >= 0.0 else -0.5]
            cmd.header.stamp = node.get_clock().now().to_msg()
            pub.publish(cmd)
            rclpy.spin_once(node, timeout_sec=0.002)
            if time.monotonic() >= next_print:
                _, pos, vel, eff = joints[-1]
                acc = accels[-1] if accels else float("nan")
                print(
                    f"[demo] t={t:5.2f} s  samples={len(joints) - n0:6d}  angle={pos:+.4f} rad  "
                    f"velocity={vel:+.4f} rad/s  torque={eff:+.2f} N m  accel={acc:+.3f} m/s^2"
                )
                next_print += 1.0
        elapsed = time.monotonic() - start
        received = len(joints) - n0
        stamps = [j[0] for j in joints[n0:]]
        summary = {
            "samples_received": received,
            "receive_rate_hz": received / elapsed if elapsed > 0 else 0.0,
            "simulated_seconds": (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0,
            "wall_seconds": elapsed,
            "accel_samples": len(accels),
            "max_abs_velocity": max(abs(j[2]) for j in joints),
            "max_abs_accel": max((abs(a) for a in accels), default=0.0),
        }
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(
        f"[demo] received {summary['samples_received']} joint_states "
        f"({summary['receive_rate_hz']:.0f} /s) and {summary['accel_samples']} accel samples; "
        f"peak velocity {summary['max_abs_velocity']:.3f} rad/s, "
        f"peak accel {summary['max_abs_accel']:.3f} m/s^2"
    )
    print(f"[demo] summary written to {out / 'summary.json'}")
    return 0
