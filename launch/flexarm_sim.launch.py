"""Launch the simulated flexible-arm graph on a real ROS 2 Jazzy install.

    ros2 launch flexarm_ros flexarm_sim.launch.py [timing_mode:=real_time] [sample_rate:=5000.0]
        [bag:=/tmp/flexarm_bag]

Starts plant_sim, velocity_controller, excitation, frf_estimator, tuner and recorder with the same
parameter files as ``flexarm demo`` (``share/flexarm_ros/config/<node>.yaml`` followed by the
per-node overrides of ``demo.yaml``); the controller's additive torque input is remapped onto the
excitation signal, as in the demo. Drive the experiments with the nodes' services
(``/excitation/start``, ``/frf_estimator/reset``, ``/tuner/tune``, ``/recorder/stop``) or run
the orchestration of ``flexarm demo`` against a graph started here.

One graph, one timing mode and one rate: ``timing_mode`` and ``sample_rate`` (default: the one of
``plant_sim.yaml``) are passed to every loop node (``flexarm_ros.io.loop_topics.LOOP_NODES``),
which derive the QoS of the loop topics from the timing mode, so no pair of them is unmatched.
The controller publishes ``~/state`` every sample, so that a bag recorded from this graph holds
the closed-loop tests for ``flexarm analyze``, and applies the excitation sample-synchronously in
lock-step only (in real time plant_sim publishes samples in bursts; as ``flexarm demo``). When plant_sim exits the whole launch is shut
down: without its plant the loop has nothing to control (the reason is logged).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from flexarm_ros.io.loop_topics import LOOP_NODES
from flexarm_ros.model.arm import read_ros_parameters

PACKAGE = "flexarm_ros"
PLANT = "plant_sim"
NODES = (PLANT, "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder")
REMAPPINGS = {"velocity_controller": [("torque_offset", "excitation/signal")]}
PLANT_EXIT_REASON = (f"{PLANT} exited: the loop has no plant any more, so the whole graph is "
                     "shut down")


def generate_launch_description() -> LaunchDescription:
    """Nodes of the simulated graph with their parameter files."""
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    overrides = os.path.join(config, "demo.yaml")
    rate = read_ros_parameters(os.path.join(config, f"{PLANT}.yaml"), PLANT)["sample_rate"]
    bag = LaunchConfiguration("bag")
    actions = [
        DeclareLaunchArgument("timing_mode", default_value="lock_step",
                              description="timing of the whole graph: lock_step or real_time"),
        DeclareLaunchArgument("sample_rate", default_value=str(float(rate)),
                              description="sample rate of the whole graph [Hz]"),
        DeclareLaunchArgument("bag", default_value="flexarm_bag",
                              description="output directory of the recorder's bag"),
    ]
    graph = {"timing_mode": LaunchConfiguration("timing_mode"),
             "sample_rate": ParameterValue(LaunchConfiguration("sample_rate"), value_type=float)}
    # in real time plant_sim publishes bursts of samples: the controller applies the latest
    # excitation value instead of waiting for the one stamped with each sample (as flexarm demo)
    synchronous = ParameterValue(PythonExpression(
        ["'", LaunchConfiguration("timing_mode"), "' == 'lock_step'"]), value_type=bool)
    extra = {"velocity_controller": {"state": {"publish_every": 1},
                                     "additive_input": {"synchronous": synchronous}},
             "recorder": {"output": bag}}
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
