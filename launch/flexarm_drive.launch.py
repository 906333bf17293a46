"""Launch the graph against a real servo drive (CiA 402 over CANopen) on a ROS 2 Jazzy install.

    ros2 launch flexarm_ros flexarm_drive.launch.py [sample_rate:=1000.0] [bag:=/tmp/flexarm_bag]

Same nodes as ``flexarm_sim.launch.py`` with ``drive_bridge`` (``config/drive_bridge.yaml``:
interface, channel, node id, EDS file, scaling) in place of ``plant_sim``, and
``config/drive.yaml`` (the settings that depend on the drive's rate) in place of ``demo.yaml``.

One graph, one rate: ``sample_rate`` (default: the SYNC rate of ``drive_bridge.yaml``) and
``timing_mode`` (``real_time``: a real drive expects SYNC at a fixed rate) are passed to every
loop node (``flexarm_ros.io.loop_topics.LOOP_NODES``), so the controller is discretised for the
drive's sample time, the excitation steps one index per SYNC, and the loop topics' QoS match.
The controller publishes ``~/state`` every sample (a recorded bag holds the closed-loop tests).
When drive_bridge exits the whole launch is shut down: without the drive the loop has nothing
to control (the reason is logged).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from flexarm_ros.io.loop_topics import LOOP_NODES
from flexarm_ros.model.arm import read_ros_parameters

PACKAGE = "flexarm_ros"
PLANT = "drive_bridge"
NODES = (PLANT, "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder")
REMAPPINGS = {"velocity_controller": [("torque_offset", "excitation/signal")]}
PLANT_EXIT_REASON = (f"{PLANT} exited: the loop has no drive any more, so the whole graph is "
                     "shut down")


def generate_launch_description() -> LaunchDescription:
    """Nodes of the hardware graph with their parameter files."""
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    overrides = os.path.join(config, "drive.yaml")
    plant = read_ros_parameters(os.path.join(config, f"{PLANT}.yaml"), PLANT)
    bag = LaunchConfiguration("bag")
    actions = [
        DeclareLaunchArgument("timing_mode", default_value=str(plant["timing_mode"]),
                              description="timing of the whole graph (real_time on hardware)"),
        DeclareLaunchArgument("sample_rate", default_value=str(float(plant["sample_rate"])),
                              description="SYNC / sample rate of the whole graph [Hz]"),
        DeclareLaunchArgument("bag", default_value="flexarm_bag",
                              description="output directory of the recorder's bag"),
    ]
    graph = {"timing_mode": LaunchConfiguration("timing_mode"),
             "sample_rate": ParameterValue(LaunchConfiguration("sample_rate"), value_type=float)}
    extra = {"recorder": {"output": bag}}
    nodes = {}
    for name in NODES:
        nodes[name] = Node(
            package=PACKAGE,
            executable=name,
            name=name,
            output="screen",
            parameters=[os.path.join(config, f"{name}.yaml"), overrides,
                        {**(graph if name in LOOP_NODES else {}), **extra.get(name, {})}],
            remappings=REMAPPINGS.get(name, []),
        )
    actions += list(nodes.values())
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=nodes[PLANT],
        on_exit=[LogInfo(msg=PLANT_EXIT_REASON), EmitEvent(event=Shutdown(reason=PLANT_EXIT_REASON))],
    )))
    return LaunchDescription(actions)
