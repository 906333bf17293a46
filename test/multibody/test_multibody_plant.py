"""The multibody plant's per-sample interface, batch mode, drive chain, sensors and failures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.errors import ConfigError
from flexarm_ros.multibody import (
    BenchArmParameters,
    DriveParameters,
    IntegratorSettings,
    MultibodyPlant,
    StageParameters,
    ancf_shape_functions,
    load_bench_arm,
    period_error,
    substeps_for,
)

REPO = Path(__file__).resolve().parents[2]
RIGID = StageParameters(rotor_inertia=0.0, coupling_stiffness=math.inf, elements=4)


def _stepwise(plant: MultibodyPlant, commands: np.ndarray) -> np.ndarray:
    rows = []
    for u in commands:
        r = plant.measure()
        rows.append((r.position, r.velocity, r.effort, r.acceleration))
        plant.apply(float(u))
        plant.advance()
    return np.asarray(rows)


def test_substeps_rule_gives_ten_steps_for_5000_rad_s_at_5_khz() -> None:
    m = substeps_for(2e-4, 5000.0, 1e-3)
    assert m == 10
    assert period_error(5000.0, 2e-4 / m) < 1e-3 <= period_error(5000.0, 2e-4 / (m - 1))


def test_stepwise_equals_batch_on_the_bench_arm() -> None:
    params = load_bench_arm(REPO / "config" / "bench_arm.yaml")  # all realism on
    params = BenchArmParameters(stage=params.stage.replace(elements=4), drive=params.drive,
                                integrator=params.integrator)
    u = np.random.default_rng(3).normal(0.0, 0.4, 150)
    stepwise = _stepwise(MultibodyPlant(params), u)
    batch = MultibodyPlant(params).simulate(u)
    scale = np.max(np.abs(stepwise), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(stepwise - batch) / scale) <= 1e-9


def test_repeated_runs_and_reset_are_identical() -> None:
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID))
    u = np.sin(np.arange(60) * 0.3)
    first = _stepwise(plant, u)
    plant.reset()
    assert plant.step_index == 0 and plant.measure().position == 0.0
    assert np.array_equal(first, _stepwise(plant, u))


def _angular_momentum(plant: MultibodyPlant, stage: StageParameters) -> float:
    """Total angular momentum about the axis from the state: hub + arm (Gauss) + payload."""
    q, v, _ = plant.coordinates
    length = stage.arm_length / stage.elements
    gx, gw = np.polynomial.legendre.leggauss(5)

    def element(e: int) -> tuple[np.ndarray, np.ndarray]:
        i0 = plant.mbs.GetNodeODE2Index(plant._nodes[e])
        i1 = plant.mbs.GetNodeODE2Index(plant._nodes[e + 1])
        idx = np.r_[i0:i0 + 4, i1:i1 + 4]
        ref = np.r_[[e * length, 0, 1, 0], [(e + 1) * length, 0, 1, 0]]
        return ref + q[idx], v[idx]

    total = stage.hub_inertia * v[plant._i_hub]
    for e in range(stage.elements):
        pos, vel = element(e)
        for s, w in zip((gx + 1) / 2 * length, gw * length / 2):
            shape = ancf_shape_functions(s, length)
            r, rd = shape @ pos, shape @ vel
            total += stage.mass_per_length * w * (r[0] * rd[1] - r[1] * rd[0])
    e = min(int(stage.payload_position / length), stage.elements - 1)
    pos, vel = element(e)
    shape = ancf_shape_functions(stage.payload_position - e * length, length)
    r, rd = shape @ pos, shape @ vel
    return float(total + stage.payload_mass * (r[0] * rd[1] - r[1] * rd[0]))


def test_torque_impulse_is_the_angular_momentum_and_it_is_conserved() -> None:
    stage = RIGID.replace(stiffness_damping=2.8e-5)
    plant = MultibodyPlant(BenchArmParameters(stage=stage))
    momentum = []
    for u in np.concatenate([np.full(10, 0.5), np.zeros(100)]):  # 2 ms of 0.5 N m
        plant.apply(float(u))
        plant.advance()
        momentum.append(_angular_momentum(plant, stage))
    after = np.abs(np.asarray(momentum[10:]) - 1e-3)  # impulse 1e-3 N m s, then free spin
    assert np.max(after) <= 2e-9  # the step after the torque drop: 1.4e-9 (generalized alpha)
    assert np.max(after[5:]) <= 1e-12  # conserved to rounding
    # the arm vibrates meanwhile (it is not a rigid-body check in disguise)
    assert np.ptp(plant.simulate(np.zeros(50))[:, 1]) > 0.05


def test_drive_chain_delay_saturation_and_current_loop() -> None:
    drive = DriveParameters(torque_limit=14.4, delay_samples=1)
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID, drive=drive))
    y = _stepwise(plant, np.array([20.0, 20.0, -3.0, 0.0]))
    assert list(y[:, 2]) == [0.0, 0.0, 14.4, 14.4]  # one sample late, saturated at 14.4 N m
    loop = DriveParameters(current_bandwidth=2 * math.pi * 800, current_damping=0.7)
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID, drive=loop))
    effort = _stepwise(plant, np.full(40, 1.0))[:, 2]
    assert 0.0 < effort[1] < 0.5  # the current loop lags ...
    assert effort[-1] == pytest.approx(1.0, abs=1e-3)  # ... and settles to the command


def test_sensors_encoder_offset_bias_gain_and_clipping() -> None:
    drive = DriveParameters(encoder_bits=20, encoder_offset=0.001, accel_bias=0.2,
                            accel_gain=1.01, accel_range=50.0)
    ideal = MultibodyPlant(BenchArmParameters(stage=RIGID))
    real = MultibodyPlant(BenchArmParameters(stage=RIGID, drive=drive))
    u = np.concatenate([np.full(5, 8.0), np.zeros(30)])
    a, b = _stepwise(ideal, u), _stepwise(real, u)
    quantum = 2 * math.pi / 2**20
    assert np.allclose(b[:, 0] / quantum, np.round(b[:, 0] / quantum), atol=1e-6)
    assert np.max(np.abs(b[:, 0] - (a[:, 0] + 0.001))) <= quantum / 2 + 1e-15
    assert np.max(np.abs(a[:, 3])) > 50.0  # the ideal sensor exceeds the range ...
    assert np.max(np.abs(b[:, 3])) == 50.0  # ... the real one clips there
    inside = np.abs(a[:, 3] * 1.01 + 0.2) < 50.0
    assert np.allclose(b[inside, 3], a[inside, 3] * 1.01 + 0.2, rtol=0, atol=1e-12)


def test_coulomb_friction_holds_a_torque_below_breakaway() -> None:
    drive = DriveParameters(coulomb_friction=0.02, static_friction=0.03, stribeck_velocity=0.05,
                            friction_smoothing=2e-3)
    stage = RIGID.replace(stiffness_damping=2.8e-5)
    u = np.full(1000, 0.01)  # 0.2 s of 0.01 N m, below the 0.02 N m Coulomb level
    held = _stepwise(MultibodyPlant(BenchArmParameters(stage=stage, drive=drive)), u)
    free = _stepwise(MultibodyPlant(BenchArmParameters(stage=stage)), u)
    inertia = (stage.hub_inertia + stage.mass_per_length * stage.arm_length**3 / 3
               + stage.payload_mass * stage.payload_position**2)
    assert np.mean(free[-100:, 1]) == pytest.approx(0.01 * 0.19 / inertia, rel=0.05)
    # tanh-regularised stiction: creeps at F(v) = 0.01 N m, v ~ 0.01 * 2e-3 / 0.03 rad/s
    assert abs(np.mean(held[-100:, 1])) < 2e-3


def test_torque_ripple_is_a_harmonic_of_the_rotor_angle() -> None:
    drive = DriveParameters(ripple_amplitude=0.01, ripple_order=24, ripple_phase=math.pi / 2)
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID, drive=drive))
    y = _stepwise(plant, np.zeros(5))  # at rest: ripple = 0.01 sin(pi/2) = +0.01 N m
    assert y[-1, 1] > 0.0 and np.all(y[:, 2] == 0.0)  # it moves; the drive torque stays 0
    drive = drive.replace(ripple_phase=-math.pi / 2)
    y = _stepwise(MultibodyPlant(BenchArmParameters(stage=RIGID, drive=drive)), np.zeros(5))
    assert y[-1, 1] < 0.0


def test_flexible_base_mode_and_relative_encoder() -> None:
    stiffness = 0.02 * (2 * math.pi * 960) ** 2
    stage = StageParameters(elements=4, base_inertia=0.02, base_stiffness=stiffness)
    plant = MultibodyPlant(BenchArmParameters(stage=stage))
    omega = np.sqrt(np.abs(plant.mbs.ComputeODE2Eigenvalues()[0]))
    assert np.min(np.abs(omega - stage.base_frequency)) / stage.base_frequency < 1e-9
    _stepwise(plant, np.full(3, 1.0))
    q, _, _ = plant.coordinates
    stator = q[plant._i_stator]
    assert stator < 0.0  # the reaction torque turns the stator backwards
    assert plant.measure().position == pytest.approx(q[plant._i_rotor] - stator, abs=1e-15)


def test_live_load_position_keeps_the_encoder_signals() -> None:
    plant = MultibodyPlant(BenchArmParameters(stage=StageParameters(elements=4)))
    _stepwise(plant, np.concatenate([np.full(20, 0.3), np.zeros(20)]))
    before = plant.measure()
    plant.set_load_position(0.2)
    after = plant.measure()
    assert plant.load_position == 0.2 and plant.status()["load_position"] == 0.2
    assert (after.position, after.velocity) == (before.position, before.velocity)
    y = _stepwise(plant, np.zeros(20))
    assert np.all(np.isfinite(y)) and abs(y[0, 1] - before.velocity) < 0.05
    assert plant.step_index == 60 and plant.time == pytest.approx(60 * 2e-4)
    with pytest.raises(ConfigError, match="payload_position"):
        plant.set_load_position(0.3)
    assert plant.load_position == 0.2


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: StageParameters(payload_position=0.24), "payload_position"),
        (lambda: StageParameters(sensor_position=-0.01), "sensor_position"),
        (lambda: StageParameters(flexural_rigidity=0.0), "flexural_rigidity"),
        (lambda: StageParameters(coupling_stiffness=-1.0), "coupling_stiffness"),
        (lambda: StageParameters(axial_rigidity=0.0), "axial_rigidity"),
        (lambda: StageParameters(base_stiffness=1e5), "base_inertia"),
        (lambda: StageParameters(elements=0), "elements"),
        (lambda: IntegratorSettings(substeps=5), "substeps"),
        (lambda: IntegratorSettings(spectral_radius=1.0), "spectral_radius"),
        (lambda: IntegratorSettings(sample_time=0.0), "sample_time"),
        (lambda: DriveParameters(static_friction=0.01, coulomb_friction=0.02), "static_friction"),
        (lambda: MultibodyPlant(BenchArmParameters(
            drive=DriveParameters(coulomb_friction=0.05, friction_smoothing=1e-4))),
         "friction_smoothing"),
    ],
)
def test_bad_parameters_are_rejected_naming_the_parameter(build, name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        build()


def test_newton_failure_stops_cleanly_with_zero_torque() -> None:
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID))
    _stepwise(plant, np.full(3, 0.1))
    good = plant.measure()
    plant.apply(1e9)  # no torque limit: the arm would turn ~1e5 rad in one sample
    plant.advance()
    status = plant.status()
    assert status["state"] == "failed" and "Newton" in status["reason"]
    after = plant.measure()
    assert after.effort == 0.0
    assert (after.position, after.velocity, after.acceleration) == (
        good.position, good.velocity, good.acceleration)
    y = _stepwise(plant, np.full(5, 0.1))
    assert np.all(np.isfinite(y)) and np.all(y[:, 2] == 0.0)
    assert plant.step_index == 9  # time still advances
    batch = MultibodyPlant(BenchArmParameters(stage=RIGID)).simulate(
        np.array([0.1, 1e9, 0.1, 0.1]))
    assert np.all(np.isfinite(batch)) and batch[-1, 2] == 0.0


def test_rejected_commands_are_counted_and_the_last_good_one_held() -> None:
    plant = MultibodyPlant(BenchArmParameters(stage=RIGID), command_limit=10.0)
    assert plant.apply(1.0)
    assert not plant.apply(math.nan) and not plant.apply(11.0)
    assert plant.rejected_commands == 2 and plant.held_command == 1.0
    assert plant.validate_command(math.inf) is not None


def test_small_amplitude_response_equals_the_exact_zoh_of_the_damped_fe_model() -> None:
    import scipy.signal

    from flexarm_ros.model.arm import ArmParameters
    from flexarm_ros.model.beam import assemble_beam

    beta = 2.8e-5
    stage = StageParameters(elements=4, stiffness_damping=beta)
    u = np.concatenate([np.full(10, 0.5), np.zeros(90), np.full(10, -0.3), np.zeros(190)])
    fe = assemble_beam(ArmParameters(elements=4, rotor_inertia=1.5e-4, coupling_stiffness=982.5))
    d = fe.n_dof
    minv = np.linalg.inv(fe.mass)
    a = np.block([[np.zeros((d, d)), np.eye(d)],
                  [-minv @ fe.stiffness, -beta * minv @ fe.stiffness]])  # C = beta K
    b = np.r_[np.zeros(d), minv @ fe.input][:, None]
    c = np.zeros((2, 2 * d))
    c[0, 0] = c[1, d] = 1.0  # rotor angle and velocity
    discrete = scipy.signal.cont2discrete((a, b, c, np.zeros((2, 1))), 2e-4)
    _, reference, _ = scipy.signal.dlsim(discrete[:4] + (2e-4,), u)
    readings = MultibodyPlant(BenchArmParameters(stage=stage)).simulate(u)[:, :2]
    error = np.max(np.abs(readings - reference), axis=0) / np.max(np.abs(reference), axis=0)
    assert error[0] < 2e-3 and error[1] < 5e-3, error  # 0.08 % and 0.27 % measured
