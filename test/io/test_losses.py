"""Tests of the stamp-based loss detector (flexarm_ros.io.losses)."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from flexarm_ros.io import cdr
from flexarm_ros.io.losses import StampLossDetector, stamp_ns

T = 200_000  # 5 kHz [ns]


def _feed(stamps) -> StampLossDetector:
    det = StampLossDetector()
    for s in stamps:
        det.add(int(s))
    return det


def test_gap_free_grid_has_no_losses():
    det = _feed(10**9 + T * np.arange(5000))
    assert (det.received, det.missing, det.gaps, det.period_ns) == (5000, 0, 0, T)


def test_gaps_are_counted_in_messages():
    k = np.delete(np.arange(1000), [10, 11, 12, 500, 777])  # 3 + 1 + 1 lost, in 3 gaps
    det = _feed(10**9 + T * k)
    assert (det.missing, det.gaps) == (5, 3)
    assert det.first_gap_ns == 10**9 + 9 * T


def test_jittered_real_time_stamps_round_to_the_grid():
    rng = np.random.default_rng(3)
    k = np.delete(np.arange(2000), np.arange(100, 104))  # 4 lost in one gap
    stamps = 10**9 + T * k + rng.integers(-20_000, 20_000, k.size)  # ±10 % jitter
    det = _feed(np.sort(stamps))
    assert (det.missing, det.gaps) == (4, 1)


def test_a_first_gap_before_the_period_is_known_is_recounted():
    # the very first step is a gap of 3 periods: learned period 3T, then T -> recounted
    stamps = 10**9 + T * np.array([0, 3, 4, 5, 6, 7, 8, 9])
    det = _feed(stamps)
    assert (det.period_ns, det.missing, det.gaps) == (T, 2, 1)


def test_resends_and_disorder_are_not_losses():
    stamps = 10**9 + T * np.array([0, 0, 1, 2, 2, 3, 5, 4, 6, 7])
    det = _feed(stamps)
    assert det.duplicates == 2
    assert det.out_of_order == 1
    assert det.missing == 0  # 3 -> 5 then 4 arrives late: 4 was not lost
    assert det.gaps == 1  # ... but the jump 3 -> 5 is reported as a gap when it happens


@pytest.mark.parametrize("msgtype", ["sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu",
                                     "rosgraph_msgs/msg/Clock"])
def test_stamp_of_cdr_messages_matches_rosbags(msgtype):
    ts = get_typestore(Stores.ROS2_JAZZY)
    t = ts.types
    time = t["builtin_interfaces/msg/Time"](sec=12, nanosec=345_678_900)
    if msgtype.endswith("Clock"):
        msg = t[msgtype](clock=time)
    elif msgtype.endswith("Imu"):
        msg = t[msgtype](
            header=t["std_msgs/msg/Header"](stamp=time, frame_id="a"),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=t["geometry_msgs/msg/Vector3"](x=0.0, y=1.0, z=0.0),
            linear_acceleration_covariance=np.zeros(9),
        )
    else:
        msg = t[msgtype](header=t["std_msgs/msg/Header"](stamp=time, frame_id=""),
                         name=["m"], position=np.zeros(1), velocity=np.zeros(1),
                         effort=np.zeros(1))
    raw = bytes(ts.serialize_cdr(msg, msgtype))
    assert stamp_ns(raw) == 12_345_678_900
    rows = cdr.encode_clock(np.array([12_345_678_900]))
    assert stamp_ns(rows[0].tobytes()) == 12_345_678_900
    assert stamp_ns(b"\x00\x01") is None
