"""Tests of the multisine excitation design, eq. (20)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexarm_ros.errors import IdentificationError
from flexarm_ros.ident import (
    MultisineDesign,
    crest_factor,
    design_multisine,
    schroeder_phases,
    select_lines,
)

FS = 5000.0


def test_grid_and_lines_follow_sample_rate_and_period() -> None:
    design = design_multisine(sample_rate=FS, period_samples=2000, band_hz=(10.0, 500.0),
                              phases="schroeder")
    assert design.frequency_resolution_hz == pytest.approx(2.5, rel=1e-15)
    assert design.period == pytest.approx(0.4, rel=1e-15)
    np.testing.assert_array_equal(design.line_array, np.arange(4, 201))
    np.testing.assert_allclose(design.omega, 2 * np.pi * 2.5 * np.arange(4, 201), rtol=1e-15)
    # A period given in seconds is converted to samples.
    by_time = design_multisine(sample_rate=FS, period=0.4, band_hz=(10.0, 500.0),
                               phases="schroeder")
    assert by_time.period_samples == 2000


def test_samples_equal_the_sum_of_cosines_of_eq_20() -> None:
    design = design_multisine(sample_rate=FS, period_samples=1000, band_hz=(5.0, 800.0),
                              spacing="log", lines_per_decade=20, phases="random", seed=4,
                              rms=0.7)
    n = np.arange(design.period_samples)
    direct = sum(
        a * np.cos(2 * np.pi * line * n / design.period_samples + ph)
        for line, a, ph in zip(design.lines, design.amplitudes, design.phases, strict=True)
    )
    np.testing.assert_allclose(design.samples(), direct, atol=1e-12)
    # Periodic sample at arbitrary integer index k.
    for k in (0, 17, 999, 1000, 123_457, -3):
        assert design.sample(k) == pytest.approx(direct[k % 1000], abs=1e-12)
    np.testing.assert_array_equal(design.samples_at(np.array([5, 1005, 2005])),
                                  np.full(3, design.sample(5)))
    # The DFT of one period holds exactly the amplitudes at the lines and nothing elsewhere.
    spec = np.fft.rfft(design.samples()) * 2 / design.period_samples
    np.testing.assert_allclose(np.abs(spec[design.line_array]), design.amplitudes, rtol=1e-12)
    others = np.delete(np.abs(spec), design.line_array)
    assert np.max(others) < 1e-13


def test_crest_factor_of_200_flat_lines_is_at_most_1_5() -> None:
    design = design_multisine(sample_rate=FS, period_samples=2000, band_hz=(2.5, 500.0),
                              rms=1.0)
    schroeder = design_multisine(sample_rate=FS, period_samples=2000, band_hz=(2.5, 500.0),
                                 phases="schroeder", rms=1.0)
    assert len(design.lines) == 200
    np.testing.assert_allclose(design.amplitudes, design.amplitudes[0], rtol=1e-12)  # flat
    assert design.crest_factor <= 1.5
    assert design.crest_factor < schroeder.crest_factor
    # The reported value is the crest factor of the samples.
    assert design.crest_factor == pytest.approx(crest_factor(design.samples()), rel=1e-12)
    # Schroeder's flat-spectrum closed form phi_k = -pi k (k - 1) / L.
    k = np.arange(1, 201)
    expected = np.mod(-np.pi * k * (k - 1) / 200, 2 * np.pi)
    diff = np.angle(np.exp(1j * (schroeder_phases(np.ones(200)) - expected)))
    assert np.max(np.abs(diff)) < 1e-9


def test_scaling_to_rms_and_peak_limits() -> None:
    kwargs = {"sample_rate": FS, "period_samples": 1000, "band_hz": (5.0, 1000.0),
              "phases": "schroeder"}
    by_rms = design_multisine(rms=0.3, **kwargs)
    x = by_rms.samples()
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.3, rel=1e-12)
    by_peak = design_multisine(peak=2.0, **kwargs)
    assert np.max(np.abs(by_peak.samples())) == pytest.approx(2.0, rel=1e-12)
    # Both limits: the tighter one is met, the other respected.
    both = design_multisine(rms=1.0, peak=1.2, **kwargs)
    xb = both.samples()
    assert np.max(np.abs(xb)) == pytest.approx(1.2, rel=1e-12)
    assert np.sqrt(np.mean(xb**2)) < 1.0
    rescaled = by_rms.scaled(peak=0.5)
    assert rescaled.peak == pytest.approx(0.5, rel=1e-12)
    assert rescaled.crest_factor == pytest.approx(by_rms.crest_factor, rel=1e-12)


def test_odd_and_random_odd_designs_leave_detection_lines() -> None:
    lines, det = select_lines(sample_rate=FS, period_samples=1000, band_hz=(5.0, 500.0),
                              spacing="odd")
    assert np.all(lines % 2 == 1)
    np.testing.assert_array_equal(det, np.arange(2, 101, 2))
    rl, rdet = select_lines(sample_rate=FS, period_samples=1000, band_hz=(5.0, 500.0),
                            spacing="random_odd", group_size=3, seed=1)
    odd = np.arange(1, 101, 2)
    assert np.all(rl % 2 == 1)
    # Exactly one odd line per complete group of three is left out.
    for start in range(0, odd.size - 2, 3):
        group = odd[start : start + 3]
        assert np.isin(group, rl).sum() == 2
    assert set(rdet) == set(np.setdiff1d(np.arange(1, 101), rl))
    design = design_multisine(sample_rate=FS, period_samples=1000, band_hz=(5.0, 500.0),
                              spacing="random_odd", seed=1, phases="schroeder")
    assert design.detection_lines == tuple(int(v) for v in rdet)
    log_lines, _ = select_lines(sample_rate=FS, period_samples=5000, band_hz=(1.0, 1000.0),
                                spacing="log", lines_per_decade=10)
    ratios = np.diff(np.log10(log_lines[log_lines > 20]))
    assert np.all(ratios < 0.2)
    assert np.all(ratios > 0.05)


def test_json_round_trip_is_exact() -> None:
    design = design_multisine(sample_rate=FS, period_samples=1000, band_hz=(5.0, 600.0),
                              spacing="random_odd", seed=3, rms=0.4, signal_name="velocity",
                              unit="rad/s")
    text = design.to_json()
    back = MultisineDesign.from_json(text)
    assert back == design
    np.testing.assert_array_equal(back.samples(), design.samples())
    assert json.loads(text)["format"] == "flexarm_ros.multisine"


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"lines": [3, 2, 5]}, "strictly increasing"),
        ({"lines": [0, 2, 5]}, "DC"),
        ({"lines": [1, 2, 500]}, "Nyquist"),
        ({"crest_factor": 1.0}, "does not match"),
        ({"format": "other"}, "Not a multisine design"),
        ({"amplitudes": [1.0, 0.0, 1.0]}, "positive finite amplitude"),
    ],
)
def test_malformed_json_is_rejected(change: dict, match: str) -> None:
    design = design_multisine(sample_rate=FS, period_samples=1000, band_hz=(5.0, 15.0),
                              phases="schroeder")
    data = design.to_dict()
    data.update(change)
    with pytest.raises(IdentificationError, match=match):
        MultisineDesign.from_dict(data)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"band_hz": (10.0, 2600.0), "period_samples": 1000}, "Nyquist"),
        ({"band_hz": (10.0, 2500.0), "period_samples": 1000}, "Nyquist"),
        ({"band_hz": (10.0, 100.0), "period": 0.10003}, "not an integer number of samples"),
        ({"band_hz": (10.0, 100.0), "period_samples": 1000.5}, "integer number of samples"),
        ({"band_hz": (1.0, 2.0), "period_samples": 1000}, "contains no line"),
        ({"band_hz": (10.0, 100.0), "period_samples": 1000,
          "amplitude": lambda w: np.where(w > 2 * np.pi * 50, 1.0, 0.0)}, "no excitation energy"),
        ({"band_hz": (10.0, 100.0), "period_samples": 1000, "spacing": "cubic"}, "spacing"),
    ],
)
def test_invalid_designs_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(IdentificationError, match=match):
        design_multisine(sample_rate=FS, phases="schroeder", **kwargs)
