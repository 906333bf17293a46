"""Simulation core: exact ZOH discretisation and stepping of plants (no ROS imports).

Public API
----------
DiscretePlant
    A plant discretised at a sample time, with a per-sample ``step`` and a batch ``simulate``.
zoh_discretise
    The exact ZOH matrices of a continuous plant.
"""

from __future__ import annotations

from flexarm_ros.sim.discrete import DiscretePlant, zoh_discretise

__all__ = ["DiscretePlant", "zoh_discretise"]
