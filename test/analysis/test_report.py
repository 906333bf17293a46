"""Tests of flexarm_ros.analysis.report: FRF, fit, model comparison, predictions, tuning."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from _bagsim import (
    ACC_NOISE,
    K0,
    POSITION,
    TRANSIENT,
    VEL_NOISE,
    parameter_event,
    simulate_session,
    write_flexarm_bag,
)

from flexarm_ros.analysis import (
    analyze_closed_loop,
    analyze_identification,
    analyze_tuning,
    closed_loop_summary,
    discrete_response,
    identification_summary,
    load_models,
    resonances,
    split_experiments,
    tuning_summary,
)
from flexarm_ros.control import sensitivity_functions, step_response_metrics
from flexarm_ros.ident import estimate_frf
from flexarm_ros.io import read_bag


@pytest.fixture(scope="module")
def models():
    return load_models()


@pytest.fixture(scope="module")
def session():
    return simulate_session()


@pytest.fixture(scope="module")
def experiments(session, tmp_path_factory):
    path = write_flexarm_bag(tmp_path_factory.mktemp("bags") / "session", session)
    return split_experiments(read_bag(path))


@pytest.fixture(scope="module")
def ident(experiments, models):
    return analyze_identification(experiments.identification[0], models, fit_orders=[11, 13])


def test_frf_equals_the_offline_estimate_of_the_simulated_signals(session, ident):
    w = slice(K0, K0 + session.total)
    offline = estimate_frf(session.response.torque[w],
                           np.vstack([session.velocity[w], session.acceleration[w]]),
                           design=session.excitation, reference=session.excitation_value[w],
                           transient_periods=TRANSIENT)
    np.testing.assert_array_equal(ident.estimate.frf, offline.frf)
    np.testing.assert_array_equal(ident.estimate.variance, offline.variance)
    assert ident.frf.load_position == POSITION
    assert ident.frf.output_units == ("rad/s", "m/s^2")
    assert ident.frf.metadata["experiment"] == "ident1"


def test_measured_frf_matches_the_roms_sampled_response_to_its_noise(ident):
    est = ident.estimate
    # the data are the ROM loop itself: the deviation is noise, |e| / sigma ~ Rayleigh
    z = np.abs(ident.rom_response - est.frf) / np.sqrt(est.variance)
    assert 0.5 < float(np.median(z)) < 1.6
    assert ident.channel_errors["motor_velocity"]["rom_median_relative_error"] < 1e-3


def test_fitted_resonances_are_those_of_the_rom(ident, models):
    w_rom, z_rom = resonances(models.rom_at(POSITION))
    assert ident.fit is not None
    fitted = sorted(m.natural_frequency for m in ident.modes)
    for k in range(3):  # the modes in the 5-500 Hz band
        assert fitted[k] == pytest.approx(w_rom[k], rel=1e-4)
        mode = ident.modes[k]
        assert mode.rom_frequency == w_rom[k]
        assert abs(mode.rom_error) < 1e-4
        assert mode.damping == pytest.approx(z_rom[k], rel=1e-2)
        # the uncertainty is of the size of the error, not orders of magnitude off
        assert abs(mode.natural_frequency - w_rom[k]) < 5 * mode.natural_frequency_std + 1e-9


def test_discrete_response_is_the_lockstep_loop_plant(models):
    rom = models.rom_at(POSITION)
    design = models.design()
    w = np.geomspace(1.0, 15000.0, 200)
    mine = discrete_response(rom, w, 5000.0, outputs=["motor_velocity"])[0]
    ref = sensitivity_functions(rom, design, w).plant
    np.testing.assert_allclose(mine, ref, rtol=1e-10, atol=0)
    # with a feedthrough (analytical model: torque -> acceleration) the lock-step timing holds
    ana = models.analytical_at(POSITION)
    got = discrete_response(ana, w, 5000.0, outputs=["arm_acceleration"])[0]
    acc_only = ana.select(outputs=["arm_acceleration"])
    ref = sensitivity_functions(acc_only, design, w, measured_output="arm_acceleration").plant
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)


def test_identification_summary_schema(ident):
    entry = identification_summary(ident)
    assert entry["type"] == "identification" and entry["load_position"] == POSITION
    modes = entry["fit"]["modes"]
    assert [m["natural_frequency"] for m in modes] == [m.natural_frequency for m in ident.modes]
    assert modes[0]["natural_frequency_hz"] == pytest.approx(
        modes[0]["natural_frequency"] / (2 * math.pi))
    assert {c["name"] for c in entry["channels"]} == {"motor_velocity", "arm_acceleration"}


def test_closed_loop_prediction_error_is_the_measurement_noise(experiments, models, session):
    for test in experiments.closed_loop:
        result = analyze_closed_loop(test, models, sample_rate=5000.0)
        assert result.issues == ()
        # exact model, exact timing: the prediction error is the velocity noise alone
        assert result.indices.rms == pytest.approx(VEL_NOISE, rel=0.05)
        assert result.indices.peak_to_peak < 10 * VEL_NOISE
        truth = session.response.output("motor_velocity")[test.index]
        np.testing.assert_allclose(result.predicted, truth, rtol=0, atol=1e-9)
        acc = session.response.output("arm_acceleration")[test.index]
        np.testing.assert_allclose(result.predicted_acceleration, acc, atol=1e-6)
        assert np.std(test.measured_acceleration - acc) == pytest.approx(ACC_NOISE, rel=0.1)
        entry = closed_loop_summary(result)
        assert entry["e_rms"] == result.indices.rms
        assert entry["e_pk_pk"] == result.indices.peak_to_peak
    ref = analyze_closed_loop(experiments.closed_loop[0], models, sample_rate=5000.0)
    direct = step_response_metrics(ref.test.time, session.response.output("motor_velocity")[
        ref.test.index], step_time=ref.test.step_time, initial_value=0.0, final_value=1.0)
    assert ref.predicted_metrics["overshoot"] == pytest.approx(direct.overshoot, abs=1e-9)
    assert ref.measured_metrics["overshoot"] == pytest.approx(direct.overshoot, abs=1e-3)
    assert closed_loop_summary(ref)["overshoot"] == ref.measured_metrics["overshoot"]


def _late_bag(session, path, first):
    skip = {t: np.arange(first) for t in ("joint_states", "accel", "excitation/signal",
                                          "velocity_controller/state")}
    return write_flexarm_bag(path, session, drop=skip)


def test_equilibrium_prediction_of_a_bag_that_starts_late_at_rest(models, tmp_path):
    quiet = simulate_session(excite=False)  # nothing moves before the set-point step
    path = _late_bag(quiet, tmp_path / "late", quiet.ref_step - 2000)
    test = split_experiments(read_bag(path)).closed_loop[0]
    assert test.initial_state == "equilibrium" and test.sim_start_index == test.index[0]
    result = analyze_closed_loop(test, models, sample_rate=5000.0)
    assert result.issues == ()
    assert result.indices.rms == pytest.approx(VEL_NOISE, rel=0.05)
    truth = quiet.response.output("motor_velocity")[test.index]
    np.testing.assert_allclose(result.predicted, truth, atol=1e-9)


def test_equilibrium_prediction_reports_a_loop_that_has_not_settled(session, models, tmp_path):
    path = _late_bag(session, tmp_path / "late", session.ref_step - 2000)
    test = split_experiments(read_bag(path)).closed_loop[0]
    (issue,) = [i for i in test.issues if i.kind == "not_settled"]
    before = float(np.mean(session.velocity[test.index[:250]]))  # the 50 ms before the step
    assert f"{abs(before):.3g} rad/s off the set-point" in issue.message
    result = analyze_closed_loop(test, models, sample_rate=5000.0)
    # the error is the residual motion of the identification run, not the step response
    truth = session.response.output("motor_velocity")[test.index]
    np.testing.assert_allclose(result.error, test.measured - result.predicted)
    assert abs(float(np.mean(result.error[:250])) - before) < 1e-5
    assert result.indices.rms < 0.02 * abs(test.amplitude)
    assert np.max(np.abs(result.predicted - truth)) > 10 * VEL_NOISE


def test_controller_parameters_recorded_in_the_bag_are_used(models, tmp_path):
    retuned = dataclasses.replace(models.design(), notch_frequency=2300.0,
                                  lowpass_frequency=4000.0)
    s = simulate_session(excite=False, design=retuned)
    event = parameter_event("/velocity_controller", 50_000_000,
                            {"notch.frequency": 2300.0, "lowpass.frequency": 4000.0})
    path = write_flexarm_bag(tmp_path / "params", s, extra=(
        ("parameter_events", "rcl_interfaces/msg/ParameterEvent", 50_000_000, event),))
    exps = split_experiments(read_bag(path))
    assert exps.signals.controller_parameters.node == "/velocity_controller"
    test = exps.closed_loop[0]
    assert dict(test.controller_parameters) == {"notch.frequency": 2300.0,
                                                "lowpass.frequency": 4000.0}
    result = analyze_closed_loop(test, models, sample_rate=5000.0)
    assert (result.design.notch_frequency, result.design.lowpass_frequency) == (2300.0, 4000.0)
    assert result.indices.rms == pytest.approx(VEL_NOISE, rel=0.05)
    # the same test predicted with the configured filters is measurably worse
    plain = dataclasses.replace(test, controller_parameters={})
    worse = analyze_closed_loop(plain, models, sample_rate=5000.0)
    assert worse.design.notch_frequency == 2640.0
    assert worse.indices.peak_to_peak > 3 * result.indices.peak_to_peak


def test_live_parameter_changes_apply_from_the_sample_received_before_them(models, tmp_path):
    # As recorded from a running graph: the bag's receive times and the events' stamps are
    # wall-clock times (~1.8e9 s), the samples' stamps simulated time. The filters change
    # live at sample 1000 (before the step tests), the low-pass once more during the first.
    retuned = dataclasses.replace(models.design(), notch_frequency=2300.0,
                                  lowpass_frequency=4000.0)
    s = simulate_session(excite=False, design=retuned)
    wall = 1_766_340_000 * 10**9
    k_live, k_late = 1000, s.ref_step + 100
    events = tuple(
        ("parameter_events", "rcl_interfaces/msg/ParameterEvent",
         int(s.stamps[k]) + 3500,  # received after joint_states k (log time = stamp + 3 us)
         parameter_event("/velocity_controller", wall + 7 * 10**9 + int(s.stamps[k]), values))
        for k, values in ((k_live, {"notch.frequency": 2300.0, "lowpass.frequency": 4000.0}),
                          (k_late, {"lowpass.frequency": 4500.0})))
    path = write_flexarm_bag(tmp_path / "live", s, extra=events, log_offset=wall)
    exps = split_experiments(read_bag(path))
    trace = exps.signals.controller_parameters
    np.testing.assert_array_equal(trace.time, [k_live / 5000.0, k_late / 5000.0])
    step, disturbance = exps.closed_loop
    assert dict(step.controller_parameters) == {"notch.frequency": 2300.0,
                                                "lowpass.frequency": 4000.0}
    assert [i.kind for i in step.issues if i.kind == "parameters_changed"] == [
        "parameters_changed"]
    assert disturbance.controller_parameters["lowpass.frequency"] == 4500.0
    result = analyze_closed_loop(step, models, sample_rate=5000.0)
    assert (result.design.notch_frequency, result.design.lowpass_frequency) == (2300.0, 4000.0)
    assert result.indices.rms == pytest.approx(VEL_NOISE, rel=0.05)


def test_tuning_of_the_recorded_position_meets_the_bound(models):
    tun = analyze_tuning([POSITION], models, recorded_gains=(0.15, 0.3))
    assert tun.result.feasible and tun.result.verified
    assert tun.ms()["190 mm"] == pytest.approx(1.4, rel=1e-5)
    # independent check of both points: max |S| of the discrete loop on a dense grid
    w = np.concatenate([np.geomspace(0.1, 15700.0, 20000), [tun.optimum.binding_frequency]])
    rom = models.rom_at(POSITION)
    for (kp, ki), value in (((tun.result.kp, tun.result.ki), tun.ms()["190 mm"]),
                            ((0.15, 0.3), tun.ms(tun.recorded)["190 mm"])):
        sens = sensitivity_functions(rom, models.design(kp, ki), w).S
        assert float(np.max(np.abs(sens))) == pytest.approx(value, rel=2e-3)
    entry = tuning_summary(tun)
    assert entry["kp"] == tun.result.kp and entry["feasible"] is True
    assert entry["recorded"]["feasible"] is False  # the configured gains give max |S| 1.62
    assert entry["plants"][0]["ms_recorded"] > 1.5
