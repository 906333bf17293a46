"""Test helper process: a full-rate reliable subscriber of the loop topics (as a recorder is).

``python test/nodes/loop_listener.py NAME`` subscribes ``joint_states``, ``accel``, ``torque_cmd``
and every topic given after NAME (reliable, keep last 1000, the QoS ``ros2 bag record`` takes
from a reliable publisher) and counts the messages; it prints the counts when it ends (SIGINT).
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState


def main() -> None:
    """Subscribe the loop topics until SIGINT."""
    name, extra = sys.argv[1], sys.argv[2:]
    rclpy.init()
    node = rclpy.create_node(name)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    counts: dict[str, int] = {}

    def counter(topic: str):  # noqa: ANN202 - a closure per topic
        counts[topic] = 0

        def on_message(_msg: object) -> None:
            counts[topic] += 1

        return on_message

    topics = [("joint_states", JointState), ("accel", Imu), ("torque_cmd", JointState)]
    topics += [(t, JointState) for t in extra]
    for topic, msg_type in topics:
        node.create_subscription(msg_type, topic, counter(topic), qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(counts, flush=True)


if __name__ == "__main__":
    main()
