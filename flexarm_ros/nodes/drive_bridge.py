"""ROS 2 node ``drive_bridge``: a CiA 402 servo drive over CANopen, a drop-in for ``plant_sim``.

A thin adapter around :class:`flexarm_ros.io.cia402.DriveBridge` (state machine, PDOs, SYNC,
scaling, limits and watchdogs live there).

Topics (all relative, SI units, same layout, frames and QoS as ``plant_sim``)
-----------------------------------------------------------------------------
``joint_states`` (sensor_msgs/JointState, published)
    ``motor_joint``: position [rad] (0x6064), velocity [rad/s] (0x606C), effort [N m] (0x6077,
    the torque the drive applied); one message per SYNC, published when the cycle's TPDOs
    arrived. ``header.stamp``: on the sample grid, ``(k0 + cycle) / sample_rate``
    (:class:`flexarm_ros.io.loop_topics.SyncGrid`: ``k0`` = the grid index of the first SYNC's
    ROS time in real time, 0 in lock-step, with ``/clock``).
``accel`` (sensor_msgs/Imu, published when ``accel.object`` is set)
    ``linear_acceleration.y`` [m/s^2], frame ``arm_accelerometer``, covariance[0] = -1 of the
    unused blocks.
``torque_cmd`` (sensor_msgs/JointState, subscribed, CST mode)
    effort[0] = torque command [N m], stamped with the sample it answers. Best effort in real
    time, reliable keep-last 10 in lock-step (``flexarm_ros.io.loop_topics.loop_qos``, as
    ``plant_sim``; also ``velocity_cmd``).
``velocity_cmd`` (sensor_msgs/JointState, subscribed, CSV mode)
    velocity[0] = velocity command [rad/s] for the drive's own PI loop.
``~/status`` (std_msgs/String, 2 Hz): JSON of drive state and counters.
``~/faults`` (std_msgs/String, reliable, transient local): one JSON message per fault (EMCY,
    drive fault, command watchdog, feedback lost).
``/clock`` (rosgraph_msgs/Clock, lock-step only).

Services: ``~/enable`` and ``~/disable`` (std_srvs/Trigger): request Operation Enabled (with fault
reset; needed again after a fault or watchdog stop) or a clean disable.

Timing (``timing_mode``): ``real_time`` — a thread sends RPDO + SYNC at ``sample_rate``;
``lock_step`` — for an emulated drive (``flexarm_ros.testing.cia402_emulator``): once the drive is
enabled and ``joint_states`` / the command topic are connected, SYNC ``k+1`` is sent only when the
command stamped with sample ``k`` arrived (or after ``lock_step.timeout``), as ``plant_sim`` does.
A real drive expects SYNC at a fixed rate: use ``real_time`` on hardware.

CSV: ``gains.p`` [N m s/rad] and ``gains.i`` [N m/rad] are the drive's velocity-loop gains,
written through ``gains.p_object`` / ``gains.i_object`` with ``gains.*_scale`` drive units per SI
unit (live, both written by one ``set_parameters_atomically``). NaN = read from the drive.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import FlexarmError
from flexarm_ros.io.cia402 import (
    BridgeConfig,
    DriveBridge,
    DriveMode,
    DriveScaling,
    FaultReport,
    GainMap,
    Limits,
    Sample,
    WatchdogConfig,
    parse_object_address,
)
from flexarm_ros.io.loop_topics import SyncGrid, TimingMode
from flexarm_ros.nodes._common import (
    ACCEL_FRAME,
    MOTOR_JOINT,
    clock_qos,
    declare,
    loop_publisher,
    loop_subscription,
    run_node,
    stamp_to_ns,
)

__all__ = ["DriveBridgeNode", "main"]


class DriveBridgeNode(Node):
    """Thin ROS adapter around :class:`flexarm_ros.io.cia402.DriveBridge`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("drive_bridge", **kwargs)
        self._declare_parameters()
        self.mode = DriveMode.parse(self._param("mode"))
        self.lock_step = self._param("timing_mode") == "lock_step"
        self.sample_rate = float(self._param("sample_rate"))
        timing = self._param("timing_mode")
        self._grid = SyncGrid(self.sample_rate, TimingMode.parse(timing))
        self._pub_joint = loop_publisher(self, JointState, "joint_states", timing)
        self._has_accel = bool(str(self._param("accel.object")).strip())
        self._pub_accel = loop_publisher(self, Imu, "accel", timing) if self._has_accel else None
        self._pub_status = self.create_publisher(String, "~/status", 10)
        faults_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._pub_faults = self.create_publisher(String, "~/faults", faults_qos)
        self._pub_clock = (self.create_publisher(Clock, "/clock", clock_qos()) if self.lock_step
                           else None)
        self._command_topic = "torque_cmd" if self.mode is DriveMode.CST else "velocity_cmd"
        loop_subscription(self, JointState, self._command_topic, self._on_command, timing)
        self.lock_step_timeouts = 0
        self.stale_commands = 0
        self._started = False
        self._waiting_since = 0.0
        self._current_stamp_ns = -1
        self._joint_msg = JointState()
        self._joint_msg.name = [MOTOR_JOINT]
        self._imu_msg = Imu()
        self._imu_msg.header.frame_id = ACCEL_FRAME
        self._imu_msg.orientation_covariance[0] = -1.0
        self._imu_msg.angular_velocity_covariance[0] = -1.0
        self._clock_msg = Clock()
        self.bridge = DriveBridge(
            self._bridge_config(),
            on_sample=self._on_sample,
            on_fault=self._on_fault,
            clock=lambda: self.get_clock().now().nanoseconds,
        )
        self.bridge.open()
        if self.mode is DriveMode.CSV and self.bridge.gains is not None:
            kp, ki = self.bridge.gains
            self._setting_gains = True
            self.set_parameters([Parameter("gains.p", value=kp), Parameter("gains.i", value=ki)])
        self._setting_gains = False
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self.create_service(Trigger, "~/enable", self._srv_enable)
        self.create_service(Trigger, "~/disable", self._srv_disable)
        if bool(self._param("auto_enable")):
            self.bridge.request_enable()
        if self.lock_step:
            self.create_timer(0.005, self._lock_step_poll)
        else:
            self.bridge.start()
        self.create_timer(0.5, self._publish_status)
        self.get_logger().info(
            f"drive_bridge: node {self.bridge.config.node_id} on {self._param('can.interface')}:"
            f"{self._param('can.channel')}, {self.mode.name} at {self.sample_rate:g} Hz, "
            f"{self._param('timing_mode')}"
        )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        ro = {"read_only": True}
        declare(self, "can.interface", "socketcan", "python-can interface (socketcan, virtual, udp_multicast).", **ro)
        declare(self, "can.channel", "can0", "python-can channel (can0, a multicast group, ...).", **ro)
        declare(self, "can.bitrate", 0, "Bus bit rate [bit/s] (0 = as configured by the OS).", low=0, **ro)
        declare(self, "can.port", 0, "UDP port of the udp_multicast interface (0 = its default).", low=0, high=65535, **ro)
        declare(self, "node_id", 1, "CANopen node id of the drive.", low=1, high=127, **ro)
        declare(self, "eds_file", "", "EDS file of the drive ('' = installed config/cia402_drive.eds).", **ro)
        declare(self, "mode", "cst", "cst (torque_cmd) or csv (velocity_cmd, drive's velocity loop).", **ro)
        declare(self, "sample_rate", 1000.0, "SYNC / loop rate [Hz].", low=1.0, high=1e5, **ro)
        declare(self, "timing_mode", "real_time", "real_time or lock_step (emulated drive only).", **ro)
        declare(self, "lock_step.timeout", 1.0, "Wall time to wait for a sample's command in lock-step [s].",
                low=1e-4, high=3600.0)
        declare(self, "auto_enable", True, "Request Operation Enabled (with fault reset) at start-up.", **ro)
        declare(self, "scaling.counts_per_rev", float(2**20), "Encoder counts of 0x6064 per revolution.", low=1.0, **ro)
        declare(self, "scaling.velocity_unit", 2.0 * math.pi / 2**20,
                "Velocity of one unit of 0x606C/0x60FF [rad/s].", low=0.0, **ro)
        declare(self, "scaling.rated_torque", 0.0,
                "Rated torque = 1000 per mille of 0x6071/0x6077 [N m] (0 = read 0x6076).", low=0.0, **ro)
        declare(self, "scaling.accel_unit", 1e-3, "Acceleration of one accelerometer unit [m/s^2].", low=0.0, **ro)
        declare(self, "accel.object", "", "Accelerometer object mapped into TPDO2, e.g. '0x2100:00' ('' = none).", **ro)
        declare(self, "command_limit", 28.8, "Torque commands above this magnitude are rejected [N m] (live).",
                low=0.0)
        declare(self, "limits.torque", 14.4, "Sent torque is clamped to this magnitude [N m].", low=0.0, **ro)
        declare(self, "limits.velocity", 300.0,
                "CSV command clamp; CST cuts accelerating torque above it [rad/s].", low=0.0, **ro)
        declare(self, "watchdog.command_timeout", 0.05, "No command for this long → zero torque [s].", low=0.0, **ro)
        declare(self, "watchdog.quick_stop_delay", 0.1, "Then, after this long → quick stop [s].", low=0.0, **ro)
        declare(self, "watchdog.feedback_timeout", 0.05, "No TPDO this long after a SYNC → stop [s].", low=0.0, **ro)
        declare(self, "gains.p", math.nan, "Drive velocity-loop P gain [N m s/rad] (CSV; NaN = drive's).")
        declare(self, "gains.i", math.nan, "Drive velocity-loop I gain [N m/rad] (CSV; NaN = drive's).")
        declare(self, "gains.p_object", "0x2000:01", "Drive object of the P gain (index:subindex).", **ro)
        declare(self, "gains.i_object", "0x2000:02", "Drive object of the I gain (index:subindex).", **ro)
        declare(self, "gains.p_scale", 1e4, "Drive units of the P object per N m s/rad.", low=0.0, **ro)
        declare(self, "gains.i_scale", 1e3, "Drive units of the I object per N m/rad.", low=0.0, **ro)

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _bridge_config(self) -> BridgeConfig:
        p = self._param
        timing = p("timing_mode")
        if timing not in ("real_time", "lock_step"):
            msg = f"Parameter 'timing_mode' must be 'real_time' or 'lock_step', got {timing!r}."
            raise FlexarmError(msg)
        rated = float(p("scaling.rated_torque"))
        scaling = DriveScaling(
            counts_per_rev=float(p("scaling.counts_per_rev")),
            velocity_unit=float(p("scaling.velocity_unit")),
            rated_torque=rated if rated > 0.0 else 1.0,
            accel_unit=float(p("scaling.accel_unit")),
        )
        accel = str(p("accel.object")).strip()
        gains = (float(p("gains.p")), float(p("gains.i")))
        options: dict[str, Any] = {"port": int(p("can.port"))} if int(p("can.port")) else {}
        return BridgeConfig(
            eds_file=str(p("eds_file")) or str(default_config_path("cia402_drive.eds")),
            interface=str(p("can.interface")),
            channel=str(p("can.channel")),
            bitrate=int(p("can.bitrate")),
            bus_options=options,
            node_id=int(p("node_id")),
            mode=self.mode,
            sample_rate=float(p("sample_rate")),
            scaling=scaling,
            read_rated_torque=rated <= 0.0,
            limits=Limits(
                command_limit=float(p("command_limit")),
                torque=float(p("limits.torque")),
                velocity=float(p("limits.velocity")),
            ),
            watchdog=WatchdogConfig(
                command_timeout=float(p("watchdog.command_timeout")),
                quick_stop_delay=float(p("watchdog.quick_stop_delay")),
                feedback_timeout=float(p("watchdog.feedback_timeout")),
            ),
            accel_object=parse_object_address(accel) if accel else None,
            gain_map=GainMap(
                p_object=parse_object_address(str(p("gains.p_object"))),
                i_object=parse_object_address(str(p("gains.i_object"))),
                p_scale=float(p("gains.p_scale")),
                i_scale=float(p("gains.i_scale")),
            ),
            gains=None if any(math.isnan(g) for g in gains) else gains,
        )

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Validate the whole request; the drive's gains are written last (the one step that can
        fail at the drive, both gains or neither), the command limit in _post_set_parameters."""
        if self._setting_gains:
            return SetParametersResult(successful=True)
        names = {p.name: p.value for p in params}
        if "command_limit" in names and not float(names["command_limit"]) > 0.0:
            return SetParametersResult(successful=False, reason=f"command_limit must be > 0 N m, got {names['command_limit']!r}.")
        if "gains.p" in names or "gains.i" in names:
            if self.mode is not DriveMode.CSV:
                return SetParametersResult(successful=False, reason="The drive's velocity-loop gains apply in CSV mode only.")
            kp = float(names.get("gains.p", self._param("gains.p")))
            ki = float(names.get("gains.i", self._param("gains.i")))
            try:
                self.bridge.set_gains(kp, ki)
            except FlexarmError as err:
                return SetParametersResult(successful=False, reason=str(err))
            self.get_logger().info(f"drive velocity-loop gains set to kp={kp!r}, ki={ki!r}")
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, params: list[Parameter]) -> None:
        """Apply an accepted request's command limit (after the whole request was validated)."""
        for p in params:
            if p.name == "command_limit":
                self.bridge.set_command_limit(float(p.value))

    # ---------------------------------------------------------------- sensors
    def _on_sample(self, sample: Sample) -> None:
        if self.lock_step and not self._started:
            return
        ns = self._grid.stamp_ns(sample.cycle, sample.sync_time_ns)
        if ns is None:
            return  # a second answer within one cycle (counted: status repeated_cycles)
        stamp = self._joint_msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)
        if self._pub_clock is not None:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = stamp.sec, stamp.nanosec
            self._pub_clock.publish(self._clock_msg)
        self._joint_msg.position = [sample.position]
        self._joint_msg.velocity = [sample.velocity]
        self._joint_msg.effort = [sample.effort]
        self._current_stamp_ns = ns
        self._waiting_since = time.monotonic()
        try:
            self._pub_joint.publish(self._joint_msg)
            if self._pub_accel is not None:
                self._imu_msg.header.stamp = stamp
                self._imu_msg.linear_acceleration.y = sample.acceleration
                self._pub_accel.publish(self._imu_msg)
        except Exception:  # noqa: BLE001 - the context may be shutting down (receive thread)
            return

    def _on_fault(self, report: FaultReport) -> None:
        if report.source == "emcy" and report.code == 0:
            self.get_logger().info(f"drive error reset: {report.to_dict()}")
        else:
            self.get_logger().error(f"drive fault: {report.to_dict()}")
        try:
            self._pub_faults.publish(String(data=json.dumps(report.to_dict())))
        except Exception:  # noqa: BLE001 - shutting down
            return

    # --------------------------------------------------------------- commands
    def _on_command(self, msg: JointState) -> None:
        values = msg.effort if self.mode is DriveMode.CST else msg.velocity
        if not values:
            self.bridge.rejected_commands += 1
            return
        if self.lock_step and self._started and stamp_to_ns(msg.header.stamp) != self._current_stamp_ns:
            self.stale_commands += 1
            return
        self.bridge.command(float(values[0]))
        if self.lock_step and self._started:
            self._current_stamp_ns = -1  # one cycle per sample
            self.bridge.cycle()

    def _lock_step_poll(self) -> None:
        if not self._started:
            # bring the drive up at the poll rate, then start the lock-step once connected
            if (
                self.bridge.enabled
                and self.count_publishers(self._command_topic) > 0
                and self.count_subscribers("joint_states") > 0
            ):
                self._started = True
            self.bridge.cycle()
            return
        if time.monotonic() - self._waiting_since > float(self._param("lock_step.timeout")):
            self.lock_step_timeouts += 1
            self._waiting_since = time.monotonic()
            self.bridge.cycle()
        self.bridge.poll()

    # --------------------------------------------------------------- services
    def _srv_enable(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.bridge.request_enable()
        response.success = True
        response.message = f"enable requested (drive state {self.bridge.state.value.lower()})"
        return response

    def _srv_disable(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.bridge.request_disable()
        response.success = True
        response.message = f"disable requested (drive state {self.bridge.state.value.lower()})"
        return response

    def _publish_status(self) -> None:
        self.bridge.poll()
        status = self.bridge.status()
        status.update(
            {
                "timing_mode": "lock_step" if self.lock_step else "real_time",
                "lock_step_timeouts": self.lock_step_timeouts,
                "stale_commands": self.stale_commands,
                "repeated_cycles": self._grid.repeated,
                "started": self._started or not self.lock_step,
            }
        )
        self._pub_status.publish(String(data=json.dumps(status)))

    def destroy_node(self) -> None:
        """Disable the drive cleanly and disconnect, then destroy the node."""
        bridge = getattr(self, "bridge", None)
        if bridge is not None:
            state = bridge.close()
            self.get_logger().info(f"drive disabled: {state.value.lower()}")
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros drive_bridge``."""
    run_node(DriveBridgeNode, "drive_bridge", args)


if __name__ == "__main__":
    main()
