"""Tests of the rational s- and z-domain fits, eqs. (29)-(32), on models whose truth is known."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from _arm_system import (
    MODE_HZ,
    MODE_ZETA,
    SAMPLE_RATE,
    arm_plant,
    discrete_arm,
    discrete_response,
    true_poles,
)

from flexarm_ros.errors import IdentificationError
from flexarm_ros.ident import (
    FrfEstimate,
    design_multisine,
    estimate_frf,
    fit_frf,
    fit_rational,
    scan_orders,
)
from flexarm_ros.model.plant import Plant, load_plant, save_plant
from flexarm_ros.sim.discrete import DiscretePlant

OMEGA = 2 * np.pi * 2.5 * np.arange(1, 1000)  # 999 lines, 2.5 Hz grid up to 2497.5 Hz


def _worst_pole_error(estimated: np.ndarray, truth: np.ndarray) -> float:
    """Largest relative distance from a true pole to the nearest estimate (1 rad/s floor)."""
    est = np.asarray(estimated, dtype=complex)
    assert est.size == truth.size
    errors = [np.min(np.abs(est - t)) / max(abs(t), 1.0) for t in truth]
    return float(max(errors))


def test_s_domain_fit_recovers_the_poles_of_a_25_state_model() -> None:
    plant = arm_plant(11)
    data = plant.frequency_response(OMEGA)[:, 0, :]  # continuous response, 2 outputs
    fit = fit_rational(OMEGA, data, order=25, integrators=1, output_names=plant.output_names,
                       input_name="torque")
    assert _worst_pole_error(fit.poles, true_poles()) < 1e-6
    assert fit.poles[0] == 0.0  # the imposed rigid-body pole is exact
    # The state-space result reproduces the data.
    assert isinstance(fit.plant, Plant)
    assert fit.plant.n_states == 25
    response = fit.plant.frequency_response(OMEGA)[:, 0, :]
    assert np.max(np.abs(response - data) / np.abs(data)) < 1e-8
    np.testing.assert_allclose(fit.frequency_response(OMEGA), response, rtol=1e-10)
    # Modal parameters.
    wn = 2 * np.pi * MODE_HZ
    for w_true, z_true in zip(wn, MODE_ZETA, strict=True):
        i = int(np.argmin(np.abs(fit.modes.natural_frequency - w_true)))
        assert fit.modes.natural_frequency[i] == pytest.approx(w_true, rel=1e-6)
        assert fit.modes.damping[i] == pytest.approx(z_true, rel=1e-6)


def test_z_domain_fit_recovers_the_poles_of_the_zoh_model() -> None:
    dplant = discrete_arm(11)
    data = discrete_response(dplant, OMEGA)
    fit = fit_rational(OMEGA, data, order=25, integrators=1, domain="z",
                       sample_rate=SAMPLE_RATE)
    truth_z = np.linalg.eigvals(dplant.Ad)
    assert _worst_pole_error(fit.poles, truth_z) < 1e-6
    assert _worst_pole_error(fit.continuous_poles, true_poles()) < 1e-6
    assert fit.poles[0] == 1.0
    assert fit.discrete is not None
    np.testing.assert_allclose(fit.discrete.frequency_response(OMEGA), data, rtol=1e-8)
    # The continuous plant is the exact inverse ZOH: discretising it gives the data back.
    assert fit.plant is not None
    assert _worst_pole_error(fit.plant.poles(), true_poles()) < 1e-6
    back = DiscretePlant(fit.plant, 1.0 / SAMPLE_RATE).frequency_response(OMEGA)[:, 0, :]
    assert np.max(np.abs(back - data) / np.abs(data)) < 1e-8


def test_single_mode_modal_parameters_match_closed_form() -> None:
    # P(s) = 1/(J s) + g s / (s^2 + 2 zeta w s + w^2), a rigid body plus one mode (velocity).
    j_tot, g, w0, zeta = 0.05, 12.0, 2 * np.pi * 200.0, 0.02
    s = 1j * OMEGA[:400]
    data = 1.0 / (j_tot * s) + g * s / (s**2 + 2 * zeta * w0 * s + w0**2)
    fit = fit_rational(OMEGA[:400], data, order=3, integrators=1)
    modes = fit.modes
    assert modes.natural_frequency[0] == pytest.approx(w0, rel=1e-10)
    assert modes.damping[0] == pytest.approx(zeta, rel=1e-9)
    b1, b0 = modes.numerator[0, 0]
    assert b1 == pytest.approx(g, rel=1e-9)
    assert abs(b0) < 1e-8 * g * w0
    assert modes.peak_gain[0, 0] == pytest.approx(g / (2 * zeta * w0), rel=1e-9)
    assert fit.integrator_residues[0, 0] == pytest.approx(1.0 / j_tot, rel=1e-10)


@functools.lru_cache(maxsize=1)
def _noisy_estimate() -> FrfEstimate:
    """FRF of the 25-state plant from a simulated experiment with sensor noise."""
    design = design_multisine(sample_rate=SAMPLE_RATE, period_samples=2000,
                              band_hz=(2.5, 2497.5), rms=1.0)
    transient, periods = 10, 8
    u = np.tile(design.samples(), transient + periods)
    y = discrete_arm(11).simulate(u, x0=np.zeros(25))
    rng = np.random.default_rng(7)
    y = y + rng.standard_normal(y.shape) * np.array([1e-3, 0.2])
    return estimate_frf(u, y.T, design=design, transient_periods=transient,
                        output_names=("motor_velocity", "arm_acceleration"))


def test_noisy_fit_resonances_and_damping() -> None:
    est = _noisy_estimate()
    fit = fit_frf(est, order=25, integrators=1, domain="z")
    assert fit.refined
    # The residuals are at the noise level (the variance is estimated from M = 8 periods,
    # so E[reduced chi^2] = (M - 1) / (M - 2) = 1.17).
    assert 0.9 < fit.reduced_chi2 < 1.5
    for k in range(2):
        w_true = 2 * np.pi * MODE_HZ[k]
        i = int(np.argmin(np.abs(fit.modes.natural_frequency - w_true)))
        wn, zeta = fit.modes.natural_frequency[i], fit.modes.damping[i]
        assert abs(wn - w_true) / w_true < 0.005
        assert abs(zeta - MODE_ZETA[k]) / MODE_ZETA[k] < 0.10
        # The LM uncertainty is consistent with the actual error.
        assert abs(wn - w_true) < 5 * fit.modes.natural_frequency_std[i]
        assert abs(zeta - MODE_ZETA[k]) < 5 * fit.modes.damping_std[i]
        assert fit.modes.damping_std[i] < 0.05 * zeta


def test_noisy_fit_of_the_velocity_output_alone() -> None:
    est = _noisy_estimate()
    fit = fit_frf(est, order=25, integrators=1, domain="z", outputs=["motor_velocity"])
    assert fit.output_names == ("motor_velocity",)
    w_true = 2 * np.pi * MODE_HZ[0]
    i = int(np.argmin(np.abs(fit.modes.natural_frequency - w_true)))
    assert abs(fit.modes.natural_frequency[i] - w_true) / w_true < 0.005


def test_order_scan_shows_the_true_order() -> None:
    est = _noisy_estimate()
    low = est.omega < 2 * np.pi * 600  # rigid body + 4 modes + part of the 5th
    entries = scan_orders(est.omega[low], est.frf[:, low], variance=est.variance[:, low],
                          orders=[5, 9, 11], integrators=1, domain="z",
                          sample_rate=SAMPLE_RATE)
    chi2 = {e.order: e.reduced_chi2 for e in entries}
    assert chi2[5] > 20 * chi2[11]
    assert chi2[11] < 2.0
    assert all(e.n_parameters > 0 for e in entries)


def test_fitted_plant_survives_save_and_load(tmp_path) -> None:
    plant = arm_plant(3)
    data = plant.frequency_response(OMEGA[:300])[:, 0, :]
    fit = fit_rational(OMEGA[:300], data, order=9, integrators=1,
                       output_names=plant.output_names, output_units=plant.output_units,
                       input_unit="N m")
    path = save_plant(tmp_path / "fit.npz", fit.plant)
    loaded = load_plant(path)
    assert loaded.output_names == plant.output_names
    assert loaded.output_units == ("rad/s", "m/s^2")
    assert loaded.metadata["source"] == "flexarm_ros.ident.fit"
    np.testing.assert_allclose(loaded.frequency_response(OMEGA[:300])[:, 0, :], data, rtol=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"order": 0}, "order must be an integer"),
        ({"order": 4, "integrators": 5}, "exceeds order"),
        ({"order": 4, "domain": "w"}, "domain must be"),
        ({"order": 4, "domain": "z"}, "needs a positive sample_rate"),
        ({"order": 4, "domain": "z", "sample_rate": 400.0}, "Nyquist"),
        ({"order": 4, "weighting": "variance"}, "needs the FRF variance"),
        ({"order": 4, "weighting": "other"}, "weighting must be"),
        ({"order": 400}, "cannot determine"),
    ],
)
def test_invalid_fit_options_raise(kwargs: dict, match: str) -> None:
    w = OMEGA[:100]
    data = 1.0 / (1j * w) + 0j
    with pytest.raises(IdentificationError, match=match):
        fit_rational(w, data, **kwargs)


def test_invalid_fit_data_raise() -> None:
    w = OMEGA[:50]
    data = 1.0 / (1j * w)
    bad = data.copy()
    bad[3] = np.nan
    with pytest.raises(IdentificationError, match="non-finite value"):
        fit_rational(w, bad, order=2)
    # Flagged lines are skipped instead.
    valid = np.ones(w.size, dtype=bool)
    valid[3] = False
    fit = fit_rational(w, bad, order=1, integrators=1, valid=valid)
    assert np.isnan(fit.residuals[0, 3])
    assert fit.integrator_residues[0, 0] == pytest.approx(1.0, rel=1e-10)
    with pytest.raises(IdentificationError, match="strictly increasing"):
        fit_rational(w[::-1], data, order=2)
    with pytest.raises(IdentificationError, match="frf expected shape"):
        fit_rational(w, data[:-1], order=2)
