"""Tests of the reduced-order model builder (flexarm_ros.model.rom)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import ArmParameters, load_arm_parameters
from flexarm_ros.model.beam import assemble_beam, beam_state_space
from flexarm_ros.model.family import analytical_modal_data
from flexarm_ros.model.modal import ModalData
from flexarm_ros.model.rom import (
    ActuatorModel,
    build_rom,
    modal_state_space,
    select_modes_balanced,
)

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
IDEAL = ActuatorModel(bandwidth=math.inf)
POSITION = 0.19


@pytest.fixture(scope="module")
def params() -> ArmParameters:
    return load_arm_parameters(CONFIG)


@pytest.fixture(scope="module")
def modal(params: ArmParameters) -> ModalData:
    return analytical_modal_data(params, POSITION)


def _away_from_modes(omega: np.ndarray, natural: np.ndarray, gap: float) -> np.ndarray:
    """The frequencies farther than ``gap`` (relative) from every natural frequency."""
    flexible = natural[natural > 0.0]
    dist = np.min(np.abs(omega[:, None] / flexible[None, :] - 1.0), axis=1)
    return omega[dist > gap]


def _actuator(omega: np.ndarray, act: ActuatorModel) -> np.ndarray:
    s = 1j * omega
    wa, za = act.bandwidth, act.damping
    return wa**2 / (s**2 + 2.0 * za * wa * s + wa**2)


def _modal_gramian(a: np.ndarray, rhs_factor: np.ndarray) -> np.ndarray:
    """Gramian of a block-diagonal (2x2 blocks) A, block pair by block pair.

    Solves ``A_i X_ij + X_ij A_j^T = -f_i f_j^T`` for every pair of 2x2 blocks by a 4x4 Kronecker
    system: exact up to rounding for any damping, and independent of the ROM code's Lyapunov
    solve.
    """
    n = a.shape[0]
    gram = np.zeros((n, n))
    eye = np.eye(2)
    for i in range(n // 2):
        ai = a[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
        for j in range(n // 2):
            aj = a[2 * j : 2 * j + 2, 2 * j : 2 * j + 2]
            q = rhs_factor[2 * i : 2 * i + 2] @ rhs_factor[2 * j : 2 * j + 2].T
            kron = np.kron(eye, ai) + np.kron(aj, eye)  # vec(A X + X B^T), column-major
            x = np.linalg.solve(kron, -q.flatten(order="F"))
            gram[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = x.reshape(2, 2, order="F")
    return gram


# ---------------------------------------------------------------- exactness of the modal sum


@pytest.mark.parametrize(("damping", "rtol"), [(0.0, 1e-7), (1e-9, 1e-6)])
def test_rom_with_all_modes_reproduces_the_beam(
    params: ArmParameters, modal: ModalData, damping: float, rtol: float
) -> None:
    # All d modes of the FE model, no actuator: the modal sum is the beam's own transfer
    # function (exact for the undamped model). Frequencies within 2 % of a natural frequency are
    # skipped (there the tiny damping dominates the relative difference).
    beam = beam_state_space(assemble_beam(params.replace(payload_position=POSITION)))
    rom = build_rom(modal, damping=damping, actuator=IDEAL)
    assert rom.plant.n_states == beam.n_states == 2 * modal.n_modes
    omega = _away_from_modes(np.logspace(1.0, 4.5, 300), modal.omega, 0.02)
    assert omega.size > 200
    g_beam = beam.frequency_response(omega)
    g_rom = rom.plant.frequency_response(omega)
    for name in ("motor_angle", "motor_velocity", "arm_acceleration"):
        ref = g_beam[beam.output_index(name), 0]
        got = g_rom[rom.plant.output_index(name), 0]
        np.testing.assert_allclose(got, ref, rtol=rtol, err_msg=name)


def test_rigid_body_gain_is_one_over_total_inertia(
    params: ArmParameters, modal: ModalData
) -> None:
    j_total = params.replace(payload_position=POSITION).rigid_body_inertia
    # Mass-normalised rigid mode: phi_a^2 = 1 / J_total.
    assert modal.actuator[0] ** 2 == pytest.approx(1.0 / j_total, rel=1e-12)
    omega = np.array([1e-3, 1e-2, 3e-2, 0.1])
    for actuator in (IDEAL, ActuatorModel()):
        rom = build_rom(modal, damping=0.01, actuator=actuator)
        g = rom.plant.frequency_response(omega)[rom.plant.output_index("motor_velocity"), 0]
        if not actuator.ideal:
            g = g / _actuator(omega, actuator)
        # Relative deviation from 1/(J s): the flexible modes' static compliance adds
        # w^2 J sum(phi_i^2 / w_i^2) ~ 2.4e-4 w^2 (< 3e-6 at 0.1 rad/s) and damping
        # O(2 zeta w / w_1) ~ 7e-6: below 1e-5 here.
        np.testing.assert_allclose(g * (1j * omega * j_total), 1.0, rtol=1e-5)


# ------------------------------------------------------------------------------- damping


def test_modal_damping_sets_the_pole_damping_ratios(modal: ModalData) -> None:
    zeta = np.linspace(0.002, 0.08, modal.n_modes)  # one ratio per mode
    actuator = ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7)
    rom = build_rom(modal, damping=zeta, actuator=actuator)
    poles = scipy.linalg.eigvals(rom.plant.A)
    assert poles.size == 2 + 2 * modal.n_modes
    matched = []
    for i in range(1, modal.n_modes):
        w = modal.omega[i]
        expected = w * (-zeta[i] + 1j * math.sqrt(1.0 - zeta[i] ** 2))
        k = int(np.argmin(np.abs(poles - expected)))
        matched.append(k)
        assert abs(poles[k]) == pytest.approx(w, rel=1e-10)
        assert -poles[k].real / abs(poles[k]) == pytest.approx(zeta[i], abs=1e-10)
    assert len(set(matched)) == modal.n_modes - 1
    # Rigid-body mode: a double pole at 0, whatever ratio was given for it.
    assert np.sum(np.abs(poles) < 1e-9) == 2
    np.testing.assert_array_equal(rom.damping[0], 0.0)
    # Actuator poles w_a (-zeta_a +- j sqrt(1 - zeta_a^2)).
    wa = actuator.bandwidth
    expected = wa * (-0.7 + 1j * math.sqrt(1 - 0.49))
    assert np.min(np.abs(poles - expected)) < 1e-9 * wa


def test_scalar_damping_applies_to_every_flexible_mode(modal: ModalData) -> None:
    rom = build_rom(modal, damping=0.015, actuator=IDEAL)
    expected = np.full(modal.n_modes, 0.015)
    expected[0] = 0.0
    np.testing.assert_array_equal(rom.damping, expected)
    poles = scipy.linalg.eigvals(rom.plant.A)
    flexible = poles[poles.imag > 1.0]
    np.testing.assert_allclose(-flexible.real / np.abs(flexible), 0.015, atol=1e-10)


# ------------------------------------------------------------------------------ actuator


def test_actuator_multiplies_the_response_and_removes_feedthrough(modal: ModalData) -> None:
    actuator = ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7)
    with_act = build_rom(modal, damping=0.01, actuator=actuator).plant
    without = build_rom(modal, damping=0.01, actuator=IDEAL).plant
    assert with_act.n_states == without.n_states + 2
    np.testing.assert_array_equal(with_act.D, 0.0)
    # Without actuator the acceleration feedthrough is sum phi_s phi_a (= c M^-1 b, ~0 here as
    # the torque acts on the rotor, which carries no arm mass).
    i_acc = without.output_index("arm_acceleration")
    assert without.D[i_acc, 0] == pytest.approx(
        float(np.sum(modal.sensor("arm_displacement") * modal.actuator)), abs=1e-13
    )
    omega = np.logspace(0.0, 5.0, 120)
    ratio = _actuator(omega, actuator)
    g_act = with_act.frequency_response(omega)
    g_ref = without.frequency_response(omega) * ratio[None, None, :]
    # Relative 1e-9, with a floor of 1e-12 of each output's largest value (far above the
    # actuator bandwidth the responses fall by 1e7 and the two products round differently).
    floor = 1e-12 * np.abs(g_ref).max(axis=2, keepdims=True)
    assert np.all(np.abs(g_act - g_ref) <= 1e-9 * np.abs(g_ref) + floor)


# -------------------------------------------------------------------- balanced selection


def test_balanced_selection_keeps_the_best_scores_and_the_rigid_mode(modal: ModalData) -> None:
    sel = select_modes_balanced(modal, 11, damping=0.01)
    n_flex = modal.n_modes - 1
    assert sel.candidates == tuple(range(1, modal.n_modes))
    assert len(sel.kept) == 12
    assert sel.kept[0] == 0  # rigid mode always kept
    hsv = sel.hankel_singular_values
    assert hsv.shape == (2 * n_flex,)
    assert np.all(np.diff(hsv) <= 0.0)
    kept_flex = [sel.candidates.index(i) for i in sel.kept[1:]]
    dropped = [i for i in range(n_flex) if i not in kept_flex]
    assert sel.score[kept_flex].min() > sel.score[dropped].max()
    # Every Hankel singular value is attributed to the modes (shares sum to one).
    assert sel.score.sum() == pytest.approx(hsv[hsv > hsv[0] * 1e-14].sum(), rel=1e-12)
    assert sel.controllability.max() == 1.0 and sel.observability.max() == 1.0


def test_hankel_singular_values_match_an_independent_computation(modal: ModalData) -> None:
    # Reference: Gramians block pair by block pair (4x4 Kronecker solves), outputs scaled to unit
    # H2 norm the same way, HSVs from the Cholesky factors in (w*eta, eta') coordinates.
    zeta = 0.01
    sel = select_modes_balanced(modal, 11, damping=zeta)
    sub = modal.subset(list(sel.candidates))
    plant = modal_state_space(sub, zeta, IDEAL)
    c = plant.C[[plant.output_index("motor_velocity"), plant.output_index("arm_acceleration")]]
    wc = _modal_gramian(plant.A, plant.B)
    h2 = np.sqrt(np.einsum("ij,jk,ik->i", c, wc, c))
    # H2 norm of the velocity output in closed form for lightly coupled modes would need the
    # cross terms; the diagonal blocks alone give sum phi_a^2 phi_m^2 / (4 zeta w): check the
    # reference against it loosely (cross terms are O(zeta)).
    diag = np.sum(sub.actuator**2 * sub.sensor("motor_angle") ** 2 / (4 * zeta * sub.omega))
    assert h2[0] ** 2 == pytest.approx(diag, rel=0.05)
    c = c / h2[:, None]
    wo = _modal_gramian(plant.A.T, c.T)
    scale = np.repeat(sub.omega, 2)
    scale[1::2] = 1.0
    lc = np.linalg.cholesky(scale[:, None] * wc * scale[None, :])
    lo = np.linalg.cholesky(wo / (scale[:, None] * scale[None, :]))
    ref = scipy.linalg.svdvals(lo.T @ lc)
    # The 22 largest (the 11 kept mode pairs) to 1e-5; all of them to 1e-3 absolute of the top.
    np.testing.assert_allclose(sel.hankel_singular_values[:22], ref[:22], rtol=1e-5)
    np.testing.assert_allclose(sel.hankel_singular_values, ref, atol=1e-3 * ref[0])


@pytest.mark.parametrize("zeta", [1e-3, 0.015, 0.1])
def test_selection_keeps_the_modes_with_largest_reference_hsv(
    modal: ModalData, zeta: float
) -> None:
    # For lightly damped, well separated modes each mode owns two balanced states; the mode
    # order by Hankel singular value is the order of the pairs. Reference as above.
    sel = select_modes_balanced(modal, 11, damping=zeta)
    sub = modal.subset(list(sel.candidates))
    plant = modal_state_space(sub, zeta, IDEAL)
    c = plant.C[[1, 2]]
    wc = _modal_gramian(plant.A, plant.B)
    c = c / np.sqrt(np.einsum("ij,jk,ik->i", c, wc, c))[:, None]
    wo = _modal_gramian(plant.A.T, c.T)
    # Per-mode HSV estimate of a decoupled mode: sqrt(eig(Wc_ii Wo_ii)) summed over its pair.
    per_mode = []
    for i in range(sub.n_modes):
        blk = slice(2 * i, 2 * i + 2)
        per_mode.append(np.sqrt(np.abs(np.linalg.eigvals(wc[blk, blk] @ wo[blk, blk]))).sum())
    best = np.sort(np.argsort(per_mode)[::-1][:11]) + 1
    assert sel.kept == (0, *best.tolist())


# ------------------------------------------------------------------------- truncation


def test_truncated_rom_agrees_with_full_rom_within_the_dropped_modes(modal: ModalData) -> None:
    zeta = 0.01
    full = build_rom(modal, damping=zeta, actuator=IDEAL)
    rom = build_rom(modal, n_modes=11, damping=zeta, actuator=IDEAL)
    assert rom.selection is not None and rom.n_modes == 12
    dropped = [i for i in range(modal.n_modes) if i not in rom.selection.kept]
    assert len(dropped) == modal.n_modes - 12
    omega = np.linspace(1.0, 2000.0, 400)
    s = 1j * omega
    g_full = full.plant.frequency_response(omega)
    g_rom = rom.plant.frequency_response(omega)
    # The difference is exactly the dropped modes' terms; bound it term by term (triangle
    # inequality): velocity s phi_m phi_a / den_j, acceleration s^2 phi_s phi_a / den_j.
    phi_a = modal.actuator[dropped]
    phi_m = modal.sensor("motor_angle")[dropped]
    phi_s = modal.sensor("arm_displacement")[dropped]
    w = modal.omega[dropped]
    den = s[None, :] ** 2 + 2 * zeta * w[:, None] * s[None, :] + w[:, None] ** 2
    bounds = {
        "motor_velocity": np.abs(s[None, :] * (phi_m * phi_a)[:, None] / den).sum(axis=0),
        "arm_acceleration": np.abs(s[None, :] ** 2 * (phi_s * phi_a)[:, None] / den).sum(axis=0),
    }
    for name, bound in bounds.items():
        i = full.plant.output_index(name)
        diff = np.abs(g_full[i, 0] - g_rom[i, 0])
        rounding = 1e-12 * np.abs(g_full[i, 0])
        assert np.all(diff <= 1.000001 * bound + rounding), name
        # and the dropped modes are negligible below 2000 rad/s: relative error < 1e-6
        assert np.max(diff / np.abs(g_full[i, 0])) < 1e-6, name


def test_cutoff_below_every_flexible_mode_keeps_only_the_rigid_mode(
    params: ArmParameters, modal: ModalData
) -> None:
    cutoff = 0.5 * modal.omega[1]
    rom = build_rom(modal, cutoff=cutoff, damping=0.01, actuator=IDEAL)
    assert rom.plant.metadata["kept_modes"] == [0]
    assert rom.plant.n_states == 2
    omega = np.logspace(-1, 4, 30)
    g = rom.plant.frequency_response(omega)[rom.plant.output_index("motor_velocity"), 0]
    j_total = params.replace(payload_position=POSITION).rigid_body_inertia
    np.testing.assert_allclose(g, 1.0 / (1j * omega * j_total), rtol=1e-12)
    sel = select_modes_balanced(modal, 0, cutoff=cutoff)
    assert sel.kept == (0,) and sel.candidates == ()


def test_cutoff_truncates_before_selection(modal: ModalData) -> None:
    cutoff = 0.5 * (modal.omega[6] + modal.omega[7])  # modes 1..6 below
    sel = select_modes_balanced(modal, 4, damping=0.01, cutoff=cutoff)
    assert sel.candidates == (1, 2, 3, 4, 5, 6)
    assert all(i <= 6 for i in sel.kept) and len(sel.kept) == 5
    rom = build_rom(modal, cutoff=cutoff, damping=0.01, actuator=IDEAL)
    assert rom.plant.metadata["kept_modes"] == [0, 1, 2, 3, 4, 5, 6]


# ----------------------------------------------------------------------------- errors


def test_errors(modal: ModalData) -> None:
    with pytest.raises(ModelError, match="Cannot keep 18 flexible modes: only 17"):
        build_rom(modal, n_modes=18)
    with pytest.raises(ModelError, match="Cannot keep 3 flexible modes: only 2"):
        select_modes_balanced(modal, 3, cutoff=2000.0)
    with pytest.raises(ModelError, match="Modal damping ratios must be finite and >= 0"):
        build_rom(modal, damping=-0.01)
    bad = np.full(modal.n_modes, 0.01)
    bad[4] = -1e-3
    with pytest.raises(ModelError, match="Modal damping ratios must be finite and >= 0"):
        build_rom(modal, damping=bad)
    with pytest.raises(ModelError, match="expected one ratio or 18 ratios"):
        build_rom(modal, damping=[0.01, 0.02])
    with pytest.raises(ModelError, match="needs positive damping"):
        build_rom(modal, n_modes=5, damping=0.0)
    with pytest.raises(ModelError, match="n_modes must be an integer >= 0"):
        select_modes_balanced(modal, -1)
    with pytest.raises(ModelError, match=r"Mode indices \[18\] do not exist"):
        build_rom(modal, kept=(0, 18))
    with pytest.raises(ModelError, match="Actuator bandwidth must be > 0"):
        ActuatorModel(bandwidth=0.0)
    with pytest.raises(ModelError, match="Actuator damping ratio must be a positive number"):
        ActuatorModel(damping=math.nan)
