"""Tests of the FRF file (NPZ + JSON metadata): round trip and rejection of malformed files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flexarm_ros.errors import IdentificationError
from flexarm_ros.io import FRF_FILE_FORMAT, FrfData, FrfFlag, load_frf, save_frf

FS = 5000.0
N = 1000


def _data() -> FrfData:
    lines = np.arange(2, 42)
    omega = 2 * np.pi * lines * FS / N
    s = 1j * omega
    frf = np.vstack([1.0 / (0.065 * s), s / (s**2 + 40 * s + 300.0**2)])
    variance = 1e-4 * np.abs(frf) ** 2
    flags = np.zeros(frf.shape, dtype=np.int64)
    flags[:, 7] = FrfFlag.NO_EXCITATION
    flags[1, 9] = FrfFlag.LOW_INPUT_SNR
    frf[:, 7] = np.nan
    variance[:, 7] = np.nan
    return FrfData(
        omega=omega, frf=frf, variance=variance, periods=8, sample_rate=FS,
        input_name="torque", output_names=("motor_velocity", "arm_acceleration"),
        input_unit="N m", output_units=("rad/s", "m/s^2"), load_position=0.19, lines=lines,
        period_samples=N, flags=flags, metadata={"excitation": {"rms": 0.5}},
    )


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    data = _data()
    path = save_frf(tmp_path / "sub" / "frf.npz", data)
    back = load_frf(path)
    np.testing.assert_array_equal(back.omega, data.omega)
    np.testing.assert_array_equal(back.frf, data.frf)
    np.testing.assert_array_equal(back.variance, data.variance)
    np.testing.assert_array_equal(back.flags, data.flags)
    np.testing.assert_array_equal(back.lines, data.lines)
    assert back.periods == 8
    assert back.sample_rate == FS
    assert back.output_names == ("motor_velocity", "arm_acceleration")
    assert back.output_units == ("rad/s", "m/s^2")
    assert back.input_name == "torque"
    assert back.input_unit == "N m"
    assert back.load_position == 0.19
    assert back.period_samples == N
    assert back.metadata == {"excitation": {"rms": 0.5}}
    assert not np.any(back.valid[:, 7])
    assert np.sum(~back.valid) == 2
    sub = back.select(["arm_acceleration"])
    np.testing.assert_array_equal(sub.frf[0], data.frf[1])
    with np.load(path) as raw:
        meta = json.loads(str(raw["metadata"]))
    assert meta["format"] == FRF_FILE_FORMAT
    assert meta["version"] == 1


def _write(path: Path, data: FrfData, *, drop: str | None = None,
           arrays: dict[str, Any] | None = None, meta: dict[str, Any] | None = None,
           meta_text: str | None = None) -> Path:
    content = data.to_arrays()
    stored = json.loads(str(content["metadata"]))
    stored.update(meta or {})
    content["metadata"] = np.array(meta_text if meta_text is not None else json.dumps(stored))
    content.update(arrays or {})
    if drop is not None:
        del content[drop]
    with path.open("wb") as fh:
        np.savez(fh, **content)
    return path


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"drop": "variance"}, "lacks the required array\\(s\\) \\['variance'\\]"),
        ({"drop": "metadata"}, "lacks the required array"),
        ({"meta_text": "{not json"}, "metadata that is not JSON"),
        ({"meta_text": "[1, 2]"}, "not a JSON object"),
        ({"meta": {"format": "flexarm_ros.plant"}}, "has format 'flexarm_ros.plant'"),
        ({"meta": {"version": 7}}, "has version 7"),
        ({"meta": {"periods": 0}}, "periods must be a positive integer"),
        ({"meta": {"sample_rate": -1.0}}, "sample_rate must be a positive"),
        ({"meta": {"sample_rate": 100.0}}, "Nyquist"),
        ({"meta": {"output_names": ["a"]}}, "output_names needs 2 names"),
        ({"meta": {"period_samples": 999}}, "does not match 2 pi lines"),
        ({"arrays": {"frf": np.zeros((2, 39), complex)}}, "frf expected shape \\(p, 40\\)"),
        ({"arrays": {"frf": np.zeros((2, 40))}}, "must be complex"),
        ({"arrays": {"variance": -np.ones((2, 40))}}, "variance must be non-negative"),
        ({"arrays": {"omega": np.linspace(10, 1, 40)}}, "strictly increasing"),
        ({"arrays": {"flags": np.zeros((2, 40), dtype=np.int64)}},
         "non-finite value at output 0, line 7"),
        ({"arrays": {"flags": np.full((2, 40), 64, dtype=np.int64)}}, "not FrfFlag values"),
        ({"arrays": {"lines": np.arange(40)}}, "does not match 2 pi lines"),
    ],
)
def test_malformed_files_are_rejected_with_the_problem_named(
    tmp_path: Path, change: dict[str, Any], match: str
) -> None:
    path = _write(tmp_path / "bad.npz", _data(), **change)
    with pytest.raises(IdentificationError, match=match) as info:
        load_frf(path)
    assert str(path) in str(info.value)


def test_missing_and_non_npz_files_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(IdentificationError, match="does not exist"):
        load_frf(tmp_path / "none.npz")
    text = tmp_path / "frf.npz"
    text.write_text("omega,frf\n1,2\n")
    with pytest.raises(IdentificationError, match="not a readable NPZ archive"):
        load_frf(text)


def test_frf_estimate_to_file_and_fit(tmp_path: Path) -> None:
    from flexarm_ros.ident import design_multisine, estimate_frf, fit_frf

    design = design_multisine(sample_rate=FS, period_samples=N, band_hz=(5.0, 400.0),
                              phases="schroeder")
    w0, zeta, g = 2 * np.pi * 120.0, 0.02, 30.0
    # A mode g / (s^2 + 2 zeta w0 s + w0^2) discretised with ZOH by scipy.
    from scipy.signal import cont2discrete, dlsim

    a = np.array([[0.0, 1.0], [-(w0**2), -2 * zeta * w0]])
    ad, bd, cd, dd, _ = cont2discrete((a, np.array([[0.0], [g]]), np.array([[1.0, 0.0]]),
                                       np.zeros((1, 1))), 1.0 / FS,
                                      method="zoh")
    u = np.tile(design.samples(), 30)
    _, y, _ = dlsim((ad, bd, cd, dd, 1.0 / FS), u)
    est = estimate_frf(u, y[:, 0], design=design, transient_periods=25,
                       output_names=["arm_displacement"])
    path = save_frf(tmp_path / "frf.npz", est.to_frf_data(load_position=0.185, input_unit="N m",
                                                         output_units=("m",)))
    loaded = load_frf(path)
    assert loaded.load_position == 0.185
    assert loaded.metadata["transient_periods"] == 25
    np.testing.assert_array_equal(loaded.frf, est.frf)
    fit = fit_frf(loaded, order=2, domain="z", weighting="relative")
    assert fit.modes.natural_frequency[0] == pytest.approx(w0, rel=1e-8)
    assert fit.modes.damping[0] == pytest.approx(zeta, rel=1e-7)
    assert fit.plant is not None
    assert fit.plant.output_units == ("m",)


def _grid_frf(omega: np.ndarray, *, periods: int, load: float | None = 0.19) -> FrfData:
    frf = np.vstack([1.0 / (1j * omega), 2.0 / (1j * omega)])
    return FrfData(omega=omega, frf=frf, variance=np.abs(frf) ** 2 * 1e-4, periods=periods,
                   sample_rate=5000.0, output_names=("motor_velocity", "arm_acceleration"),
                   output_units=("rad/s", "m/s^2"), load_position=load,
                   metadata={"experiment": {"run": periods}})


def test_merge_adds_the_low_frequency_lines_below_the_main_band() -> None:
    from flexarm_ros.io.frf_file import merge_frf

    main = _grid_frf(4.0 * np.pi * np.arange(1, 11), periods=4)  # 12.57 ... 125.7 rad/s
    low = _grid_frf(0.8 * np.pi * np.arange(1, 11), periods=2)  # 2.51 ... 25.1 rad/s
    merged = merge_frf(main, low)
    below = low.omega[low.omega < main.omega[0]]  # 2.51 ... 10.05: 4 lines
    np.testing.assert_array_equal(merged.omega, np.concatenate([below, main.omega]))
    np.testing.assert_array_equal(merged.frf[:, :4], low.frf[:, :4])
    np.testing.assert_array_equal(merged.frf[:, 4:], main.frf)  # the main lines are kept
    np.testing.assert_array_equal(merged.variance[:, 4:], main.variance)
    assert merged.periods == 2 and merged.lines is None and merged.load_position == 0.19
    assert [m["omega_min"] for m in merged.metadata["merged"]] == [main.omega[0], low.omega[0]]
    with pytest.raises(IdentificationError, match="different load positions"):
        merge_frf(main, _grid_frf(low.omega, periods=2, load=0.2))
    with pytest.raises(IdentificationError, match="at least one"):
        merge_frf()
