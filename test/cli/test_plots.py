"""Tests of the arrays that flexarm_ros.cli.plots draws (not of pixels)."""

from __future__ import annotations

import numpy as np
import pytest

from flexarm_ros.cli.plots import frf_panel_phases


def _lightly_damped(omega: np.ndarray) -> np.ndarray:
    """A collocated-like FRF: integrator, three lightly damped zero pairs below pole pairs."""
    s = 1j * omega
    h = 1.0 / s
    for wz, wp in ((230.0, 260.0), (1150.0, 1210.0), (3500.0, 3800.0)):
        h = h * (s**2 + 2 * 0.0005 * wz * s + wz**2) / (s**2 + 2 * 0.004 * wp * s + wp**2)
        h = h * wp**2 / wz**2
    return h * np.exp(-s * 3e-4)  # a delay: the phase falls over the band


@pytest.mark.parametrize("anchor_only", [True, False])
def test_model_and_measured_phase_differ_by_the_small_perturbation_at_every_line(anchor_only):
    rng = np.random.default_rng(3)
    lines = 2 * np.pi * 2.0 * np.arange(1, 700)  # 2 Hz grid to 1398 Hz, coarse near the zeros
    measured = _lightly_damped(lines) * (1 + 0.05 * (rng.standard_normal(lines.size)
                                                      + 1j * rng.standard_normal(lines.size)))
    dense = np.unique(np.concatenate([np.geomspace(lines[0], lines[-1], 4000), lines]))
    at_lines = np.searchsorted(dense, lines)
    perturbation = np.exp(1j * np.radians(20.0) * np.sin(dense / 300.0)) * 1.05
    curves = {"rom": _lightly_damped(dense) * perturbation}
    if not anchor_only:
        curves["fit"] = _lightly_damped(dense) * np.conj(perturbation)
    ph_meas, ph = frf_panel_phases(lines, measured, dense, curves)
    assert ph_meas.shape == lines.shape
    for name, values in ph.items():
        assert values.shape == dense.shape
        diff = values[at_lines] - ph_meas
        # the true difference: the perturbation (<= 20 deg) and the noise (5 %: < 15 deg)
        assert np.max(np.abs(diff)) < 35.0, (name, float(np.max(np.abs(diff))))
        # the plotted phase is the phase of the complex value (whole turns only)
        turns = (values - np.degrees(np.angle(curves[name]))) / 360.0
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    turns = (ph_meas - np.degrees(np.angle(measured))) / 360.0
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    # and the panel's curves stay together: the measured curve starts at its principal value
    assert abs(ph_meas[0] - np.degrees(np.angle(measured[0]))) < 1e-9


def test_measured_phase_alone_is_unwrapped_along_the_lines():
    lines = np.linspace(10.0, 1000.0, 200)
    measured = np.exp(-1j * lines * 0.01)  # a pure delay: -573 deg at the last line
    ph_meas, ph = frf_panel_phases(lines, measured, lines, {})
    assert ph == {}
    np.testing.assert_allclose(ph_meas, -np.degrees(lines * 0.01), atol=1e-9)
