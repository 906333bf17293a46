"""Test support for flexarm_ros: emulated hardware for tests without hardware (never used by nodes).

Public API
----------
EmulatedDrive
    A CiA 402 servo drive on a canopen network whose motor is the ROM simulator.
SyncRecord
    What the emulated drive did at one SYNC.
drive_transition, statusword_for
    The drive-side CiA 402 state machine and statusword coding.
DEFAULT_EDS
    The EDS file of the emulated drive (``config/cia402_drive.eds``).
"""

from __future__ import annotations

from flexarm_ros.testing.cia402_emulator import (
    DEFAULT_EDS,
    EmulatedDrive,
    SyncRecord,
    drive_transition,
    statusword_for,
)

__all__ = [
    "DEFAULT_EDS",
    "EmulatedDrive",
    "SyncRecord",
    "drive_transition",
    "statusword_for",
]
