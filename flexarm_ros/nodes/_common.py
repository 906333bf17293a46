"""Helpers shared by the flexarm_ros nodes: QoS profiles, parameter declaration, message packing.

This is the only place where arrays and messages are converted into each other.
"""

from __future__ import annotations

import math
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

__all__ = [
    "MOTOR_JOINT",
    "command_qos",
    "declare",
    "sensor_qos",
    "stamp_to_ns",
]

#: Joint name used in every JointState of the graph.
MOTOR_JOINT = "motor_joint"
#: Frame of the arm accelerometer (x radial outward, y tangential, z along the rotation axis).
ACCEL_FRAME = "arm_accelerometer"


def sensor_qos(reliable: bool) -> QoSProfile:
    """QoS of the sensor topics: sensor-data (best effort, keep last 5) or reliable keep-last 1000.

    Subscribers in this package use the best-effort profile, which connects to both. The reliable
    history is deep because a reliable keep-last writer overwrites samples that a stalled reader
    (recorder, estimator) has not acknowledged yet.
    """
    if not reliable:
        return qos_profile_sensor_data
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
    )


def command_qos() -> QoSProfile:
    """QoS of command topics (``torque_cmd``, setpoints): reliable, keep last 10."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
    )


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = False,
    low: float | None = None,
    high: float | None = None,
) -> Any:
    """Declare a parameter with a descriptor (unit in the description, optional range)."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if isinstance(default, bool):
        pass
    elif isinstance(default, int) and (low is not None or high is not None):
        desc.integer_range = [
            IntegerRange(
                from_value=int(low if low is not None else -(2**63)),
                to_value=int(high if high is not None else 2**63 - 1),
                step=1,
            )
        ]
    elif isinstance(default, float) and (low is not None or high is not None):
        desc.floating_point_range = [
            FloatingPointRange(
                from_value=float(low if low is not None else -math.inf),
                to_value=float(high if high is not None else math.inf),
                step=0.0,
            )
        ]
    return node.declare_parameter(name, default, desc).value


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
