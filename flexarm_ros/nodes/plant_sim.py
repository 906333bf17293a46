"""ROS 2 node ``plant_sim``: the simulated flexible arm (a drop-in for the drive).

Two backends (parameter ``model.kind``, read-only): ``rom`` (default) steps the ROM family of
``config/arm.yaml`` (:class:`flexarm_ros.sim.plant_simulator.PlantSimulator`); ``multibody`` steps
the independent Exudyn model of the bench arm (:class:`flexarm_ros.multibody.MultibodyBackend`)
read from ``model.bench_file`` (default: the installed ``flexarm_ros.multibody.BENCH_ARM_FILE``):
its drive and sensor realism come from that file (the ``realism.*`` parameters are the ROM's), its
``integrator.sample_time`` must equal 1/``sample_rate``, ``load_position`` is the dial position
(the payload sits at it plus the bench file's mounting offset from the nominal position of
``model.arm_file``). Topics, QoS, timing modes and counters are the same; the status says which
backend runs and, for ``multibody``, its state (``failed`` with the reason after a Newton failure:
the plant then applies zero torque and repeats its last finite reading). The multibody plant
computes ~400 samples/s here, so ``real_time`` at 5 kHz falls behind (counted as overruns);
use ``lock_step``.

Topics (all relative, SI units)
-------------------------------
``joint_states`` (sensor_msgs/JointState, published)
    ``motor_joint``: position [rad], velocity [rad/s], effort = torque applied over the previous
    sample [N m]; ``header.stamp`` = simulated time of the sample. QoS: sensor data (best effort,
    keep last 5) in real time, reliable keep-last 1000 in lock-step (``flexarm_ros.io.loop_topics``);
    start-up parameters ``qos_overrides./joint_states.publisher.depth`` (also ``.history``,
    ``.reliability``; the same for ``/accel``) override it.
``accel`` (sensor_msgs/Imu, published)
    ``linear_acceleration.y`` = tangential acceleration at the accelerometer [m/s^2] (frame
    ``arm_accelerometer``: x radial, y tangential, z along the axis); orientation and angular
    velocity unused (covariance[0] = -1). Same QoS and stamp as ``joint_states``.
``torque_cmd`` (sensor_msgs/JointState, subscribed)
    effort[0] = torque command [N m]; ``header.stamp`` = the sample it answers. Real time: best
    effort subscription (connects to reliable and best-effort publishers). Lock-step: reliable
    keep-last 10 (a best-effort publisher does not connect), so that a command lost in transport
    is repaired by DDS rather than replaced by the held command after ``lock_step.timeout``.
``/clock`` (rosgraph_msgs/Clock, published in lock-step mode)
    Simulated time, one message per sample (published right after the sample's ``joint_states``
    and ``accel``).
``~/status`` (std_msgs/String, published at 2 Hz): JSON with step, time, load position,
    counters (rejected commands, lock-step timeouts, stale commands, command timeouts) and the
    flag ``command_timed_out``.

Timing modes (parameter ``timing_mode``, read-only)
---------------------------------------------------
``real_time``: a wall-clock timer (1 ms) steps the model through every sample that is due at
``sample_rate``, with the latest command held (samples are published in bursts; simulated time
tracks wall time, ``real_time_overruns`` counts samples skipped when the process falls behind).
Command watchdog (real time, like a drive's): when no *valid* command (finite, within
``command_limit``) has arrived for ``command_timeout`` s of wall time since the last one (armed
by the first valid command; 0 = off), the held command becomes zero torque from the next sample
on, ``command_timed_out`` is set in ``~/status``, ``command_timeouts`` counted and a warning
logged; the next valid command clears it. A rejected command does not count as a command.
``lock_step``: once ``torque_cmd`` has a publisher and ``joint_states`` a subscriber, sample k is
published and step k+1 is computed only when the command stamped with sample k's time arrives
(the graph can list a subscriber before DDS delivers to it: sample 0 goes out 0.1 s after both
endpoints are seen and is re-sent every 0.5 s until a first command arrives, so a controller
should ignore a duplicate stamp);
after ``lock_step.timeout`` seconds of wall time the held command is applied instead and
``lock_step_timeouts`` is incremented.

Parameters: see :func:`PlantSimNode._declare_parameters`; ``load_position`` [m] and
``command_limit`` [N m] are live. A request is validated whole before anything changes (an
atomic request with one invalid value changes nothing) and applied after it was accepted.
"""

