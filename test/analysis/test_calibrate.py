"""Tests of flexarm_ros.analysis.calibrate: the weighted least-squares ROM update."""

from __future__ import annotations

import numpy as np
import pytest

from flexarm_ros.analysis import calibrate, discrete_response, load_models, rom_from_plant
from flexarm_ros.errors import IdentificationError, PlantFileError
from flexarm_ros.ident import FrfData, design_multisine
from flexarm_ros.model import ModalData, build_family, build_rom, load_plant, save_plant

FS = 5000.0
OUTPUTS = ("motor_velocity", "arm_acceleration")
REL_NOISE = 2e-3  # relative standard deviation of every FRF line


@pytest.fixture(scope="module")
def models():
    return load_models()


@pytest.fixture(scope="module")
def lines():
    return design_multisine(sample_rate=FS, band_hz=(5.0, 500.0), period_samples=1000).omega


def measured_frf(plant, omega, *, seed: int, position: float | None = 0.19) -> FrfData:
    """The sampled-data FRF of ``plant`` with complex Gaussian noise of known variance."""
    p = discrete_response(plant, omega, FS, outputs=OUTPUTS)
    sigma = REL_NOISE * np.abs(p)
    rng = np.random.default_rng(seed)
    noise = sigma / np.sqrt(2) * (rng.standard_normal(p.shape) + 1j * rng.standard_normal(p.shape))
    return FrfData(omega=omega, frf=p + noise, variance=sigma**2, periods=10, sample_rate=FS,
                   output_names=OUTPUTS, output_units=("rad/s", "m/s^2"), load_position=position)


def perturbed(rom, *, frequency: float, damping: float):
    md = rom.modal
    omega = md.omega * frequency  # the rigid-body mode stays at 0
    modal = ModalData(omega, md.actuator, md.sensors, md.sensor_names, md.sensor_units,
                      dict(md.metadata))
    return build_rom(modal, damping=rom.damping * damping, actuator=rom.actuator,
                     kept=tuple(range(md.n_modes)))


def test_rom_from_plant_rebuilds_the_rom_exactly(models, tmp_path):
    rom = models.family.at(0.19)
    path = save_plant(tmp_path / "rom.npz", rom.plant)
    back = rom_from_plant(load_plant(path))
    np.testing.assert_allclose(back.modal.omega, rom.modal.omega, rtol=1e-15)
    np.testing.assert_allclose(back.damping, rom.damping, rtol=1e-15)
    np.testing.assert_allclose(back.modal.sensors, rom.modal.sensors, rtol=1e-9, atol=1e-14)
    again = build_rom(back.modal, damping=back.damping, actuator=back.actuator,
                      kept=tuple(range(back.modal.n_modes))).plant
    for name in "ABCD":
        np.testing.assert_allclose(getattr(again, name), getattr(rom.plant, name), rtol=1e-12,
                                   atol=1e-12)


def test_rom_from_plant_refuses_a_plant_of_another_layout(models):
    with pytest.raises(PlantFileError, match="not a ROM plant"):
        rom_from_plant(models.analytical_at(0.19))


def test_calibration_recovers_frequencies_and_damping_of_a_perturbed_rom(models, lines,
                                                                          tmp_path):
    truth = models.family.at(0.19)
    start = perturbed(truth, frequency=1.03, damping=1.5)  # +3 % and +50 % on every mode
    rom = rom_from_plant(load_plant(save_plant(tmp_path / "start.npz", start.plant)))
    frf = measured_frf(truth.plant, lines, seed=3)
    result = calibrate([frf], rom=rom)
    assert result.success
    assert result.modes == (1, 2, 3)  # the flexible modes below 1.1 x the highest line
    assert result.initial_reduced_chi2 > 1e4
    # the modes above the band stay 3 % off, so the fit does not reach the noise level
    assert result.reduced_chi2 < 10
    for mode in (1, 2):
        w = result.parameter(f"mode{mode}.natural_frequency")
        z = result.parameter(f"mode{mode}.damping")
        w_true, z_true = truth.modal.omega[mode], truth.damping[mode]
        assert w.initial == pytest.approx(1.03 * w_true, rel=1e-12)
        assert abs(w.value / w_true - 1) < 1e-3
        assert abs(z.value / z_true - 1) < 0.05
        # the one-sigma uncertainties cover the errors (3 sigma)
        assert abs(w.value - w_true) < 3 * w.std
        assert abs(z.value - z_true) < 3 * z.std
        assert 0 < w.std < 1e-3 * w_true and 0 < z.std < 0.05 * z_true
    new = result.roms[0]
    np.testing.assert_allclose(new.modal.omega[[1, 2]], [
        result.parameter("mode1.natural_frequency").value,
        result.parameter("mode2.natural_frequency").value], rtol=1e-12)
    assert new.modal.omega[4] == start.modal.omega[4]  # modes outside the band are kept


