"""The bench arm's linearisation (flexarm_ros.multibody.linearization) and Ms on it.

- its FRF equals the FRF measured on a small-amplitude multibody time simulation (a multisine
  through the batch mode, estimated with flexarm_ros.ident);
- Ms of the demo's gains on the nominal arm equals Ms on the package's consistent ROM;
- Ms of the demo's gains on the bench arm at the five load positions.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.control.closed_loop import sensitivity_functions
from flexarm_ros.control.tuning import controller_design_from_parameters, family_plants
from flexarm_ros.ident.frf import estimate_frf
from flexarm_ros.ident.multisine import design_multisine
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.multibody import (
    BenchArmParameters,
    DriveParameters,
    MultibodyPlant,
    StageParameters,
    load_bench_arm,
)
from flexarm_ros.multibody.linearization import (
    bench_sensitivity_peaks,
    dense_grid,
    linearize,
    sensitivity_peak,
)

REPO = Path(__file__).resolve().parents[2]
POSITIONS = (0.18, 0.185, 0.19, 0.195, 0.2)


def _demo_design():
    """The demo's last gains with the filters of config/velocity_controller.yaml."""
    cfg = read_ros_parameters(REPO / "config" / "velocity_controller.yaml", "velocity_controller")
    cfg["gains"]["p"], cfg["gains"]["i"] = 0.0902, 0.269
    return controller_design_from_parameters(cfg)


def _linear_bench(elements: int, beta: float) -> BenchArmParameters:
    """The bench arm without its nonlinear drive/sensor effects (friction, ripple, encoder,
    noise, offsets, clipping); delay, current loop and flexible base stay."""
    bench = load_bench_arm(REPO / "config" / "bench_arm.yaml")
    drive = bench.drive.replace(
        coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0, ripple_amplitude=0.0,
        encoder_bits=0, encoder_offset=0.0, velocity_noise_std=0.0, accel_noise_std=0.0,
        accel_bias=0.0, accel_gain=1.0, accel_range=math.inf)
    stage = bench.stage.replace(elements=elements, stiffness_damping=beta)
    return dataclasses.replace(bench, stage=stage, drive=drive)


def test_linearization_frf_equals_the_measured_frf_of_a_multibody_run() -> None:
    # beta = 3e-4 s (zeta = 4 % at the first mode) so that 3 periods of 0.25 s remove the
    # transient; the linearisation holds for any beta.
    params = _linear_bench(4, 3e-4)
    ms = design_multisine(sample_rate=5000.0, band_hz=(4.0, 2400.0), period_samples=1250,
                          rms=0.05, seed=0)  # 0.05 N m RMS: ~0.1 rad/s, small amplitude
    u = np.tile(ms.samples(), 5)
    y = MultibodyPlant(params).simulate(u)
    est = estimate_frf(u, np.vstack([y[:, 1], y[:, 3]]), design=ms, transient_periods=3)
    lin = linearize(params)
    model = lin.frequency_response(est.omega)
    error = np.abs(est.frf - model) / np.abs(model)
    # measured 0.92 % (velocity) and 1.2 % (accelerometer), largest at the 6030 rad/s base mode
    # (the integrator's period error and torque-step handling, bench/README)
    assert np.max(error[0]) < 0.02 and np.median(error[0]) < 0.005
    assert np.max(error[1]) < 0.03 and np.median(error[1]) < 0.01
    # the check can fail: the linearisation of another payload position is clearly off
    other = linearize(params, load_position=0.2).frequency_response(est.omega)
    assert np.max(np.abs(est.frf[0] - other[0]) / np.abs(other[0])) > 0.1
    # and the time responses agree as well (same input from rest)
    yl = lin.simulate(u)
    assert np.max(np.abs(yl[:, 0] - y[:, 1])) / np.max(np.abs(y[:, 1])) < 0.01


@pytest.mark.parametrize("current_loop", [False, True])
def test_ms_on_the_nominal_arm_equals_ms_on_the_consistent_rom(current_loop: bool) -> None:
    """Design values of config/arm.yaml, rigid base, no friction, no delay: the ROM's setting.

    The ROM family of config/plant_sim.yaml has 1.5 % modal damping; the multibody arm gets
    stiffness-proportional damping with zeta = 1.5 % at the 2640 rad/s coupling mode, where the
    peak of |S| is. Ideal drive: Ms agree to 9e-7 (same mechanics; the ROM's 11 of 17 modes do
    not matter: 17 modes change its Ms by 1e-13). With the 800 Hz current loop they differ by
    0.6 %: the ROM's loop is continuous and then sampled (ZOH), the plant's holds the loop
    output's mean over each sample (a different phase at the 2687 rad/s peak), and the damping
    of the other modes differs (beta matched at 2687 instead of 2640 rad/s moves Ms by 0.7 %).
    Tolerance 1.5 %.
    """
    design = _demo_design()
    arm = load_arm_parameters(REPO / "config" / "arm.yaml")
    fields = {f.name: getattr(arm, f.name) for f in dataclasses.fields(StageParameters)
              if hasattr(arm, f.name)}
    beta = 2.0 * 0.015 / 2640.0
    stage = StageParameters(**fields).replace(stiffness_damping=beta)
    drive = DriveParameters(current_bandwidth=2.0 * math.pi * 800.0 if current_loop else 0.0)
    nominal = BenchArmParameters(stage=stage, drive=drive)
    if current_loop:
        roms = family_plants(REPO / "config" / "plant_sim.yaml")
    else:
        from flexarm_ros.model.family import build_family
        from flexarm_ros.model.rom import ActuatorModel

        roms = tuple(build_family(arm, POSITIONS, n_modes=11, damping=0.015,
                                  actuator=ActuatorModel(bandwidth=math.inf)).at(p).plant
                     for p in POSITIONS)
    grid = dense_grid(design.dt)
    for position, rom in zip(POSITIONS, roms, strict=True):
        ms_rom = float(np.max(np.abs(sensitivity_functions(rom, design, grid).S)))
        peak = sensitivity_peak(linearize(nominal, load_position=position), design)
        assert peak.stable
        tol = 1.5e-2 if current_loop else 1e-5
        assert peak.ms == pytest.approx(ms_rom, rel=tol), (position, peak.ms, ms_rom)


def test_ms_of_the_demo_gains_on_the_bench_arm() -> None:
    """The bench arm (config/bench_arm.yaml) at the five dial positions (+3.5 mm mounting).

    Its coupling is softer (760 instead of 982.5 N m/rad): the coupling mode sits at ~2320
    rad/s, off the 2640 rad/s notch, and the drive adds a sample of delay, so the demo's gains
    (Ms = 1.40 on the ROM) are close to instability there.
    """
    bench = load_bench_arm(REPO / "config" / "bench_arm.yaml")
    offset = bench.stage.payload_position - 0.19
    peaks = bench_sensitivity_peaks(bench, _demo_design(), POSITIONS, mounting_offset=offset)
    for position, peak in zip(POSITIONS, peaks, strict=True):
        assert peak.load_position == pytest.approx(position + 0.0035, abs=1e-12)
        assert peak.stable and peak.max_pole_radius > 0.9995
        assert 14.0 < peak.ms < 18.0  # measured 15.6-16.0
        assert abs(peak.omega - 2327.0) < 15.0
