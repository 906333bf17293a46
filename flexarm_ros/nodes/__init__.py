"""ROS 2 nodes of flexarm_ros: thin adapters between topics/parameters and the pure core.

One node per module; node name = executable name = module name (``ros2 run flexarm_ros <node>``).
"""
