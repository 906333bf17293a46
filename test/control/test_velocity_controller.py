"""Tests of the discrete controller of eq. (47): transfer function, discretisation, realisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from flexarm_ros.control.velocity_controller import (
    ControllerDesign,
    VelocityController,
    check_design_change,
    notch_damping_from_depth_width,
)
from flexarm_ros.errors import ControlError

DT = 2e-4

DESIGNS = {
    "paper": ControllerDesign(kp=74.9, ki=188.2),
    "no_notch": ControllerDesign(kp=2.0, ki=40.0, notch_frequency=None),
    "no_filters": ControllerDesign(kp=1.5, ki=30.0, notch_frequency=None, lowpass_frequency=None),
    "plain_tustin": ControllerDesign(kp=3.0, ki=7.0, prewarp=False, notch_zero_damping=0.0),
    "slow_loop": ControllerDesign(kp=0.7, ki=5.0, dt=1e-3, notch_frequency=900.0,
                                  lowpass_frequency=2000.0, lowpass_damping=0.5),
}


def impulse_of(design: ControllerDesign, n: int) -> np.ndarray:
    ctrl = VelocityController(design)
    e = np.zeros(n)
    e[0] = 1.0
    return ctrl.run(e)


# ----------------------------------------------------------------- transfer function
@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_impulse_response_equals_claimed_transfer_function_and_state_space(name):
    design = DESIGNS[name]
    n = 400
    h = impulse_of(design, n)
    num, den = design.discrete_transfer_function()
    _, (h_tf,) = scipy.signal.dimpulse((num, den, design.dt), n=n)
    _, (h_ss,) = scipy.signal.dimpulse((*design.discrete_state_space(), design.dt), n=n)
    scale = np.max(np.abs(h))
    np.testing.assert_allclose(h, h_tf[:, 0], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(h, h_ss[:, 0], rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_frequency_response_is_product_and_matches_freqz(name):
    design = DESIGNS[name]
    w = np.linspace(1.0, 0.99 * math.pi / design.dt, 700)
    c = design.frequency_response(w, discrete=True)
    num, den = design.discrete_transfer_function()
    _, ref = scipy.signal.freqz(num, den, worN=w * design.dt)
    np.testing.assert_allclose(c, ref, rtol=1e-9)
    product = (design.kp + design.ki * design.integrator_response(w)) * design.fixed_response(w)
    np.testing.assert_allclose(c, product, rtol=1e-12)
    # continuous design: the same factorisation with I = 1/(jw), and the polynomial form
    cc = design.frequency_response(w, discrete=False)
    numc, denc = design.continuous_transfer_function()
    _, refc = scipy.signal.freqs(numc, denc, worN=w)
    np.testing.assert_allclose(cc, refc, rtol=1e-9)
    np.testing.assert_allclose(design.integrator_response(w, discrete=False), 1.0 / (1j * w))


def test_fixed_part_equals_fft_of_implementation_impulse_response():
    base = DESIGNS["paper"]
    design = base.with_gains(1.0, 0.0)  # C = F
    n = 4096
    h = impulse_of(design, n)
    assert abs(h[-1]) < 1e-14  # decayed: the DFT is the DTFT at its bins
    spectrum = np.fft.rfft(h)
    w = 2.0 * math.pi * np.fft.rfftfreq(n, d=design.dt)
    np.testing.assert_allclose(spectrum, design.fixed_response(w, discrete=True), atol=1e-12)
    # and the notch / low-pass sections separately through the sos form
    f = scipy.signal.sosfreqz(design.sos(), worN=w * design.dt)[1]
    np.testing.assert_allclose(f, spectrum, atol=1e-12)


def test_tustin_integrator_closed_forms():
    design = ControllerDesign(kp=0.0, ki=3.0, notch_frequency=None, lowpass_frequency=None)
    u = VelocityController(design).run(np.ones(50))
    k = np.arange(50)
    np.testing.assert_allclose(u, 3.0 * DT * (k + 0.5), rtol=1e-13)  # i[k] = ki T (k + 1/2)
    w = np.array([1.0, 100.0, 5000.0, 15000.0])
    np.testing.assert_allclose(
        design.integrator_response(w), DT / (2j * np.tan(w * DT / 2)), rtol=1e-12
    )


def test_continuous_and_discrete_responses_agree_at_low_frequency():
    design = DESIGNS["paper"]
    w = np.array([1.0, 3.0, 10.0, 30.0, 100.0])
    cd = design.frequency_response(w, discrete=True)
    cc = design.frequency_response(w, discrete=False)
    rel = np.abs(cd / cc - 1.0)
    assert np.all(rel < 4e-5 * w)  # ~3e-5 per rad/s: the warping of both filters
    # first-order prediction of the warping error: each filter sees w' = c tan(wT/2) ~ kappa w,
    # kappa = (w0 T/2)/tan(w0 T/2); d ln N/dw -> -2j (zp - zz)/wn, d ln L/dw -> -2j zf/wf.
    def kappa(w0: float) -> float:
        return (w0 * DT / 2) / math.tan(w0 * DT / 2)

    slope = (1 - kappa(2640.0)) * 2 * (0.5 - 0.05) / 2640.0 + (
        1 - kappa(4750.0)
    ) * 2 * design.lowpass_damping / 4750.0
    predicted = slope * w + (w * DT) ** 2 / 12
    np.testing.assert_allclose(rel[:3], predicted[:3], rtol=0.02)


def test_prewarping_makes_notch_and_lowpass_centres_exact():
    design = DESIGNS["paper"]
    wn, wf = 2640.0, 4750.0
    n_d = design.notch_response([wn])[0]
    assert abs(n_d - 0.05 / 0.5) < 1e-12  # real, = depth zeta_z/zeta_p
    l_d = design.lowpass_response([wf])[0]
    assert abs(abs(l_d) - 1 / math.sqrt(2)) < 1e-12
    assert abs(np.angle(l_d) + math.pi / 2) < 1e-12
    # the discrete notch's bottom is at wn
    res = scipy.optimize.minimize_scalar(
        lambda x: abs(design.notch_response([x])[0]), bounds=(2000, 3300), method="bounded",
        options={"xatol": 1e-6},
    )
    assert abs(res.x - wn) < 1e-3
    # without pre-warping the bottom moves to (2/T) atan(wn T/2), as the bilinear map predicts
    plain = ControllerDesign(kp=74.9, ki=188.2, prewarp=False)
    res = scipy.optimize.minimize_scalar(
        lambda x: abs(plain.notch_response([x])[0]), bounds=(2000, 3300), method="bounded",
        options={"xatol": 1e-6},
    )
    expected = 2 / DT * math.atan(wn * DT / 2)
    assert abs(res.x - expected) < 1e-3
    assert wn - res.x > 50.0


def test_notch_depth_and_width_parametrisation():
    zz, zp = notch_damping_from_depth_width(0.1, 1000.0, 2640.0)
    assert zp == pytest.approx(1000.0 / 5280.0, rel=1e-15)
    assert zz == pytest.approx(0.1 * zp, rel=1e-15)
    design = ControllerDesign(kp=1.0, ki=1.0, notch_zero_damping=0.0, notch_pole_damping=zp)
    assert design.notch_width == pytest.approx(1000.0, rel=1e-14)
    # for depth 0 the width is the -3 dB bandwidth: |N(jw)| = 1/sqrt(2) at wn (sqrt(1+zp^2) -+ zp)
    edges = 2640.0 * (math.sqrt(1 + zp * zp) + np.array([-zp, zp]))
    gains = np.abs(design.notch_response(edges, discrete=False))
    np.testing.assert_allclose(gains, 1 / math.sqrt(2), rtol=1e-12)
    assert edges[1] - edges[0] == pytest.approx(1000.0, rel=1e-12)
    with pytest.raises(ControlError, match="depth"):
        notch_damping_from_depth_width(1.2, 1000.0, 2640.0)


# ----------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"kp": math.nan}, "kp"),
        ({"ki": math.inf}, "ki"),
        ({"kp": -1.0}, "kp"),
        ({"ki": -0.1}, "ki"),
        ({"kp": "1.0"}, "kp"),
        ({"kp": True}, "kp"),
        ({"dt": 0.0}, "dt"),
        ({"dt": math.nan}, "dt"),
        ({"notch_frequency": 0.95 * math.pi / DT}, "notch_frequency"),
        ({"notch_frequency": 2 * math.pi / DT}, "notch_frequency"),
        ({"notch_frequency": -5.0}, "notch_frequency"),
        ({"lowpass_frequency": 20000.0}, "lowpass_frequency"),
        ({"lowpass_frequency": math.nan}, "lowpass_frequency"),
        ({"notch_pole_damping": 0.0}, "notch_pole_damping"),
        ({"notch_zero_damping": -0.01}, "notch_zero_damping"),
        ({"notch_zero_damping": 0.6}, "notch_zero_damping"),
        ({"lowpass_damping": 0.0}, "lowpass_damping"),
        ({"u_clamp_min": 1.0, "u_clamp_max": -1.0}, "u_clamp_min < u_clamp_max"),
        ({"u_clamp_min": 2.0, "u_clamp_max": 2.0}, "u_clamp_min < u_clamp_max"),
        ({"u_clamp_max": math.nan}, "u_clamp_max"),
        ({"antiwindup_strategy": "clamping"}, "antiwindup_strategy"),
        ({"tracking_time_constant": -1.0}, "tracking_time_constant"),
        ({"antiwindup_strategy": "back_calculation", "tracking_time_constant": 1e-4},
         "tracking_time_constant"),
        ({"prewarp": 1}, "prewarp"),
    ],
)
def test_design_validation_names_the_field(changes, field):
    fields = {"kp": 1.0, "ki": 10.0} | changes
    with pytest.raises(ControlError, match=field):
        ControllerDesign(**fields)


def test_valid_edge_cases_are_accepted():
    d = ControllerDesign(kp=0.0, ki=0.0, u_clamp_min=-math.inf, u_clamp_max=math.inf)
    assert d.notch_depth == pytest.approx(0.1)
    d = ControllerDesign(kp=np.float64(2.0), ki=np.int64(3), notch_zero_damping=0.0)
    assert isinstance(d.kp, float) and isinstance(d.ki, float)
    assert d.notch_response([2640.0])[0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ControlError, match="kp"):
        d.with_gains(-1.0, 1.0)
    with pytest.raises(ControlError, match="dt"):
        check_design_change(d, ControllerDesign(kp=1.0, ki=1.0, dt=1e-3))


def test_tracking_loop_check_matches_its_polynomial_boundary():
    # The check raises exactly where the root of z - 1 + (T/Tt) F(z) leaves the unit circle.
    def radius(tt: float) -> float:
        d = ControllerDesign(kp=1.0, ki=10.0)
        num = np.polymul(*[np.asarray(b) for b, _ in (d.notch_coefficients(),
                                                       d.lowpass_coefficients())])
        den = np.polymul(*[np.asarray(a) for _, a in (d.notch_coefficients(),
                                                       d.lowpass_coefficients())])
        poly = np.polyadd(np.polymul([1, -1], den), DT / tt * np.r_[0.0, num])
        return float(np.max(np.abs(np.roots(poly))))

    boundary = scipy.optimize.brentq(lambda tt: radius(tt) - 1.0, 1.5e-4, 1e-3)
    ok = ControllerDesign(kp=1.0, ki=10.0, antiwindup_strategy="back_calculation",
                          tracking_time_constant=1.01 * boundary)
    assert ok.tracking_loop_spectral_radius() < 1.0
    with pytest.raises(ControlError, match="tracking_time_constant"):
        ControllerDesign(kp=1.0, ki=10.0, antiwindup_strategy="back_calculation",
                         tracking_time_constant=0.99 * boundary)


# ------------------------------------------------------------------- realisation
def test_bumpless_gain_change_obeys_the_derived_bound():
    design = DESIGNS["paper"]
    rng = np.random.default_rng(1)
    e = 5.0 + 0.05 * rng.standard_normal(300)  # large, slowly varying error
    ks = 200
    ref = VelocityController(design)
    new = VelocityController(design)
    naive = VelocityController(design)
    for k in range(ks):
        ref.update(e[k])
        new.update(e[k])
        naive.update(e[k])
    kp2, ki2 = 120.0, 90.0
    new.set_gains(kp2, ki2)
    naive.set_gains(kp2, ki2, bumpless=False)
    u_ref, u_new, u_naive = ref.update(e[ks]), new.update(e[ks]), naive.update(e[ks])
    f0 = design.fixed_feedthrough
    dkp, dki = kp2 - design.kp, ki2 - design.ki
    exact = f0 * (dkp * (e[ks] - e[ks - 1]) + dki * DT / 2 * (e[ks] + e[ks - 1]))
    bound = f0 * (abs(dkp) * abs(e[ks] - e[ks - 1]) + abs(dki) * DT / 2 * abs(e[ks] + e[ks - 1]))
    assert u_new - u_ref == pytest.approx(exact, rel=1e-9, abs=1e-12)
    assert abs(u_new - u_ref) <= bound * (1 + 1e-9)
    naive_exact = f0 * (dkp * e[ks] + dki * DT / 2 * (e[ks] + e[ks - 1]))
    assert u_naive - u_ref == pytest.approx(naive_exact, rel=1e-9)
    assert abs(u_naive - u_ref) > 10 * abs(u_new - u_ref)
    # the step at the switch is no larger than an ordinary sample-to-sample step
    assert abs(u_new - ref.last_output) < 0.2 * abs(u_naive - u_ref)
    assert new.design.kp == kp2 and new.design.ki == ki2


def test_gain_change_while_clamped_with_back_calculation_keeps_bound():
    design = ControllerDesign(kp=74.9, ki=188.2, u_clamp_min=-30.0, u_clamp_max=30.0,
                              antiwindup_strategy="back_calculation", tracking_time_constant=0.01)
    e = 0.5 + 0.01 * np.arange(60)
    a, b = VelocityController(design), VelocityController(design)
    for v in e[:50]:
        a.update(v)
        b.update(v)
    assert a.saturated
    b.set_gains(10.0, 150.0)
    ua, ub = a.update(e[50]), b.update(e[50])
    f0 = design.fixed_feedthrough
    dkp, dki = 10.0 - 74.9, 150.0 - 188.2
    exact = f0 * (dkp * (e[50] - e[49]) + dki * DT / 2 * (e[50] + e[49]))
    dr = b.last_unsaturated_output - a.last_unsaturated_output
    assert dr == pytest.approx(exact, rel=1e-9)
    assert abs(ub - ua) <= abs(exact) + 1e-12


def test_conditional_integration_freezes_and_back_calculation_converges():
    kp, ki, umax, e = 2.0, 50.0, 1.0, 3.0  # kp e = 6 > umax: clamped from the first sample
    base = {"kp": kp, "ki": ki, "u_clamp_min": -umax, "u_clamp_max": umax}
    n = 4000
    none = VelocityController(ControllerDesign(**base))
    cond = VelocityController(ControllerDesign(**base,
                                               antiwindup_strategy="conditional_integration"))
    back = VelocityController(ControllerDesign(**base, antiwindup_strategy="back_calculation",
                                               tracking_time_constant=0.01))
    frozen = None
    for k in range(n):
        for c in (none, cond, back):
            u = c.update(e)
            if k >= 20:  # after the filters' rise (f0 * kp e < umax at the first samples)
                assert u == umax
        if k == 20:
            frozen = cond.integral_term
    # none: Tustin integral of a constant, ki T (k + 1/2)
    assert none.integral_term == pytest.approx(ki * DT * e * (n - 0.5), rel=1e-12)
    # conditional: never integrates while clamped and pushed further
    assert 0.0 < frozen <= ki * DT * e * 0.5  # only the first, unclamped sample integrated
    assert cond.integral_term == frozen
    # back-calculation equilibrium (F has unit DC gain): the increment ki T e balances
    # (T/Tt)(u - r), so r = umax + Tt ki e = kp e + i_k, and the stored term is i_k - ki T e
    assert back.integral_term == pytest.approx(umax + 0.01 * ki * e - kp * e - ki * DT * e,
                                               rel=1e-9)
    # automatic Tt = kp/ki gives i -> umax
    auto = VelocityController(ControllerDesign(**base, antiwindup_strategy="back_calculation"))
    for _ in range(n):
        auto.update(e)
    assert auto.design.effective_tracking_time_constant == pytest.approx(kp / ki)
    assert auto.integral_term == pytest.approx(umax - ki * DT * e, rel=1e-7)  # e^(-20) left


def test_conditional_integration_integrates_when_error_leaves_saturation():
    d = ControllerDesign(kp=0.1, ki=50.0, u_clamp_min=-1.0, u_clamp_max=1.0,
                         antiwindup_strategy="conditional_integration", notch_frequency=None,
                         lowpass_frequency=None)
    c = VelocityController(d)
    c.reset(output=1.5)  # integral term beyond the clamp
    u = c.update(-0.2)  # error drives the output back: integrate
    assert c.integral_term == pytest.approx(1.5 + 50.0 * DT / 2 * (-0.2), rel=1e-14)
    assert u == 1.0


def test_hold_cuts_the_held_interval_out_of_the_time_line():
    design = DESIGNS["paper"]
    rng = np.random.default_rng(2)
    e = rng.standard_normal(100)
    plain = VelocityController(design).run(e)
    ctrl = VelocityController(design)
    out = [ctrl.update(v) for v in e[:40]]
    ctrl.hold()
    assert ctrl.held
    held = [ctrl.update(v) for v in rng.standard_normal(25)]
    ctrl.release()
    out += [ctrl.update(v) for v in e[40:]]
    assert held == [0.0] * 25
    np.testing.assert_array_equal(np.array(out), plain)


def test_reset_to_output_is_a_steady_state():
    design = DESIGNS["paper"]
    ctrl = VelocityController(design)
    ctrl.run(np.linspace(0, 3, 50))
    ctrl.reset(output=0.37)
    np.testing.assert_allclose(ctrl.run(np.zeros(200)), 0.37, rtol=1e-13)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.run(np.zeros(5)), 0.0)


def test_set_design_with_new_filters_starts_them_in_steady_state():
    design = DESIGNS["paper"]
    ctrl = VelocityController(design)
    ctrl.reset(output=0.5)
    ctrl.set_design(ControllerDesign(kp=74.9, ki=188.2, notch_frequency=2000.0,
                                     lowpass_frequency=3000.0))
    np.testing.assert_allclose(ctrl.run(np.zeros(100)), 0.5, rtol=1e-13)
    with pytest.raises(ControlError, match="dt"):
        ctrl.set_design(ControllerDesign(kp=1.0, ki=1.0, dt=1e-3))


def test_non_finite_error_is_rejected_without_touching_the_state():
    ctrl = VelocityController(DESIGNS["paper"])
    ctrl.run(np.ones(10))
    before = (ctrl.integral_term, ctrl.last_output)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ControlError, match="finite"):
            ctrl.update(bad)
    assert (ctrl.integral_term, ctrl.last_output) == before
    assert ctrl.compute(2.0, 1.5) == VelocityController(DESIGNS["paper"]).run(
        np.r_[np.ones(10), 0.5])[-1]
