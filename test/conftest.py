"""Test-wide set-up: DDS isolation for every test run (unique ROS_DOMAIN_ID, localhost only)."""

from __future__ import annotations

import os
import random

# One domain per pytest run, chosen before any test imports rclpy; subprocesses inherit it.
if "FLEXARM_TEST_DOMAIN_FIXED" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MPLBACKEND", "Agg")
