"""Launch the graph against a real servo drive (CiA 402 over CANopen) on a ROS 2 Jazzy install.

    ros2 launch flexarm_ros flexarm_drive.launch.py [bag:=/tmp/flexarm_bag]

Same nodes as ``flexarm_sim.launch.py`` with ``drive_bridge`` (``config/drive_bridge.yaml``:
interface, channel, node id, EDS file, scaling) in place of ``plant_sim``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "flexarm_ros"
NODES = ("drive_bridge", "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder")
REMAPPINGS = {"velocity_controller": [("torque_offset", "excitation/signal")]}


def generate_launch_description() -> LaunchDescription:
    """Nodes of the hardware graph with their parameter files."""
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    bag = LaunchConfiguration("bag")
    actions = [
        DeclareLaunchArgument("bag", default_value="flexarm_bag",
                              description="output directory of the recorder's bag"),
    ]
    extra = {"recorder": {"output": bag}}
    for name in NODES:
        actions.append(
            Node(
                package=PACKAGE,
                executable=name,
                name=name,
                output="screen",
                parameters=[os.path.join(config, f"{name}.yaml"), extra.get(name, {})],
                remappings=REMAPPINGS.get(name, []),
            )
        )
    return LaunchDescription(actions)
