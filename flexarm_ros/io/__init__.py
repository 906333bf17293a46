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
BagWriter
    Crash-safe rosbag2 writer (MCAP or sqlite3), also from NumPy arrays.
read_bag, BagData, TopicData, BagIssue
    Read a bag (any rosbag2 writer, or a bare .mcap) into NumPy arrays with a quality report.
recover
    Rebuild metadata.yaml (and finish the MCAP files) of a bag whose writer was killed.
make_qos, SENSOR_QOS, RELIABLE_QOS
    Offered QoS profiles recorded with a topic.
find_msgdef
    Message definition and type hash of a ROS 2 type (typestore or installed .msg files).
export_fmu
    FMI 2.0 co-simulation FMU (compiled C) of a linear plant (sec. 2.3.3).
"""

from __future__ import annotations

from flexarm_ros.io.bags import (
    RELIABLE_QOS,
    SENSOR_QOS,
    BagData,
    BagIssue,
    BagWriter,
    TopicData,
    find_msgdef,
    make_qos,
    read_bag,
    recover,
)
from flexarm_ros.io.fmu import export_fmu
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
    "RELIABLE_QOS",
    "SENSOR_QOS",
    "BagData",
    "BagIssue",
    "BagWriter",
    "FrfData",
    "FrfFlag",
    "TopicData",
    "export_fmu",
    "find_msgdef",
    "load_frf",
    "make_qos",
    "read_bag",
    "recover",
    "save_frf",
]
