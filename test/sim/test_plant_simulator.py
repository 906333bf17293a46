"""Tests of the ROM simulator core (flexarm_ros.sim.plant_simulator)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.errors import ModelError, SimulationError
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import RomFamily, build_family
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant
from flexarm_ros.sim.plant_simulator import GRAVITY, PlantSimulator, Realism

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
DT = 2e-4


@pytest.fixture(scope="module")
def family() -> RomFamily:
    return build_family(
        load_arm_parameters(CONFIG), n_modes=11, damping=0.015,
        actuator=ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7),
    )


def _torques(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 0.2 + 0.8 * np.where(rng.random(n) < 0.5, -1.0, 1.0)


def _run(sim: PlantSimulator, commands: np.ndarray) -> np.ndarray:
    """measure / apply / advance loop; rows (position, velocity, effort, acceleration)."""
    rows = []
    for u in commands:
        m = sim.measure()
        rows.append((m.position, m.velocity, m.effort, m.acceleration))
        sim.apply(float(u))
        sim.advance()
    return np.array(rows)


def test_loop_without_realism_equals_batch_simulation(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, load_position=0.19)
    commands = _torques(3000)
    got = _run(sim, commands)
    plant = family.at(0.19).plant
    ref = DiscretePlant(plant, DT).simulate(commands)
    for col, name in ((0, "motor_angle"), (1, "motor_velocity"), (3, "arm_acceleration")):
        r = ref[:, plant.output_index(name)]
        assert np.max(np.abs(got[:, col] - r)) <= 1e-12 * np.max(np.abs(r)), name
    # effort = torque applied over the previous sample
    np.testing.assert_array_equal(got[1:, 2], commands[:-1])
    assert got[0, 2] == 0.0
    assert sim.step_index == 3000
    assert sim.time == pytest.approx(3000 * DT, rel=1e-15)
    assert got[-1, 0] > 0.5  # biased torque: the arm turned by more than half a radian


def test_fixed_plant_runs_without_load_position(family: RomFamily) -> None:
    plant = family.at(0.185).plant
    sim = PlantSimulator(plant, DT)
    assert sim.family is None and sim.load_position == 0.185
    commands = _torques(500, seed=4)
    got = _run(sim, commands)
    ref = DiscretePlant(plant, DT).simulate(commands)
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=0, atol=1e-12 * np.abs(ref[:, 1]).max())
    with pytest.raises(SimulationError, match="fixed plant"):
        sim.set_load_position(0.19)
    with pytest.raises(SimulationError, match="no live load position"):
        PlantSimulator(plant, DT, load_position=0.19)


def test_encoder_quantisation_step_is_2pi_over_2_pow_20(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, realism=Realism(encoder_bits=20))
    ref = PlantSimulator(family, DT)
    quantum = 2 * math.pi / 2**20
    positions, exact = [], []
    for u in _torques(1500, seed=2) * 0.3:
        positions.append(sim.measure().position)
        exact.append(ref.measure().position)
        for s in (sim, ref):
            s.apply(float(u))
            s.advance()
    counts = np.array(positions) / quantum
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    err = np.array(positions) - np.array(exact)
    assert np.max(np.abs(err)) <= 0.5 * quantum * (1 + 1e-9)
    assert len(np.unique(np.round(counts))) > 100  # the angle really moved over many counts
    # Steps between distinct readings are whole counts; the smallest one is exactly 1 count.
    steps = np.diff(np.unique(np.round(counts)))
    assert steps.min() == 1.0


def test_torque_saturates_at_the_peak_torque(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, realism=Realism.paper(), command_limit=28.8)
    unsat = PlantSimulator(family, DT)
    assert sim.apply(20.0) and unsat.apply(14.4)
    for _ in range(50):
        sim.advance()
        unsat.advance()
    assert sim.measure().effort == 14.4
    assert sim.measure().velocity == pytest.approx(unsat.measure().velocity, rel=1e-12)
    sim.apply(-25.0)
    sim.advance()
    assert sim.measure().effort == -14.4


def test_coulomb_and_viscous_friction_decelerate_a_coasting_arm(family: RomFamily) -> None:
    rom = family.at(0.19)
    phi0 = rom.modal.actuator[0]  # rigid mode shape, 1 / sqrt(J_total)
    j_total = 1.0 / phi0**2
    x0 = np.zeros(rom.plant.n_states)
    x0[3] = 5.0 / phi0  # rigid-body mode rate: the whole arm turns at 5 rad/s, no vibration

    def coast(realism: Realism) -> np.ndarray:
        sim = PlantSimulator(family, DT, realism=realism)
        sim.discrete.reset(x0)
        vel = []
        for _ in range(1000):  # 0.2 s with zero command
            vel.append(sim.measure().velocity)
            sim.advance()
        return np.array(vel)

    t = np.arange(1000) * DT
    free = coast(Realism())
    np.testing.assert_allclose(free, 5.0, rtol=1e-12)  # no friction, no torque: it coasts
    coulomb = coast(Realism(coulomb_friction=0.2))
    viscous = coast(Realism(viscous_friction=0.01))
    # Coulomb: the velocity falls by tau_c / J = 4.6 rad/s^2 while moving (the drive's current
    # loop delays the friction torque by ~0.1 ms; the modes it excites are ~1 % ripple).
    assert np.all(coulomb > 0.0) and coulomb[-1] < coulomb[0]
    slope = np.polyfit(t[50:], coulomb[50:], 1)[0]
    assert slope == pytest.approx(-0.2 / j_total, rel=0.03)
    assert coulomb[-1] < 5.0 - 0.9 * 0.2 / j_total * t[-1]
    # Viscous: an exponential decay at rate c / J.
    fit = np.polyfit(t[50:], np.log(viscous[50:]), 1)[0]
    assert fit == pytest.approx(-0.01 / j_total, rel=0.03)


def test_invalid_commands_are_rejected_counted_and_the_last_good_one_held(
    family: RomFamily,
) -> None:
    sim = PlantSimulator(family, DT, command_limit=28.8)
    assert sim.apply(1.5)
    sim.advance()
    for bad in (math.nan, math.inf, -math.inf, 28.9, -100.0):
        assert sim.validate_command(bad) is not None
        assert not sim.apply(bad)
        sim.advance()
        assert sim.measure().effort == 1.5
    assert sim.rejected_commands == 5
    assert "not a finite number" in sim.validate_command(math.nan)
    assert "exceeds the limit 28.8 N m" in sim.validate_command(30.0)
    assert sim.apply(28.8) and sim.held_command == 28.8


def test_same_seed_same_noise_and_different_seed_different_noise(family: RomFamily) -> None:
    def readings(seed: int) -> np.ndarray:
        sim = PlantSimulator(
            family, DT,
            realism=Realism(position_noise_std=1e-5, velocity_noise_std=1e-3,
                            accel_noise_std=0.05, seed=seed),
        )
        out = []
        for u in _torques(200, seed=9):
            m = sim.measure()
            out.append((m.position, m.velocity, m.acceleration))
            sim.apply(float(u))
            sim.advance()
        return np.array(out)

    a, b, c = readings(42), readings(42), readings(43)
    np.testing.assert_array_equal(a, b)
    assert np.all(np.abs(a - c).max(axis=0) > 0.0)


@pytest.mark.parametrize(
    ("field", "std", "col"),
    [
        ("position_noise_std", 2e-5, 0),
        ("velocity_noise_std", 3e-3, 1),
        ("accel_noise_std", 0.2, 2),
    ],
)
def test_noise_std_matches_the_set_value(
    family: RomFamily, field: str, std: float, col: int
) -> None:
    # At rest the true outputs are zero: the readings are the noise itself.
    sim = PlantSimulator(family, DT, realism=Realism(**{field: std}, seed=5))
    n = 20000
    values = np.empty((n, 3))
    for k in range(n):
        m = sim.measure()
        values[k] = (m.position, m.velocity, m.acceleration)
        sim.advance()
    # Standard error of a std estimate over 20000 samples: 0.5 %; 5 % is 10 sigma.
    assert values[:, col].std() == pytest.approx(std, rel=0.05)
    assert abs(values[:, col].mean()) < 5 * std / math.sqrt(n)
    others = [i for i in range(3) if i != col]
    np.testing.assert_array_equal(values[:, others], 0.0)


def test_accelerometer_clips_at_its_range(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, realism=Realism(accel_range=5.0 * GRAVITY))
    sim.apply(14.0)
    peak = 0.0
    for _ in range(20):
        sim.advance()
        peak = max(peak, abs(sim.measure().acceleration))
    assert peak == 5.0 * GRAVITY


def test_load_position_change_keeps_the_encoder_continuous(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, load_position=0.19)
    _run(sim, _torques(800, seed=3))
    before = sim.measure()
    sim.set_load_position(0.1975)
    after = sim.measure()
    assert sim.load_position == 0.1975
    assert after.position == pytest.approx(before.position, rel=1e-12)
    assert after.velocity == pytest.approx(before.velocity, rel=1e-12)
    np.testing.assert_array_equal(sim.plant.A, family.at(0.1975).plant.A)


@pytest.mark.parametrize("bad", [0.25, 0.1, math.nan])
def test_load_position_outside_the_range_raises_and_changes_nothing(
    family: RomFamily, bad: float
) -> None:
    sim = PlantSimulator(family, DT, load_position=0.19)
    _run(sim, _torques(300, seed=6))
    state, a = sim.discrete.state, sim.plant.A.copy()
    with pytest.raises(ModelError, match="Load position"):
        sim.set_load_position(bad)
    assert sim.load_position == 0.19
    np.testing.assert_array_equal(sim.discrete.state, state)
    np.testing.assert_array_equal(sim.plant.A, a)
    with pytest.raises(ModelError, match="outside the family's range"):
        PlantSimulator(family, DT, load_position=0.21)


def test_constructor_errors(family: RomFamily) -> None:
    with pytest.raises(SimulationError, match="sample_time must be a positive"):
        PlantSimulator(family, 0.0)
    with pytest.raises(SimulationError, match="command_limit must be > 0"):
        PlantSimulator(family, DT, command_limit=0.0)
    with pytest.raises(SimulationError, match="encoder_bits must be an integer"):
        Realism(encoder_bits=41)
    with pytest.raises(SimulationError, match="viscous_friction must be a finite number >= 0"):
        Realism(viscous_friction=-1.0)
    with pytest.raises(SimulationError, match="torque_limit must be > 0"):
        Realism(torque_limit=0.0)
    no_velocity = Plant([[0.0]], [[1.0]], [[1.0]], [[0.0]], output_names=("motor_angle",))
    with pytest.raises(SimulationError, match="has no output 'motor_velocity'"):
        PlantSimulator(no_velocity, DT)


def test_stop_torque_holds_zero_until_the_next_accepted_command(family: RomFamily) -> None:
    sim = PlantSimulator(family, DT, command_limit=10.0)
    assert sim.apply(5.0)
    sim.advance()
    assert sim.applied_torque == 5.0
    sim.stop_torque()
    assert not sim.apply(math.nan)  # a rejected command does not bring the old one back
    sim.advance()
    assert sim.applied_torque == 0.0 and sim.rejected_commands == 1
    assert sim.apply(3.0)
    sim.advance()
    assert sim.applied_torque == 3.0
