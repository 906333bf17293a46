"""flexarm_ros: model-based design of a flexible-arm motion stage as a ROS 2 Jazzy package.

Implements the workflow of Goubej et al., "Employing Finite Element Analysis and Robust Control
Concepts in Mechatronic System Design - Flexible Manipulator Case Study", Appl. Sci. 2021, 11, 3689.

The core subpackages (:mod:`flexarm_ros.model`, :mod:`flexarm_ros.sim`, :mod:`flexarm_ros.control`,
:mod:`flexarm_ros.ident`, :mod:`flexarm_ros.io`) import no ROS packages; :mod:`flexarm_ros.nodes`
holds the thin rclpy adapters and :mod:`flexarm_ros.cli` the ``flexarm`` command.
SI units throughout (REP 103); angular frequencies in rad/s unless a name says Hz.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
