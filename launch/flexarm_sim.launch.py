"""Launch the simulated flexible-arm graph on a real ROS 2 Jazzy install.

    ros2 launch flexarm_ros flexarm_sim.launch.py [timing_mode:=real_time] [bag:=/tmp/flexarm_bag]

Starts plant_sim, velocity_controller, excitation, frf_estimator, tuner and recorder with the same
parameter files as ``flexarm demo`` (``share/flexarm_ros/config/<node>.yaml`` followed by the
per-node overrides of ``demo.yaml``); the controller's additive torque input is remapped onto the
excitation signal, as in the demo. Drive the experiments with the nodes' services
(``/excitation/start``, ``/frf_estimator/reset``, ``/tuner/tune``, ``/recorder/stop``) or run
the orchestration of ``flexarm demo`` against a graph started here.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "flexarm_ros"
NODES = ("plant_sim", "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder")
REMAPPINGS = {"velocity_controller": [("torque_offset", "excitation/signal")]}


def generate_launch_description() -> LaunchDescription:
    """Nodes of the simulated graph with their parameter files."""
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    overrides = os.path.join(config, "demo.yaml")
    timing = LaunchConfiguration("timing_mode")
    bag = LaunchConfiguration("bag")
    actions = [
        DeclareLaunchArgument("timing_mode", default_value="lock_step",
                              description="plant_sim timing: lock_step or real_time"),
        DeclareLaunchArgument("bag", default_value="flexarm_bag",
                              description="output directory of the recorder's bag"),
    ]
    extra = {"plant_sim": {"timing_mode": timing}, "recorder": {"output": bag}}
    for name in NODES:
        actions.append(
            Node(
                package=PACKAGE,
                executable=name,
                name=name,
                output="screen",
                parameters=[os.path.join(config, f"{name}.yaml"), overrides, extra.get(name, {})],
                remappings=REMAPPINGS.get(name, []),
            )
        )
    return LaunchDescription(actions)
