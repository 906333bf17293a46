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

from typing import Any

__all__ = [
    "DEFAULT_EDS",
    "EmulatedDrive",
    "SyncRecord",
    "drive_transition",
    "statusword_for",
]


def __getattr__(name: str) -> Any:  # noqa: ANN401
    # Lazy: ``python -m flexarm_ros.testing.cia402_emulator`` imports this package first, and
    # an eager import of the module here would make runpy warn that it is already imported.
    if name in __all__:
        from flexarm_ros.testing import cia402_emulator  # noqa: PLC0415

        return getattr(cia402_emulator, name)
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)
