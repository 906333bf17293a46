"""Tests of the offline velocity loop: timing, linear model, poles, sensitivities, anti-windup."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from flexarm_ros.control.closed_loop import (
    closed_loop_poles,
    closed_loop_state_space,
    is_stable,
    sensitivity_functions,
    simulate_closed_loop,
    simulate_step_disturbance,
    simulate_step_reference,
)
from flexarm_ros.control.metrics import disturbance_response_metrics, step_response_metrics
from flexarm_ros.control.velocity_controller import ControllerDesign, VelocityController
from flexarm_ros.errors import ControlError
from flexarm_ros.model.plant import Plant, evaluate_state_space
from flexarm_ros.sim import DiscretePlant

DT = 2e-4


def two_mass_plant(*, feedthrough: float = 0.0) -> Plant:
    """Rigid inertia + one flexible mode (motor/load on a spring) + 2nd-order current loop.

    States [tau_a, tau_a', th_m, w_m, th_l, w_l]; resonance ~2633 rad/s (the notch frequency),
    anti-resonance ~730 rad/s. ``feedthrough`` adds D = feedthrough on the velocity output (an
    artificial direct term, to exercise the lock-step output timing).
    """
    jm, jl, k, c = 0.005, 0.06, 32000.0, 0.3
    wa, za = 2 * math.pi * 1000.0, 0.7
    a = np.zeros((6, 6))
    b = np.zeros((6, 1))
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], b[1, 0] = -wa * wa, -2 * za * wa, wa * wa
    a[2, 3] = a[4, 5] = 1.0
    a[3] = [1 / jm, 0, -k / jm, -c / jm, k / jm, c / jm]
    a[5] = [0, 0, k / jl, c / jl, -k / jl, -c / jl]
    cmat = np.zeros((3, 6))
    cmat[0, 2] = 1.0
    cmat[1, 3] = 1.0
    cmat[2] = 0.2 * a[5]  # tangential acceleration of the load at 0.2 m
    d = np.array([[0.0], [feedthrough], [0.0]])
    return Plant(a, b, cmat, d, input_names=("torque",),
                 output_names=("motor_angle", "motor_velocity", "arm_acceleration"))


PLANT = two_mass_plant()
GOOD = ControllerDesign(kp=2.0, ki=20.0)  # Ms ~ 1.27 on PLANT


def dlsim_loop(system, reference, disturbance):
    _, y, x = scipy.signal.dlsim(
        (system.A, system.B, system.C, system.D, system.dt), np.column_stack([reference,
                                                                              disturbance])
    )
    return y, x


# ------------------------------------------------------------------------ timing
@pytest.mark.parametrize("feedthrough", [0.0, 0.05])
def test_per_sample_loop_equals_linear_closed_loop_model(feedthrough):
    plant = two_mass_plant(feedthrough=feedthrough)
    rng = np.random.default_rng(3)
    n = 3000
    ref = np.repeat(rng.standard_normal(n // 100), 100)
    dist = 0.1 * rng.standard_normal(n)
    res = simulate_closed_loop(plant, GOOD, ref, torque=dist)
    system = closed_loop_state_space(plant, GOOD)
    assert system.A.shape[0] == 6 + 5 + (1 if feedthrough else 0)
    y, x = dlsim_loop(system, ref, dist)
    for j, series in enumerate([res.measurement, res.error, res.controller_output, res.torque]):
        np.testing.assert_allclose(series, y[:, j], rtol=0, atol=1e-9 * np.max(np.abs(y[:, j])))
    # all plant outputs as published: C x[k] + D tau[k-1]
    tau_prev = np.r_[0.0, res.torque[:-1]]
    published = x[:, :6] @ plant.C.T + np.outer(tau_prev, plant.D[:, 0])
    for j in range(3):
        np.testing.assert_allclose(res.outputs[:, j], published[:, j], rtol=0,
                                   atol=1e-9 * np.max(np.abs(published[:, j])))
    np.testing.assert_array_equal(res.output("motor_velocity"), res.measurement)
    np.testing.assert_allclose(res.time, np.arange(n) * DT, rtol=1e-15)


def test_first_samples_follow_the_lock_step_timing():
    plant = two_mass_plant(feedthrough=0.05)
    dp = DiscretePlant(plant, DT)
    ad, bd, cd, dd = dp.Ad, dp.Bd[:, 0], dp.Cd[1], dp.Dd[1, 0]
    x0 = np.array([0.1, 0.0, 0.0, 2.0, 0.0, 1.5])
    ref = np.array([1.0, 1.0, 3.0, 3.0])
    dist = np.array([0.0, 0.2, 0.0, -0.1])
    res = simulate_closed_loop(dp, GOOD, ref, torque=dist, x0=x0)
    ctrl = VelocityController(GOOD)
    x, tau_prev = x0.copy(), 0.0
    for k in range(4):
        y = cd @ x + dd * tau_prev  # published before the command
        u = ctrl.update(ref[k] - y)
        tau = u + dist[k]
        assert res.measurement[k] == pytest.approx(y, rel=1e-13, abs=1e-15)
        assert res.controller_output[k] == pytest.approx(u, rel=1e-12, abs=1e-15)
        assert res.torque[k] == pytest.approx(tau, rel=1e-12, abs=1e-15)
        x = ad @ x + bd * tau  # applied over [k, k+1)
        tau_prev = tau
    # the given DiscretePlant is not advanced
    np.testing.assert_array_equal(dp.state, np.zeros(6))


def test_additive_torque_bypasses_the_controller_clamp_and_the_drive_limit_clips_the_sum():
    design = ControllerDesign(kp=2.0, ki=20.0, u_clamp_min=-0.1, u_clamp_max=0.1)
    n = 500
    res = simulate_closed_loop(PLANT, design, np.zeros(n), torque=np.full(n, 1.0))
    assert np.max(np.abs(res.controller_output)) <= 0.1
    np.testing.assert_allclose(res.torque, res.controller_output + 1.0, rtol=1e-15)
    lim = simulate_closed_loop(PLANT, design, np.zeros(n), torque=np.full(n, 1.0),
                               torque_limit=0.95)
    assert np.max(lim.torque) == 0.95
    np.testing.assert_allclose(lim.torque, np.minimum(lim.controller_output + 1.0, 0.95))


# ------------------------------------------------------------------- performance
def test_pi_loop_step_reference_settles_to_the_reference():
    res = simulate_step_reference(PLANT, GOOD, amplitude=10.0, duration=1.5)
    m = step_response_metrics(res.time, res.measurement, final_value=10.0)
    assert m.settling_time < 0.5
    assert abs(res.error[-1]) < 1e-4 * 10.0
    assert 0.0 < m.overshoot < 0.3
    # no steady-state torque is needed to hold a velocity (no friction): u -> 0
    assert abs(res.controller_output[-1]) < 1e-3


def test_disturbance_step_integral_error_is_minus_d_over_ki():
    # eq. (35): IE = -d/ki for an input step d (the integral term must end at -d; F(1) = 1)
    d = 0.5
    res = simulate_step_disturbance(PLANT, GOOD, amplitude=d, duration=2.0)
    m = disturbance_response_metrics(res.time, res.measurement, band=1e-3)
    ie = DT * np.sum(res.error)
    assert ie == pytest.approx(-d / GOOD.ki, rel=1e-4)
    assert m.integral_error == pytest.approx(ie, rel=1e-12)
    assert res.integral_term[-1] == pytest.approx(-d, rel=1e-4)
    assert m.settling_time < 1.0 and m.peak_deviation > 0.0


@pytest.mark.parametrize("strategy", ["back_calculation", "conditional_integration"])
def test_anti_windup_recovers_faster_than_none_with_a_saturating_step(strategy):
    clamp = {"u_clamp_min": -2.0, "u_clamp_max": 2.0}
    none = simulate_step_reference(PLANT, ControllerDesign(kp=2.0, ki=20.0, **clamp),
                                   amplitude=10.0, duration=1.5)
    aw = simulate_step_reference(
        PLANT, ControllerDesign(kp=2.0, ki=20.0, antiwindup_strategy=strategy, **clamp),
        amplitude=10.0, duration=1.5,
    )
    m_none = step_response_metrics(none.time, none.measurement, final_value=10.0)
    m_aw = step_response_metrics(aw.time, aw.measurement, final_value=10.0)
    assert np.mean(none.controller_output == 2.0) > 0.1  # the clamp really acts
    assert m_none.overshoot > 0.5
    assert m_aw.overshoot < 0.1
    assert m_aw.settling_time < 0.6 * m_none.settling_time
    # the integral term stays bounded by the clamp scale instead of winding up
    assert np.max(np.abs(aw.integral_term)) < 2.0
    assert np.max(np.abs(none.integral_term)) > 10.0


# -------------------------------------------------------------------- stability
def test_hidden_angle_mode_is_left_out_of_the_loop_poles():
    full = closed_loop_poles(PLANT, GOOD, include_hidden=True)
    loop = closed_loop_poles(PLANT, GOOD)
    assert full.size == loop.size + 1
    assert abs(full[0] - 1.0) < 1e-9  # the angle integrator, unobservable from velocity
    assert np.max(np.abs(loop)) < 1.0
    # every loop pole is a pole of the full loop
    for z in loop:
        assert np.min(np.abs(full - z)) < 1e-6 * max(1.0, abs(z))


def test_poles_are_consistent_with_simulated_growth_or_decay():
    n = 2500
    x0 = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # initial motor velocity, r = 0
    small = ControllerDesign(kp=0.5, ki=5.0)
    absurd = ControllerDesign(kp=1000.0, ki=1000.0)
    assert is_stable(PLANT, small) and is_stable(PLANT, GOOD)
    assert not is_stable(PLANT, absurd)
    rho_small = np.max(np.abs(closed_loop_poles(PLANT, small)))
    rho_absurd = np.max(np.abs(closed_loop_poles(PLANT, absurd)))
    assert rho_small < 1.0 < rho_absurd
    ok = simulate_closed_loop(PLANT, small, np.zeros(n), x0=x0)
    assert np.max(np.abs(ok.measurement[-200:])) < 1e-2
    bad = simulate_closed_loop(PLANT, absurd, np.zeros(200), x0=x0)
    assert np.abs(bad.measurement[-1]) > 1e10
    # growth per sample of the divergent run = the spectral radius of the loop
    y = np.abs(bad.measurement)
    rate = np.exp(np.polyfit(np.arange(150, 200), np.log(np.maximum.accumulate(y)[150:200]), 1)[0])
    assert rate == pytest.approx(rho_absurd, rel=0.01)
    assert not is_stable(PLANT, ControllerDesign(kp=0.0, ki=0.0))  # open loop: rigid mode at 1
    p_only = ControllerDesign(kp=1.0, ki=0.0)  # no integrator state, the loop is stable
    assert closed_loop_state_space(PLANT, p_only).A.shape == (6 + 4, 6 + 4)
    assert is_stable(PLANT, p_only)
    assert is_stable(PLANT, small, margin=1.0 - rho_small - 1e-6)
    assert not is_stable(PLANT, small, margin=1.0 - rho_small + 1e-6)


# ------------------------------------------------------------------ sensitivities
def test_sensitivities_match_the_closed_loop_model_and_sum_to_one():
    w = np.logspace(0, math.log10(0.99 * math.pi / DT), 600)
    lr = sensitivity_functions(PLANT, GOOD, w)
    np.testing.assert_allclose(lr.S + lr.T, 1.0, atol=1e-12)
    np.testing.assert_allclose(lr.loop, lr.controller * lr.plant, rtol=1e-14)
    system = closed_loop_state_space(PLANT, GOOD)
    z = np.exp(1j * w * DT)
    h = evaluate_state_space(system.A, system.B, system.C, system.D, z)  # (4, 2, k)
    np.testing.assert_allclose(lr.S, h[1, 0], rtol=1e-7)  # r -> e
    np.testing.assert_allclose(lr.T, h[0, 0], rtol=1e-7, atol=1e-10)  # r -> y
    np.testing.assert_allclose(lr.CS, h[2, 0], rtol=1e-7, atol=1e-10)  # r -> u
    np.testing.assert_allclose(lr.PS, h[0, 1], rtol=1e-7, atol=1e-12)  # d -> y
    assert 1.2 < np.max(np.abs(lr.S)) < 1.4  # eq. (48) met with the notch
    no_notch = sensitivity_functions(PLANT, ControllerDesign(kp=2.0, ki=20.0,
                                                             notch_frequency=None), w)
    assert np.max(np.abs(no_notch.S)) > 5.0


def test_sensitivities_with_feedthrough_use_the_delayed_direct_term():
    plant = two_mass_plant(feedthrough=0.05)
    w = np.logspace(1, 4, 200)
    lr = sensitivity_functions(plant, GOOD, w)
    system = closed_loop_state_space(plant, GOOD)
    h = evaluate_state_space(system.A, system.B, system.C, system.D, np.exp(1j * w * DT))
    np.testing.assert_allclose(lr.S, h[1, 0], rtol=1e-7)


def test_continuous_and_discrete_sensitivities_agree_at_low_frequency():
    w = np.logspace(0, 1.5, 30)
    sd = sensitivity_functions(PLANT, GOOD, w, discrete=True)
    sc = sensitivity_functions(PLANT, GOOD, w, discrete=False)
    np.testing.assert_allclose(sc.S + sc.T, 1.0, atol=1e-12)
    # the ZOH adds the delay T/2 and Tustin warps slightly: relative error ~ w T/2 at most
    assert np.all(np.abs(sd.S / sc.S - 1.0) < w * DT)


# ----------------------------------------------------------------------- errors
def test_bad_arguments_raise_control_errors():
    with pytest.raises(ControlError, match="sample time"):
        simulate_closed_loop(DiscretePlant(PLANT, 1e-3), GOOD, np.zeros(3))
    with pytest.raises(ControlError, match="no output 'joint_velocity'"):
        closed_loop_poles(PLANT, GOOD, measured_output="joint_velocity")
    with pytest.raises(ControlError, match="torque sequence"):
        simulate_closed_loop(PLANT, GOOD, np.zeros(5), torque=np.zeros(4))
    with pytest.raises(ControlError, match="reference sequence"):
        simulate_closed_loop(PLANT, GOOD, [0.0, math.nan])
    with pytest.raises(ControlError, match="torque_limit"):
        simulate_closed_loop(PLANT, GOOD, np.zeros(3), torque_limit=-1.0)
    with pytest.raises(ControlError, match="margin"):
        is_stable(PLANT, GOOD, margin=1.5)
    with pytest.raises(ControlError, match="diverged"), np.errstate(all="ignore"):
        simulate_step_reference(PLANT, ControllerDesign(kp=1000.0, ki=1000.0), duration=2.0)


# ------------------------------------------------------------- the lead's ROM
def test_rom_loop_poles_agree_with_simulation():
    rom_module = pytest.importorskip("flexarm_ros.model.rom")
    family = pytest.importorskip("flexarm_ros.model.family")
    from flexarm_ros.model.arm import PUBLISHED_PARAMETERS

    modal = family.analytical_modal_data(PUBLISHED_PARAMETERS,
                                         PUBLISHED_PARAMETERS.payload_position)
    plant = rom_module.build_rom(modal, n_modes=4).plant
    stable = ControllerDesign(kp=0.3, ki=3.0)
    unstable = ControllerDesign(kp=50.0, ki=100.0)
    assert is_stable(plant, stable)
    assert not is_stable(plant, unstable)
    res = simulate_step_reference(plant, stable, amplitude=1.0, duration=1.0)
    assert abs(res.error[-1]) < 1e-2
    bad = simulate_step_reference(plant, unstable, amplitude=1.0, duration=0.2)
    assert np.max(np.abs(bad.measurement)) > 1e3
