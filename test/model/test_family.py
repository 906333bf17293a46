"""Tests of the ROM family over the load position (flexarm_ros.model.family)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import ArmParameters, load_arm_parameters
from flexarm_ros.model.family import (
    DEFAULT_POSITIONS,
    RomFamily,
    analytical_modal_data,
    build_family,
    state_transfer,
)
from flexarm_ros.model.rom import ActuatorModel, build_rom, select_modes_balanced
from flexarm_ros.sim.discrete import DiscretePlant

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
ACTUATOR = ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7)


@pytest.fixture(scope="module")
def params() -> ArmParameters:
    return load_arm_parameters(CONFIG)


@pytest.fixture(scope="module")
def family(params: ArmParameters) -> RomFamily:
    return build_family(params, n_modes=11, damping=0.015, actuator=ACTUATOR)


def test_family_layout(family: RomFamily) -> None:
    assert family.positions == DEFAULT_POSITIONS
    assert family.range == (0.18, 0.2)
    assert family.kept[0] == 0 and len(family.kept) == 12
    expected = np.full(12, 0.015)
    expected[0] = 0.0
    np.testing.assert_array_equal(family.damping, expected)
    for p, md in zip(family.positions, family.modal):
        assert md.n_modes == 12
        assert md.metadata["load_position"] == p
        assert np.all(md.actuator >= 0.0)  # sign convention of normalised_signs


def test_shared_mode_set_has_the_best_summed_scores(
    params: ArmParameters, family: RomFamily
) -> None:
    total = sum(
        select_modes_balanced(analytical_modal_data(params, p), 11, damping=0.015).score
        for p in DEFAULT_POSITIONS
    )
    kept_flex = [i - 1 for i in family.kept[1:]]
    dropped = [i for i in range(total.size) if i not in kept_flex]
    assert total[kept_flex].min() > total[dropped].max()


@pytest.mark.parametrize("index", range(5))
def test_at_grid_point_equals_the_member(
    params: ArmParameters, family: RomFamily, index: int
) -> None:
    # Independent construction: modal data at that position, the family's mode set, same
    # damping and actuator.
    position = DEFAULT_POSITIONS[index]
    modal = analytical_modal_data(params, position).subset(family.kept)
    ref = build_rom(modal, damping=family.damping, actuator=ACTUATOR, kept=tuple(range(12)))
    got = family.at(position)
    for name in ("A", "B", "C", "D"):
        np.testing.assert_allclose(
            getattr(got.plant, name), getattr(ref.plant, name), rtol=1e-12, atol=0.0
        )
    assert got.plant.metadata["load_position"] == position
    np.testing.assert_array_equal(got.modal.omega, family.modal[index].omega)


def test_interpolated_frequencies_lie_between_neighbours(
    params: ArmParameters, family: RomFamily
) -> None:
    grid = np.array(DEFAULT_POSITIONS)
    for lo, hi in zip(grid[:-1], grid[1:]):
        mid = 0.5 * (lo + hi)
        w_lo = family.modal_at(lo).omega[1:3]
        w_hi = family.modal_at(hi).omega[1:3]
        w_mid = family.modal_at(mid).omega[1:3]
        assert np.all(np.minimum(w_lo, w_hi) < w_mid) and np.all(w_mid < np.maximum(w_lo, w_hi))
        # and close to the analytical model evaluated there. PCHIP error over 5 mm: ~1e-6 for
        # the monotone w1; w2 has a maximum near 0.185 m, where PCHIP sets a zero slope and
        # misses the curvature by 3.3e-4 (0.55 rad/s of 1682) at 0.1825 m.
        exact = analytical_modal_data(params, mid).omega[1:3]
        np.testing.assert_allclose(w_mid[0], exact[0], rtol=1e-5)
        np.testing.assert_allclose(w_mid[1], exact[1], rtol=5e-4)
    # The payload moving outwards lowers the first two natural frequencies.
    first = [family.modal_at(p).omega[1] for p in grid]
    assert np.all(np.diff(first) < 0.0)


@pytest.mark.parametrize("position", [0.185, 0.19, 0.195])
def test_interpolation_is_continuous_at_grid_points(family: RomFamily, position: float) -> None:
    here = family.at(position)
    for delta in (-1e-9, 1e-9):
        near = family.at(position + delta)
        # A Lipschitz change: |dw/dp| ~ 1e4 rad/s per m, so 1e-9 m moves w by ~1e-5 rad/s.
        np.testing.assert_allclose(near.modal.omega, here.modal.omega, rtol=1e-7)
        np.testing.assert_allclose(near.modal.sensors, here.modal.sensors, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(near.plant.A, here.plant.A, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("bad", [0.17, 0.21, math.nan, math.inf, "0.19"])
def test_check_position_rejects_outside_and_non_finite(family: RomFamily, bad: object) -> None:
    with pytest.raises(ModelError, match="Load position"):
        family.check_position(bad)  # type: ignore[arg-type]
    with pytest.raises(ModelError, match="Load position"):
        family.at(bad)  # type: ignore[arg-type]


def test_check_position_accepts_the_range_ends(family: RomFamily) -> None:
    assert family.check_position(0.18) == 0.18
    assert family.check_position(0.2 + 1e-13) == 0.2
    with pytest.raises(ModelError, match=r"outside the family's range \[0\.18, 0\.2\]"):
        family.check_position(0.2 + 1e-9)


@pytest.mark.parametrize(("start", "end"), [(0.19, 0.2), (0.18, 0.1875), (0.1925, 0.185)])
def test_state_transfer_keeps_motor_angle_and_velocity(
    family: RomFamily, start: float, end: float
) -> None:
    source, target = family.at(start), family.at(end)
    dt = 2e-4
    sim = DiscretePlant(source.plant, dt)
    n = 1500
    k = np.arange(n)
    torque = 0.3 + 0.5 * np.sign(np.sin(2 * np.pi * k / 97.0)) + 0.2 * np.sin(0.05 * k)
    sim.simulate(torque)
    x = sim.state
    x_new = state_transfer(source, target) @ x
    y_old = source.plant.C @ x
    y_new = target.plant.C @ x_new
    for name in ("motor_angle", "motor_velocity"):
        i = source.plant.output_index(name)
        assert abs(y_old[i]) > 1e-3  # the arm is really moving
        assert y_new[i] == pytest.approx(y_old[i], rel=1e-12), name
    # Actuator states are carried over unchanged; the physical state did change.
    np.testing.assert_array_equal(x_new[:2], x[:2])
    assert not np.allclose(x_new, x)
    # Continuing in the target from the mapped state: the next sample's angle is continuous too
    # (it moves by about one sample's worth of velocity).
    cont = DiscretePlant(target.plant, dt, x0=x_new)
    y_next = cont.step(float(torque[-1]))
    i_a = source.plant.output_index("motor_angle")
    assert y_next[i_a] == pytest.approx(y_old[i_a], rel=1e-12)


def test_state_transfer_needs_the_same_layout(params: ArmParameters, family: RomFamily) -> None:
    other = build_family(params, n_modes=5, damping=0.015, actuator=ACTUATOR)
    with pytest.raises(ModelError, match="same state layout"):
        state_transfer(family.at(0.19), other.at(0.19))


def test_build_family_errors(params: ArmParameters) -> None:
    with pytest.raises(ModelError, match="strictly ascending"):
        build_family(params, (0.19, 0.18))
    with pytest.raises(ModelError, match="strictly ascending"):
        build_family(params, ())
    with pytest.raises(ModelError, match="Got 1 modal data sets for 2 positions"):
        build_family(params, (0.18, 0.19), modal_data=[analytical_modal_data(params, 0.18)])
