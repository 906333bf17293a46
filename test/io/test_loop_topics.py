"""The loop topics' QoS rule and the drive's sample grid (flexarm_ros.io.loop_topics)."""

from __future__ import annotations

import itertools

import pytest

from flexarm_ros.errors import ConfigError
from flexarm_ros.io.loop_topics import (
    LOOP_TOPICS,
    SyncGrid,
    TimingMode,
    TopicRole,
    graph_parameters,
    loop_qos,
    sample_stamp_ns,
)

MODES = list(TimingMode)


def _match(pub_mode: TimingMode, sub_mode: TimingMode, role: TopicRole) -> bool:
    # DDS: a reliable reader needs a reliable writer; a best-effort reader matches both
    return loop_qos(role, pub_mode, "publisher").reliable or not loop_qos(
        role, sub_mode, "subscriber").reliable


@pytest.mark.parametrize("role", list(TopicRole))
@pytest.mark.parametrize("mode", MODES)
def test_both_ends_of_every_loop_topic_match_in_one_timing_mode(
    role: TopicRole, mode: TimingMode
) -> None:
    assert _match(mode, mode, role)


def test_lock_step_is_reliable_on_both_ends_and_real_time_sensor_readers_are_best_effort() -> None:
    for role in TopicRole:
        assert loop_qos(role, "lock_step", "publisher").reliable
        assert loop_qos(role, "lock_step", "subscriber").reliable
    assert not loop_qos("sensor", "real_time", "publisher").reliable
    assert not loop_qos("sensor", "real_time", "subscriber").reliable
    assert not loop_qos("command", "real_time", "subscriber").reliable
    assert loop_qos("sensor", "lock_step", "publisher").depth == 1000
    # every reliable publisher holds a recorder's stall (issue 13: torque_cmd kept only 10)
    for role, mode in itertools.product(TopicRole, MODES):
        spec = loop_qos(role, mode, "publisher")
        assert not spec.reliable or spec.depth >= 1000, (role, mode, spec)
    assert loop_qos("sensor", "real_time", "subscriber", depth=1000).depth == 1000
    # a real-time reader matches a publisher in either mode; the one mismatch left is a
    # lock-step sensor reader of a real-time plant (reported by the nodes)
    for pub, role in itertools.product(MODES, TopicRole):
        assert _match(pub, TimingMode.REAL_TIME, role)
    assert not _match(TimingMode.REAL_TIME, TimingMode.LOCK_STEP, TopicRole.SENSOR)
    assert LOOP_TOPICS["joint_states"] is TopicRole.SENSOR


def test_bad_timing_mode_rate_and_depth_are_rejected_with_the_value() -> None:
    with pytest.raises(ConfigError, match="'lockstep'"):
        loop_qos("sensor", "lockstep", "publisher")
    with pytest.raises(ConfigError, match="sample_rate must be > 0 Hz, got -1.0"):
        graph_parameters("real_time", -1.0)
    with pytest.raises(ConfigError, match="sample_rate"):
        graph_parameters("real_time", None)
    with pytest.raises(ConfigError, match="at least 1, got 0"):
        loop_qos("sensor", "real_time", "subscriber", depth=0)
    assert graph_parameters("lock_step", 1000) == {"timing_mode": "lock_step",
                                                   "sample_rate": 1000.0}


def test_sync_grid_puts_jittered_real_time_sync_times_on_the_sample_grid() -> None:
    fs = 1000.0
    grid = SyncGrid(fs, TimingMode.REAL_TIME)
    t0 = 1_766_340_000_123_456_789  # a ROS wall-clock time [ns], 0.457 ms past a grid point
    jitter = [0, 180_000, -240_000, 90_000, 249_000, -120_000]  # [ns], up to 0.25 T
    stamps = [grid.stamp_ns(c, t0 + c * 1_000_000 + j) for c, j in enumerate(jitter)]
    k0 = round(t0 * 1e-9 * fs)
    assert stamps == [sample_stamp_ns(k0 + c, fs) for c in range(len(jitter))]
    assert all(s % 1_000_000 == 0 for s in stamps)  # exactly on the 1 ms grid
    assert abs(stamps[0] - t0) <= 500_000  # the nearest grid point
    # lock-step: cycle c is sample c
    lock = SyncGrid(fs, TimingMode.LOCK_STEP)
    assert [lock.stamp_ns(c, 123_456_789 + c) for c in (0, 1, 7)] == [0, 1_000_000, 7_000_000]
    assert sample_stamp_ns(3, 5000.0) == 600_000


def test_sync_grid_drops_a_second_answer_to_one_cycle() -> None:
    grid = SyncGrid(1000.0, TimingMode.LOCK_STEP)
    assert grid.stamp_ns(0, 5) == 0
    assert grid.stamp_ns(0, 7) is None  # a late answer and the on-time one, both labelled 0
    assert grid.stamp_ns(2, 9) == 2_000_000
    assert grid.stamp_ns(1, 9) is None
    assert grid.repeated == 2
