"""Tests of flexarm_ros.analysis.experiments: cutting a bag into runs and step tests."""

from __future__ import annotations

import numpy as np
import pytest
from _bagsim import (
    DIST_STEP,
    K0,
    PERIOD,
    PERIODS,
    POSITION,
    REF_STEP,
    TRANSIENT,
    simulate_session,
    write_flexarm_bag,
)

from flexarm_ros.analysis import split_experiments
from flexarm_ros.errors import BagError
from flexarm_ros.io import read_bag


@pytest.fixture(scope="module")
def session():
    return simulate_session()


@pytest.fixture(scope="module")
def clean(session, tmp_path_factory):
    path = write_flexarm_bag(tmp_path_factory.mktemp("bags") / "clean", session)
    return split_experiments(read_bag(path))


def _window(s):
    return slice(K0, K0 + s.total)


def test_clean_bag_has_no_issue_and_one_run_with_the_exact_signals(session, clean):
    assert clean.issues == ()
    assert len(clean.identification) == 1
    run = clean.identification[0]
    assert (run.start_index, run.total_samples, run.transient_periods) == (
        K0, session.total, TRANSIENT)
    assert run.contiguous and run.transient_in_data == TRANSIENT
    assert run.periods_used == tuple(range(TRANSIENT, TRANSIENT + PERIODS))
    w = _window(session)
    # the input is the torque applied over [kT, (k+1)T): the effort of the *next* sample
    np.testing.assert_array_equal(run.u, session.response.torque[w])
    assert not np.allclose(run.u, session.effort[w])
    np.testing.assert_array_equal(run.y[0], session.velocity[w])
    np.testing.assert_array_equal(run.y[1], session.acceleration[w])
    np.testing.assert_array_equal(run.reference, session.excitation_value[w])
    np.testing.assert_array_equal(run.sample_index, np.arange(session.total))
    assert run.output_names == ("motor_velocity", "arm_acceleration")
    assert run.load_position == POSITION
    assert run.load_position_source == "/plant_sim/status"
    assert clean.load_positions == (POSITION,)


def test_step_tests_are_found_with_their_levels_gains_and_windows(session, clean):
    kinds = [(t.kind, t.step_index) for t in clean.closed_loop]
    assert kinds == [("step_reference", session.ref_step),
                     ("step_disturbance", session.dist_step)]
    ref, dist = clean.closed_loop
    assert ref.amplitude == pytest.approx(REF_STEP, abs=1e-15)
    assert dist.amplitude == pytest.approx(DIST_STEP, abs=1e-15)
    assert dist.reference_level == REF_STEP
    # a test ends before the next change of either signal
    assert ref.index[-1] == session.dist_step - 1
    assert ref.index[0] == session.ref_step - round(0.05 * 5000)
    assert dist.index[-1] == session.n - 1
    assert (ref.kp, ref.ki) == (session.design.kp, session.design.ki)
    # the whole history is recorded: the simulation starts from rest at sample 0
    assert ref.initial_state == "rest" and ref.sim_start_index == 0
    np.testing.assert_array_equal(ref.sim_reference, session.reference[: ref.index[-1] + 1])
    np.testing.assert_array_equal(dist.sim_disturbance, session.additive[: dist.index[-1] + 1])
    np.testing.assert_array_equal(ref.measured, session.velocity[ref.index])


def test_gaps_remove_the_periods_they_hit_and_say_so(session, tmp_path):
    lost = np.arange(K0 + 3 * PERIOD + 100, K0 + 3 * PERIOD + 137)  # 37 samples in period 3
    path = write_flexarm_bag(tmp_path / "gaps", session, drop={"joint_states": lost})
    exps = split_experiments(read_bag(path))
    run = exps.identification[0]
    expected = tuple(p for p in range(TRANSIENT, TRANSIENT + PERIODS) if p != 3)
    assert run.periods_used == expected and not run.contiguous
    keep = np.concatenate([np.arange(p * PERIOD, (p + 1) * PERIOD) for p in expected])
    np.testing.assert_array_equal(run.u, session.response.torque[K0 + keep])
    np.testing.assert_array_equal(run.sample_index, keep)
    gap = [i for i in exps.issues if i.kind == "gaps" and i.experiment == "ident1"]
    assert len(gap) == 1
    assert "37 samples of motor_velocity" in gap[0].message
    assert "period(s) 3" in gap[0].message
    assert f"{PERIODS - 1} of {PERIODS} periods averaged" in gap[0].message
    assert any(i.kind == "gaps" and i.source == "bag" for i in exps.issues)


def test_stamps_out_of_order_are_put_back_on_the_grid(session, clean, tmp_path):
    swapped = np.array([K0 + 1200, K0 + 4321])
    path = write_flexarm_bag(tmp_path / "swapped", session, swap={"joint_states": swapped})
    exps = split_experiments(read_bag(path))
    assert any(i.kind == "out_of_order" and i.source == "bag" for i in exps.issues)
    run = exps.identification[0]
    assert run.contiguous
    np.testing.assert_array_equal(run.u, clean.identification[0].u)
    np.testing.assert_array_equal(run.y, clean.identification[0].y)


def test_missing_accelerometer_and_status_leave_the_velocity_channel(session, tmp_path):
    path = write_flexarm_bag(tmp_path / "noacc", session, topics={
        "joint_states", "excitation/signal", "excitation/design", "velocity_controller/state"})
    exps = split_experiments(read_bag(path), default_load_position=0.185)
    run = exps.identification[0]
    assert run.output_names == ("motor_velocity",)
    missing = {i.topic for i in exps.issues if i.kind == "missing_topic"}
    assert missing == {"/accel", "/plant_sim/status"}
    assert run.load_position == 0.185 and run.load_position_source == "configuration"
    assert any(i.kind == "load_position_assumed" and "0.185 m" in i.message
               for i in exps.issues)