def test_calibrating_the_modes_in_band_of_an_exact_model_returns_it(models, lines):
    truth = models.family.at(0.19)
    frf = measured_frf(truth.plant, lines, seed=5)
    result = calibrate([frf], rom=perturbed(truth, frequency=1.0, damping=1.5), modes=2)
    assert result.modes == (1, 2)
    for mode in (1, 2):
        w = result.parameter(f"mode{mode}.natural_frequency")
        assert abs(w.value - truth.modal.omega[mode]) < 4 * w.std


def test_stiffness_scale_of_the_analytical_model_is_recovered(models, lines):
    kappa = 1.06
    arm = models.arm.replace(flexural_rigidity=models.arm.flexural_rigidity * kappa,
                             coupling_stiffness=models.arm.coupling_stiffness * kappa)
    stiff = build_family(arm, damping=0.015).at(0.19)
    frf = measured_frf(stiff.plant, lines, seed=7)
    result = calibrate([frf], family=models.family, arm=models.arm, scale="stiffness")
    scale = result.parameter("stiffness_scale")
    assert abs(scale.value - kappa) < 1e-3 and abs(scale.value - kappa) < 3 * scale.std
    assert result.reduced_chi2 < 1.5  # one factor explains every mode: the noise level
    # all frequencies of a beam scale with sqrt(kappa)
    w1 = result.parameter("mode1.natural_frequency")
    assert w1.value == pytest.approx(np.sqrt(kappa) * w1.initial, rel=1e-3)


def test_family_calibration_shares_the_corrections_over_load_positions(models, lines):
    frfs = []
    truths = {}
    for k, pos in enumerate((0.18, 0.2)):
        truth = perturbed(models.family.at(pos), frequency=0.98, damping=1.0)
        truths[pos] = truth
        frfs.append(measured_frf(truth.plant, lines, seed=11 + k, position=pos))
    result = calibrate(frfs, family=models.family)
    assert result.positions == (0.18, 0.2) and result.model_of == (0, 1)
    for pos, truth in truths.items():
        for mode in (1, 2):
            w = result.parameter(f"mode{mode}.natural_frequency", position=pos)
            assert w.position == pos
            assert abs(w.value / truth.modal.omega[mode] - 1) < 1e-3
            assert abs(w.value - truth.modal.omega[mode]) < 3 * w.std


@pytest.mark.parametrize(("kwargs", "match"), [
    ({}, "exactly one of rom and family"),
    ({"rom": "ROM", "scale": "stiffness"}, "needs family= and arm="),
    ({"rom": "ROM", "scale": "length"}, "scale must be"),
    ({"rom": "ROM", "modes": 40}, "modes must be 1..11"),
    ({"rom": "ROM", "domain": "w"}, "domain must be"),
])
def test_invalid_options_are_refused(models, lines, kwargs, match):
    rom = models.family.at(0.19)
    kwargs = {k: (rom if v == "ROM" else v) for k, v in kwargs.items()}
    frf = measured_frf(rom.plant, lines, seed=1)
    with pytest.raises(IdentificationError, match=match):
        calibrate([frf], **kwargs)


def test_family_calibration_needs_load_positions(models, lines):
    frf = measured_frf(models.family.at(0.19).plant, lines, seed=2, position=None)
    with pytest.raises(IdentificationError, match="without load_position"):
        calibrate([frf], family=models.family)