from __future__ import annotations

import json
import math
import time
from typing import TYPE_CHECKING, Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import FlexarmError
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import RomFamily, build_family
from flexarm_ros.model.plant import Plant, load_plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.nodes._common import (
    ACCEL_FRAME,
    MOTOR_JOINT,
    clock_qos,
    declare,
    loop_publisher,
    loop_subscription,
    run_node,
    stamp_to_ns,
    warn_same_name,
)
from flexarm_ros.sim.plant_simulator import GRAVITY, Measurement, PlantSimulator, Realism

if TYPE_CHECKING:
    from flexarm_ros.multibody.backend import MultibodyBackend

__all__ = ["PlantSimNode", "main"]


class PlantSimNode(Node):
    """Thin ROS adapter around :class:`flexarm_ros.sim.plant_simulator.PlantSimulator`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("plant_sim", **kwargs)
        self._declare_parameters()
        self.sim = self._build_simulator()
        self.lock_step = self.timing_mode == "lock_step"
        self._pub_joint = loop_publisher(self, JointState, "joint_states", self.timing_mode)
        self._pub_accel = loop_publisher(self, Imu, "accel", self.timing_mode)
        self._pub_status = self.create_publisher(String, "~/status", 10)
        self._pub_clock = (self.create_publisher(Clock, "/clock", clock_qos()) if self.lock_step
                           else None)
        loop_subscription(self, JointState, "torque_cmd", self._on_command, self.timing_mode)
        self.lock_step_timeouts = 0
        self.stale_commands = 0
        self.commands_received = 0
        self.overruns = 0
        self.command_timeouts = 0
        self.command_timeout = float(self._param("command_timeout"))
        self._command_timed_out = False
        self._last_command_wall: float | None = None  # wall time of the last valid command
        self._failure_logged = False
        self._t0 = 0.0
        self._started = False
        self._waiting_since = 0.0
        self._last_publish = 0.0
        self._answered = False
        self._ready_since: float | None = None
        self._current_stamp_ns = 0
        self._joint_msg = JointState()
        self._joint_msg.name = [MOTOR_JOINT]
        self._imu_msg = Imu()
        self._imu_msg.header.frame_id = ACCEL_FRAME
        self._imu_msg.orientation_covariance[0] = -1.0
        self._imu_msg.angular_velocity_covariance[0] = -1.0
        var = (self.sim.accel_noise_std if self.model_kind == "multibody"
               else self.sim.realism.accel_noise_std) ** 2
        self._imu_msg.linear_acceleration_covariance = [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var]
        self._clock_msg = Clock()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        period = 1.0 / self.sample_rate
        if self.lock_step:
            self._timer = self.create_timer(0.005, self._lock_step_poll)
        else:
            self._timer = self.create_timer(max(period, 1e-3), self._real_time_tick)
        self.create_timer(0.5, self._publish_status)
        warn_same_name(self)
        self.get_logger().info(
            f"plant_sim: {self.timing_mode} at {self.sample_rate:g} Hz, "
            f"{self.model_kind} backend, load position {self.sim.load_position!r} m"
        )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        self.sample_rate = declare(
            self, "sample_rate", 5000.0, "Sample rate of the simulated drive [Hz].",
            read_only=True, low=1.0, high=1e6,
        )
        self.timing_mode = declare(
            self, "timing_mode", "real_time",
            "real_time (wall-clock timer) or lock_step (advance on each command, /clock).",
            read_only=True,
        )
        if self.timing_mode not in ("real_time", "lock_step"):
            msg = f"Parameter 'timing_mode' must be 'real_time' or 'lock_step', got {self.timing_mode!r}."
            raise FlexarmError(msg)
        declare(self, "lock_step.timeout", 1.0,
                "Wall time to wait for the command of a sample in lock-step [s].", low=1e-4, high=3600.0)
        self.model_kind = declare(
            self, "model.kind", "rom",
            "Plant backend: rom (ROM family) or multibody (Exudyn bench arm of model.bench_file).",
            read_only=True,
        )
        if self.model_kind not in ("rom", "multibody"):
            msg = f"Parameter 'model.kind' must be 'rom' or 'multibody', got {self.model_kind!r}."
            raise FlexarmError(msg)
        declare(self, "model.bench_file", "",
                "Bench-arm file of the multibody backend; '' = the installed BENCH_ARM_FILE.",
                read_only=True)
        declare(self, "model.arm_file", "",
                "Arm parameter YAML (ROS parameter file with an 'arm' block); '' = installed config/arm.yaml.",
                read_only=True)
        declare(self, "model.plant_file", "",
                "NPZ plant file to simulate instead of the analytical ROM family ('' = family).",
                read_only=True)
        declare(self, "model.positions", [0.18, 0.185, 0.19, 0.195, 0.2],
                "Load-mass grid of the ROM family [m].", read_only=True)
        declare(self, "model.n_modes", 11, "Flexible modes kept by balanced selection.",
                read_only=True, low=0, high=200)
        declare(self, "model.damping", 0.015, "Modal damping ratio of the flexible modes.",
                read_only=True, low=0.0, high=1.0)
        declare(self, "model.cutoff", math.inf, "Modal truncation frequency [rad/s].", read_only=True)
        declare(self, "model.actuator_bandwidth", 2.0 * math.pi * 800.0,
                "Current-loop natural frequency [rad/s] (inf = ideal).", read_only=True)
        declare(self, "model.actuator_damping", 0.7, "Current-loop damping ratio.", read_only=True)
        declare(self, "load_position", 0.19, "Load-mass position along the arm [m] (live).")
        declare(self, "command_limit", 28.8,
                "Commands above this magnitude are rejected and the last good one held [N m].",
                low=0.0)
        declare(self, "command_timeout", 0.05,
                "Real time: no valid command for this long -> zero torque [s]; 0 = off "
                "(lock-step: lock_step.timeout).", read_only=True, low=0.0, high=3600.0)
        declare(self, "realism.encoder_bits", 20, "Encoder bits per revolution (0 = off).",
                read_only=True, low=0, high=40)
        declare(self, "realism.position_noise_std", 0.0, "Encoder noise [rad].", read_only=True, low=0.0)
        declare(self, "realism.velocity_noise_std", 0.0, "Velocity noise [rad/s].", read_only=True, low=0.0)
        declare(self, "realism.accel_noise_std", 0.0, "Accelerometer noise [m/s^2].", read_only=True, low=0.0)
        declare(self, "realism.accel_range", 50.0 * GRAVITY, "Accelerometer range [m/s^2] (inf = off).",
                read_only=True)
        declare(self, "realism.torque_limit", 14.4, "Drive peak torque [N m] (inf = off).", read_only=True)
        declare(self, "realism.coulomb_friction", 0.0, "Coulomb friction [N m].", read_only=True, low=0.0)
        declare(self, "realism.viscous_friction", 0.0, "Viscous friction [N m s/rad].", read_only=True, low=0.0)
        declare(self, "realism.seed", 0, "Noise seed.", read_only=True)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _build_simulator(self) -> PlantSimulator | MultibodyBackend:
        if self.model_kind == "multibody":  # the one place where the backend is chosen
            from flexarm_ros.multibody import BENCH_ARM_FILE, MultibodyBackend  # Exudyn if used

            arm = str(self._param("model.arm_file")) or str(default_config_path("arm.yaml"))
            bench = str(self._param("model.bench_file")) or str(
                default_config_path(BENCH_ARM_FILE))
            return MultibodyBackend.from_file(
                bench, sample_time=1.0 / self.sample_rate,
                load_position=float(self._param("load_position")),
                nominal_payload_position=load_arm_parameters(arm).payload_position,
                command_limit=float(self._param("command_limit")),
            )
        realism = Realism(
            encoder_bits=int(self._param("realism.encoder_bits")),
            position_noise_std=float(self._param("realism.position_noise_std")),
            velocity_noise_std=float(self._param("realism.velocity_noise_std")),
            accel_noise_std=float(self._param("realism.accel_noise_std")),
            accel_range=float(self._param("realism.accel_range")),
            torque_limit=float(self._param("realism.torque_limit")),
            coulomb_friction=float(self._param("realism.coulomb_friction")),
            viscous_friction=float(self._param("realism.viscous_friction")),
            seed=int(self._param("realism.seed")),
        )
        model: RomFamily | Plant
        plant_file = str(self._param("model.plant_file"))
        if plant_file:
            model = load_plant(plant_file)
            return PlantSimulator(
                model, 1.0 / self.sample_rate, realism=realism,
                command_limit=float(self._param("command_limit")),
            )
        arm_file = str(self._param("model.arm_file")) or str(default_config_path("arm.yaml"))
        params = load_arm_parameters(arm_file)
        model = build_family(
            params,
            tuple(float(p) for p in self._param("model.positions")),
            n_modes=int(self._param("model.n_modes")),
            cutoff=float(self._param("model.cutoff")),
            damping=float(self._param("model.damping")),
            actuator=ActuatorModel(
                bandwidth=float(self._param("model.actuator_bandwidth")),
                damping=float(self._param("model.actuator_damping")),
            ),
        )
        return PlantSimulator(
            model,
            1.0 / self.sample_rate,
            load_position=float(self._param("load_position")),
            realism=realism,
            command_limit=float(self._param("command_limit")),
        )

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate the whole request; nothing changes here (see _post_set_parameters)."""
        for p in params:
            if p.name == "load_position":
                try:
                    self.sim.check_load_position(float(p.value))
                except FlexarmError as err:
                    return SetParametersResult(successful=False, reason=str(err))
            elif p.name == "command_limit" and not float(p.value) > 0.0:
                return SetParametersResult(
                    successful=False, reason=f"command_limit must be > 0 N m, got {p.value!r}."
                )
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        """Apply an accepted request (all of it, between two samples)."""
        for p in params:
            if p.name == "load_position":
                self.sim.set_load_position(float(p.value))
                self.get_logger().info(f"load position set to {p.value!r} m")
            elif p.name == "command_limit":
                self.sim.command_limit = float(p.value)

    # -------------------------------------------------------------- stepping
    def _publish_sample(self) -> None:
        m: Measurement = self.sim.measure()
        ns = round(m.time * 1e9)
        self._current_stamp_ns = ns
        stamp = self._joint_msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
        self._joint_msg.position = [m.position]
        self._joint_msg.velocity = [m.velocity]
        self._joint_msg.effort = [m.effort]
        self._imu_msg.header.stamp = stamp
        self._imu_msg.linear_acceleration.y = m.acceleration
        self._clock_msg.clock.sec = stamp.sec
        self._clock_msg.clock.nanosec = stamp.nanosec
        # joint_states first: it is what a lock-step controller answers, so it can compute while
        # the accelerometer sample and /clock are still being published.
        self._pub_joint.publish(self._joint_msg)
        self._pub_accel.publish(self._imu_msg)
        if self._pub_clock is not None:
            self._pub_clock.publish(self._clock_msg)
        self._waiting_since = self._last_publish = time.monotonic()

    def _republish_sample(self) -> None:
        # The same messages again (no new measurement, so noise and state are untouched).
        self._pub_joint.publish(self._joint_msg)
        self._pub_accel.publish(self._imu_msg)
        if self._pub_clock is not None:
            self._pub_clock.publish(self._clock_msg)
        self._last_publish = time.monotonic()

    def _on_command(self, msg: JointState) -> None:
        if not msg.effort:
            self.sim.rejected_commands += 1
            return
        self.commands_received += 1
        if not self.lock_step:
            if self.sim.apply(float(msg.effort[0])):
                self._last_command_wall = time.monotonic()
                if self._command_timed_out:
                    self._command_timed_out = False
                    self.get_logger().info("valid torque commands again: command timeout cleared")
            return
        if not self._started or stamp_to_ns(msg.header.stamp) != self._current_stamp_ns:
            self.stale_commands += 1
            return
        self._answered = True
        self.sim.apply(float(msg.effort[0]))
        self.sim.advance()
        self._publish_sample()

    def _lock_step_poll(self) -> None:
        now = time.monotonic()
        if not self._started:
            if self.count_publishers("torque_cmd") > 0 and self.count_subscribers("joint_states") > 0:
                # Start-up race: the graph lists a subscriber before DDS delivers data to it.
                # Give the match 0.1 s before sample 0 goes out.
                if self._ready_since is None:
                    self._ready_since = now
                elif now - self._ready_since >= 0.1:
                    self._started = True
                    self._publish_sample()
            else:
                self._ready_since = None
            return
        if not self._answered and now - self._last_publish > 0.5:
            # ... and if sample 0 was lost all the same, send it again every 0.5 s until a
            # first command answers.
            self._republish_sample()
        timeout = float(self._param("lock_step.timeout"))
        if time.monotonic() - self._waiting_since > timeout:
            self.lock_step_timeouts += 1
            self.sim.advance()
            self._publish_sample()

    def _real_time_tick(self) -> None:
        # Catch up with the wall clock: a Python timer cannot fire at 5 kHz, so every tick
        # publishes all samples that are due (at most 100, then it drops behind and says so).
        now = time.monotonic()
        if not self._started:
            self._started = True
            self._t0 = now
            self._publish_sample()
            return
        self._check_command_timeout(now)
        due = int((now - self._t0) * self.sample_rate) - self.sim.step_index
        if due > 100:
            self.overruns += due - 100
            self._t0 += (due - 100) / self.sample_rate
            due = 100
        for _ in range(max(due, 0)):
            self.sim.advance()
            self._publish_sample()

    def _check_command_timeout(self, now: float) -> None:
        """Real time: zero torque once no valid command came for ``command_timeout`` s."""
        last = self._last_command_wall
        if self._command_timed_out or last is None or self.command_timeout <= 0.0:
            return
        silent = now - last
        if silent < self.command_timeout:
            return
        self._command_timed_out = True
        self.command_timeouts += 1
        self.sim.stop_torque()
        self.get_logger().warning(
            f"no valid torque command for {silent:.3f} s (command_timeout "
            f"{self.command_timeout:g} s): zero torque applied",
            throttle_duration_sec=1.0,
        )

    def _publish_status(self) -> None:
        sources = self.count_publishers("torque_cmd")
        if sources > 1:  # two controllers: their commands mix
            self.get_logger().warning(
                f"{sources} publishers on torque_cmd: commands of a second source mix into "
                "the loop", throttle_duration_sec=5.0,
            )
        status = {
            "torque_cmd_publishers": sources,
            "step": self.sim.step_index,
            "time": self.sim.time,
            "load_position": self.sim.load_position,
            "rejected_commands": self.sim.rejected_commands,
            "lock_step_timeouts": self.lock_step_timeouts,
            "stale_commands": self.stale_commands,
            "commands_received": self.commands_received,
            "real_time_overruns": self.overruns,
            "command_timeouts": self.command_timeouts,
            "command_timed_out": self._command_timed_out,
            "backend": self.model_kind,
        }
        if self.model_kind == "multibody":
            status.update(self.sim.status())
            if self.sim.failed and not self._failure_logged:
                self._failure_logged = True
                self.get_logger().error(f"multibody plant stopped: {status['reason']}")
        self._pub_status.publish(String(data=json.dumps(status)))


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros plant_sim``."""
    run_node(PlantSimNode, "plant_sim", args)


if __name__ == "__main__":
    main()