def test_without_design_no_run_but_the_step_tests_remain(session, tmp_path):
    path = write_flexarm_bag(tmp_path / "nodesign", session, design=False)
    exps = split_experiments(read_bag(path))
    assert exps.identification == ()
    assert [t.kind for t in exps.closed_loop] == ["step_reference", "step_disturbance"]
    (issue,) = [i for i in exps.issues if i.kind == "no_design"]
    assert f"{session.total} samples of excitation/signal" in issue.message


def test_truncated_bag_keeps_the_complete_periods(tmp_path):
    s = simulate_session(steps=False)
    path = write_flexarm_bag(tmp_path / "trunc", s, chunk_size=1 << 16)
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(0.6 * len(data))])
    (path / "metadata.yaml").unlink()
    bag = read_bag(path, repair=False)
    exps = split_experiments(bag)
    assert any(i.kind == "truncated" and i.source == "bag" for i in exps.issues)
    signals = exps.signals
    last = min(int(signals.joint.index[-1]) - 1, int(signals.accel.index[-1]),
               int(signals.excitation.index[-1]))  # last sample with all signals (u is k + 1)
    expected = tuple(p for p in range(TRANSIENT, TRANSIENT + PERIODS)
                     if K0 + (p + 1) * PERIOD - 1 <= last)
    assert 2 <= len(expected) < PERIODS
    run = exps.identification[0]
    assert run.periods_used == expected
    (issue,) = [i for i in exps.issues if i.kind == "truncated_run"]
    assert f"the bag ends at experiment sample {signals.joint.index[-1] - K0 + 1}" in (
        issue.message)
    assert f"{len(expected)} of {PERIODS} periods averaged" in issue.message
    assert not (path / "metadata.yaml").exists()  # the reader did not repair the bag


def test_a_late_start_uses_the_equilibrium_before_the_step(session, tmp_path):
    first = session.ref_step - 2000
    skip = {t: np.arange(first) for t in ("joint_states", "accel", "excitation/signal",
                                          "velocity_controller/state")}
    path = write_flexarm_bag(tmp_path / "late", session, drop=skip)
    exps = split_experiments(read_bag(path))
    ref = exps.closed_loop[0]
    assert ref.kind == "step_reference" and ref.initial_state == "equilibrium"
    assert ref.sim_start_index == ref.index[0]
    np.testing.assert_array_equal(ref.sim_reference, session.reference[ref.index] - 0.0)
    dist = exps.closed_loop[1]
    # deviation variables: the reference level before the disturbance step is removed
    np.testing.assert_array_equal(dist.sim_reference, np.zeros(dist.index.size))
    np.testing.assert_allclose(dist.sim_disturbance,
                               session.additive[dist.index] - session.additive[dist.index[0]])


def test_a_bag_without_loop_topics_raises_with_what_it_holds(session, tmp_path):
    path = write_flexarm_bag(tmp_path / "accel_only", session, topics={"accel"})
    with pytest.raises(BagError, match=r"sample rate is unknown.*") as info:
        split_experiments(read_bag(path))
    assert "/accel" in str(info.value)


def test_lock_step_resends_at_start_up_are_no_problem(session, clean, tmp_path):
    # A clean lock-step start: plant_sim re-sends the unanswered sample 0 (joint_states and
    # accel, twice), the excitation re-publishes the values 0..20 it had sent for it.
    from _bagsim import IMU, JS

    from flexarm_ros.io import cdr

    s = session
    acc = np.zeros((1, 3))
    acc[0, 1] = s.acceleration[0]
    joint0 = cdr.encode_joint_states(s.stamps[:1], names=["motor_joint"],
                                     position=s.response.output("motor_angle")[:1],
                                     velocity=s.velocity[:1], effort=s.effort[:1])[0].tobytes()
    accel0 = cdr.encode_imu(s.stamps[:1], linear_acceleration=acc,
                            frame_id="arm_accelerometer")[0].tobytes()
    values = cdr.encode_joint_states(s.stamps[:21], names=["excitation"],
                                     effort=s.excitation_value[:21])
    t0 = int(s.stamps[0])
    extra = [("joint_states", JS, t0 + 3000 + 50 * i, joint0) for i in (1, 2)]
    extra += [("accel", IMU, t0 + 4000 + 50 * i, accel0) for i in (1, 2)]
    extra += [("excitation/signal", JS, int(s.stamps[20]) + 1050 + j, values[j].tobytes())
              for j in range(21)]
    path = write_flexarm_bag(tmp_path / "resends", s, extra=tuple(extra))
    bag = read_bag(path)
    assert bag.issues == ()
    exps = split_experiments(bag)
    assert exps.issues == ()
    (run,) = exps.identification
    np.testing.assert_array_equal(run.u, clean.identification[0].u)
    np.testing.assert_array_equal(run.y, clean.identification[0].y)
    assert len(exps.closed_loop) == len(clean.closed_loop) == 2
    # ... while a real duplicate (same stamp, other content) is still a problem
    other = cdr.encode_joint_states(s.stamps[:1], names=["motor_joint"],
                                    position=s.response.output("motor_angle")[:1],
                                    velocity=s.velocity[:1] + 0.5,
                                    effort=s.effort[:1])[0].tobytes()
    path = write_flexarm_bag(tmp_path / "duplicate", s, extra=(
        *extra, ("joint_states", JS, t0 + 3000 + 150, other)))
    kinds = [(i.kind, i.topic) for i in read_bag(path).issues]
    assert kinds == [("duplicate_stamps", "/joint_states")]
