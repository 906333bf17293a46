"""File formats and data exchange of flexarm_ros (no ROS imports).

Public API
----------
FrfData
    A measured FRF with variance and metadata (the FRF file's content).
FrfFlag
    Quality flags of an FRF line.
load_frf, save_frf
    Read (with validation) and write the FRF file (NPZ + JSON metadata).
FRF_FILE_FORMAT, FRF_FILE_VERSION
    Identifiers of the FRF file layout.
"""

from __future__ import annotations

from flexarm_ros.io.frf_file import (
    FRF_FILE_FORMAT,
    FRF_FILE_VERSION,
    FrfData,
    FrfFlag,
    load_frf,
    save_frf,
)

__all__ = [
    "FRF_FILE_FORMAT",
    "FRF_FILE_VERSION",
    "FrfData",
    "FrfFlag",
    "load_frf",
    "save_frf",
]
