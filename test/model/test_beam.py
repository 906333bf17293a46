"""Tests of the analytical Euler–Bernoulli beam model (flexarm_ros.model.beam)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import PUBLISHED_PARAMETERS, ArmParameters, load_arm_parameters
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.beam import (
    BeamModel,
    assemble_beam,
    beam_modal_data,
    beam_poles,
    beam_state_space,
    hermite_shape_functions,
)

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"

#: Flexible poles listed in sec. 3.1 of the paper [rad/s].
PAPER_POLES = np.array(
    [339.07, 1281.10, 4174.98, 8709.23, 16372.05, 26653.93, 42495.65, 63216.13]
)
#: Flexible poles of the self-consistent model with Table 2, payload at the tip, n = 4, from the
#: independent re-derivation in shared/notes/paper-model-notes.md, item 1 [rad/s].
REDERIVED_POLES = np.array(
    [254.42, 1211.41, 3810.71, 8046.21, 15096.59, 24601.88, 39273.02, 56857.76]
)

TABLE2_TIP = ArmParameters(payload_position=0.235, sensor_position=0.235, elements=4)


def _flexible(poles: np.ndarray) -> np.ndarray:
    return np.sort(poles.imag[poles.imag > 0.0])


def _response(plant: Plant, omega: np.ndarray) -> np.ndarray:
    """``C (jw I - A)^-1 B + D`` (p, k) for the single input, with A balanced first.

    Eq. (44) in physical coordinates is badly scaled (entries of ``M^-1 K`` ~ omega_max^2), so
    the evaluation balances A by a diagonal similarity (scipy.linalg.matrix_balance).
    """
    a_bal, t = scipy.linalg.matrix_balance(plant.A, permute=False)
    scale = np.diag(t)
    b, c = plant.B[:, 0] / scale, plant.C * scale
    eye = np.eye(plant.n_states)
    return np.column_stack(
        [c @ np.linalg.solve(1j * w * eye - a_bal, b) + plant.D[:, 0] for w in omega]
    )


def _direct(model: BeamModel, row: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``row (K - w^2 M)^-1 b`` at each w: the receptance, straight from eq. (42)."""
    return np.array(
        [row @ np.linalg.solve(model.stiffness - w**2 * model.mass, model.input) for w in omega]
    )


def _exact_inertia(p: ArmParameters) -> float:
    # J_m + J_h + int_0^L rho S x^2 dx + m_p r_p^2 + J_p, written out independently of the model.
    return (
        p.rotor_inertia
        + p.hub_inertia
        + p.mass_per_length * p.arm_length**3 / 3.0
        + p.payload_mass * p.payload_position**2
        + p.payload_inertia
    )


# --------------------------------------------------------------------------- paper anchors


def test_published_formulation_reproduces_the_paper_poles() -> None:
    model = assemble_beam(PUBLISHED_PARAMETERS, formulation="published")
    poles = beam_poles(model)
    assert poles.shape == (18,)  # eq. (44): 18 states for n = 4
    assert np.count_nonzero(np.abs(poles) == 0.0) == 2
    np.testing.assert_allclose(poles.real, 0.0, atol=0.0)
    np.testing.assert_allclose(_flexible(poles), PAPER_POLES, rtol=1e-5)
    # the same poles from eig(A) of the state space (44)
    eig = beam_state_space(model).poles()
    np.testing.assert_allclose(_flexible(eig), PAPER_POLES, rtol=1e-5)
    assert np.sum(np.abs(eig) < 1e-3) == 2


def test_published_rigid_inertia_is_the_noted_value() -> None:
    # notes item 2: J_total = 0.064800 kg m^2 with the printed matrices (lever l(n+1) = 5l)
    data = beam_modal_data(assemble_beam(PUBLISHED_PARAMETERS, formulation="published"))
    assert 1.0 / data.actuator[0] ** 2 == pytest.approx(0.064800, rel=1e-5)


def test_consistent_table2_tip_payload_matches_independent_rederivation() -> None:
    poles = beam_poles(assemble_beam(TABLE2_TIP))
    assert np.count_nonzero(poles == 0.0) == 2
    np.testing.assert_allclose(_flexible(poles), REDERIVED_POLES, rtol=1e-4)


def test_the_formulations_differ_with_the_same_parameters() -> None:
    # neither is tuned to the other: same parameters, clearly different first mode
    cons = beam_modal_data(assemble_beam(PUBLISHED_PARAMETERS)).omega[1]
    publ = beam_modal_data(assemble_beam(PUBLISHED_PARAMETERS, formulation="published")).omega[1]
    assert abs(cons - publ) / publ > 0.05


# --------------------------------------------------------------------------- convergence


def _cantilever_frequencies(p: ArmParameters, count: int) -> np.ndarray:
    def char(x: float) -> float:
        return math.cos(x) * math.cosh(x) + 1.0  # clamped-free characteristic equation

    roots = [brentq(char, a, a + 1.0) for a in (1.5, 4.5, 7.5)]
    beta_l = np.array(roots[:count])
    np.testing.assert_allclose(beta_l, [1.87510, 4.69409, 7.85476], atol=1e-5)
    return beta_l**2 * math.sqrt(p.flexural_rigidity / (p.mass_per_length * p.arm_length**4))


def test_consistent_model_converges_to_clamped_free_cantilever() -> None:
    base = ArmParameters(payload_mass=0.0)
    exact = _cantilever_frequencies(base, 3)
    errors = []
    for n in (2, 4, 8, 16):
        model = assemble_beam(base.replace(elements=n))
        hub = model.dof_names.index("hub_angle")
        keep = [k for k in range(model.n_dof) if k != hub]  # hub DOF removed: hub held fixed
        lam = scipy.linalg.eigh(
            model.stiffness[np.ix_(keep, keep)], model.mass[np.ix_(keep, keep)], eigvals_only=True
        )
        errors.append(np.sqrt(lam[:3]) / exact - 1.0)
    errors_arr = np.array(errors)
    assert np.all(errors_arr > 0.0)  # Rayleigh-Ritz: the FE frequencies are upper bounds
    assert np.all(np.diff(errors_arr, axis=0) < 0.0)  # decreasing with n
    assert np.all(errors_arr[-1] < 5e-5)  # small at n = 16
    # cubic Hermite elements: frequency error O(h^4), i.e. about 16x per halving of h
    assert np.all(errors_arr[-2] / errors_arr[-1] > 12.0)


def test_huge_hub_inertia_gives_the_clamped_cantilever() -> None:
    base = ArmParameters(payload_mass=0.0, hub_inertia=1e6, elements=16)
    exact = _cantilever_frequencies(base, 3)
    omega = beam_modal_data(assemble_beam(base)).omega
    np.testing.assert_allclose(omega[1:4], exact, rtol=5e-5)


def test_static_tip_load_deflection_is_exact_at_a_non_node_sensor() -> None:
    # Hermite cubics represent the cubic static deflection exactly: w(x) = F x^2 (3L - x) / (6 EI)
    p = ArmParameters(payload_mass=0.0, elements=3, sensor_position=0.1)
    model = assemble_beam(p)
    tip = model.dof_names.index("deflection_3")
    flex = list(range(1, model.n_dof))  # all but hub_angle
    force = np.zeros(len(flex))
    force[flex.index(tip)] = 2.0
    q = np.zeros(model.n_dof)
    q[flex] = np.linalg.solve(model.stiffness[np.ix_(flex, flex)], force)
    x, length, ei = 0.1, p.arm_length, p.flexural_rigidity
    assert model.sensor_displacement_row @ q == pytest.approx(
        2.0 * x**2 * (3.0 * length - x) / (6.0 * ei), rel=1e-12
    )
    assert q[tip] == pytest.approx(2.0 * length**3 / (3.0 * ei), rel=1e-12)


# --------------------------------------------------------------------------- matrix properties


@pytest.mark.parametrize(
    ("params", "formulation"),
    [
        (TABLE2_TIP, "consistent"),
        (ArmParameters(elements=7, payload_inertia=3e-5, rotor_inertia=1e-4), "consistent"),
        (ArmParameters(elements=5, rotor_inertia=1.5e-4, coupling_stiffness=900.0), "consistent"),
        (PUBLISHED_PARAMETERS, "published"),
    ],
)
def test_mass_is_spd_and_stiffness_has_exactly_one_zero_eigenvalue(
    params: ArmParameters, formulation: str
) -> None:
    model = assemble_beam(params, formulation=formulation)  # type: ignore[arg-type]
    m, k = model.mass, model.stiffness
    assert np.array_equal(m, m.T)
    assert np.array_equal(k, k.T)
    assert np.min(np.linalg.eigvalsh(m)) > 0.0
    lam = np.linalg.eigvalsh(k)
    scale = np.max(lam)
    assert np.min(lam) > -1e-12 * scale
    assert np.count_nonzero(np.abs(lam) <= 1e-10 * scale) == 1
    np.testing.assert_allclose(k @ model.rigid_rotation, 0.0, atol=1e-12 * scale)


def test_beam_model_rejects_asymmetric_or_indefinite_mass() -> None:
    good = assemble_beam(TABLE2_TIP)
    fields = {
        "stiffness": good.stiffness,
        "input": good.input,
        "dof_names": good.dof_names,
        "parameters": good.parameters,
        "formulation": "consistent",
        "motor_angle_row": good.motor_angle_row,
        "sensor_displacement_row": good.sensor_displacement_row,
    }
    bad = np.array(good.mass)
    bad[0, 1] += 1e-3
    with pytest.raises(ModelError, match="'mass' is not symmetric"):
        BeamModel(mass=bad, **fields)  # type: ignore[arg-type]
    with pytest.raises(ModelError, match="'mass' is not positive definite"):
        BeamModel(mass=good.mass - 2.0 * np.eye(good.n_dof), **fields)  # type: ignore[arg-type]


def test_unknown_formulation_is_rejected() -> None:
    with pytest.raises(ModelError, match="'formulation' must be one of"):
        assemble_beam(TABLE2_TIP, formulation="printed")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"payload_position": 0.18}, "payload must sit at the tip"),
        ({"payload_inertia": 1e-4}, "payload_inertia must be 0"),
        ({"rotor_inertia": 1e-4, "coupling_stiffness": 1e3}, "coupling_stiffness must be inf"),
        ({"sensor_position": 0.1}, "sensor must sit on a node"),
    ],
)
def test_published_rejects_what_the_printed_matrices_do_not_describe(
    change: dict[str, float], match: str
) -> None:
    with pytest.raises(ModelError, match=match):
        assemble_beam(PUBLISHED_PARAMETERS.replace(**change), formulation="published")


# --------------------------------------------------------------------------- rigid body


@pytest.mark.parametrize(
    "params",
    [
        TABLE2_TIP,
        ArmParameters(elements=4, payload_position=0.19),  # 0.19 / 0.05875 = 3.23: element 4
        ArmParameters(elements=6, payload_position=0.0731, payload_inertia=2e-4),
        ArmParameters(elements=4, payload_position=0.19, rotor_inertia=1.5e-4),
        ArmParameters(
            elements=4, payload_position=0.19, rotor_inertia=1.5e-4, coupling_stiffness=1e3
        ),
    ],
)
def test_rigid_mode_modal_mass_is_the_total_inertia(params: ArmParameters) -> None:
    model = assemble_beam(params)
    data = beam_modal_data(model)
    assert data.omega[0] == 0.0
    assert data.omega[1] > 100.0
    expected = _exact_inertia(params)
    # mass-normalised rigid mode: phi0 = r / sqrt(J), b^T phi0 = 1 / sqrt(J)
    assert 1.0 / data.actuator[0] ** 2 == pytest.approx(expected, rel=1e-12)
    r = model.rigid_rotation
    assert r @ model.mass @ r == pytest.approx(expected, rel=1e-12)
    assert params.rigid_body_inertia == pytest.approx(expected, rel=1e-14)


# --------------------------------------------------------------------------- payload position


def test_payload_inside_an_element_uses_the_shape_functions_there() -> None:
    # payload at the middle of element 2: N(l/2) = [1/2, l/8, 1/2, -l/8] (closed form)
    n, length = 4, 0.235
    l = length / n  # noqa: E741
    r_p = 1.5 * l
    empty = assemble_beam(ArmParameters(elements=n, payload_mass=0.0, payload_position=r_p))
    loaded = assemble_beam(ArmParameters(elements=n, payload_mass=0.7, payload_position=r_p))
    names = ["hub_angle", "deflection_1", "slope_1", "deflection_2", "slope_2"]
    idx = [empty.dof_names.index(name) for name in names]
    v = np.array([r_p, 0.5, l / 8.0, 0.5, -l / 8.0])
    expected = np.array(empty.mass)
    expected[np.ix_(idx, idx)] += 0.7 * np.outer(v, v)
    np.testing.assert_allclose(loaded.mass, expected, rtol=0.0, atol=1e-15)
    np.testing.assert_array_equal(loaded.stiffness, empty.stiffness)


def test_payload_at_a_node_equals_the_nodal_mass_model() -> None:
    # L = 0.24, n = 4: node 3 at 0.18 m (0.18 / 0.06 is 2.9999999999999996 in floating point)
    base = ArmParameters(arm_length=0.24, elements=4, sensor_position=0.24)
    m_p, j_p, r_p = 1.049, 3e-4, 0.18
    empty = assemble_beam(base.replace(payload_mass=0.0, payload_position=r_p))
    loaded = assemble_beam(
        base.replace(payload_mass=m_p, payload_position=r_p, payload_inertia=j_p)
    )
    h, w, t = (empty.dof_names.index(k) for k in ("hub_angle", "deflection_3", "slope_3"))
    expected = np.array(empty.mass)
    expected[np.ix_([h, w], [h, w])] += m_p * np.array([[r_p**2, r_p], [r_p, 1.0]])
    expected[np.ix_([h, t], [h, t])] += j_p * np.ones((2, 2))  # (theta' + w'(r_p)')^2
    np.testing.assert_allclose(loaded.mass, expected, rtol=0.0, atol=1e-15)


def test_moving_the_payload_across_a_node_changes_frequencies_continuously() -> None:
    base = ArmParameters(elements=4, payload_inertia=1e-4)
    node = 3 * base.arm_length / 4
    at_node = beam_modal_data(assemble_beam(base.replace(payload_position=node))).omega[1:]
    for eps in (1e-6, 1e-9):
        for side in (-1.0, 1.0):
            moved = base.replace(payload_position=node + side * eps)
            omega = beam_modal_data(assemble_beam(moved)).omega[1:]
            # d(omega)/d(r_p) is bounded: the change is O(eps)
            assert np.max(np.abs(omega / at_node - 1.0)) < 1e3 * eps
    # and the payload does move the frequencies: 2 mm changes the first mode by > 0.5 %
    far = beam_modal_data(assemble_beam(base.replace(payload_position=node + 2e-3))).omega[1]
    assert abs(far / at_node[0] - 1.0) > 5e-3


def test_hermite_shape_functions_interpolate_nodal_values() -> None:
    l = 0.07  # noqa: E741
    np.testing.assert_allclose(hermite_shape_functions(0.0, l), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(hermite_shape_functions(l, l), [0.0, 0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(
        hermite_shape_functions([0.0, l], l, derivative=1),
        [[0, 1, 0, 0], [0, 0, 0, 1]],
        atol=1e-14,
    )
    # N reproduces the cubic x^3 from its nodal values and slopes
    s = np.linspace(0.0, l, 7)
    nodal = np.array([0.0, 0.0, l**3, 3 * l**2])
    np.testing.assert_allclose(hermite_shape_functions(s, l) @ nodal, s**3, atol=1e-16)
    curvature = hermite_shape_functions(s, l, derivative=2) @ nodal
    np.testing.assert_allclose(curvature, 6 * s, atol=1e-12)
    with pytest.raises(ModelError, match="'derivative' must be 0, 1 or 2"):
        hermite_shape_functions(s, l, derivative=3)


# --------------------------------------------------------------------------- rotor coupling


def test_finite_coupling_adds_a_mode_that_converges_to_the_rigid_rotor() -> None:
    base = ArmParameters(elements=4, payload_position=0.19, rotor_inertia=1.5e-4)
    rigid = beam_modal_data(assemble_beam(base))
    soft = beam_modal_data(assemble_beam(base.replace(coupling_stiffness=1e3)))
    assert soft.n_modes == rigid.n_modes + 1
    # softening can only lower frequencies (Rayleigh); the extra mode lies below the rigid 3rd
    assert np.all(soft.omega[1 : rigid.n_modes] < rigid.omega[1:] * (1 + 1e-12))
    previous = np.inf
    for k in (1e5, 1e7, 1e9):
        stiff = beam_modal_data(assemble_beam(base.replace(coupling_stiffness=k)))
        error = np.max(np.abs(stiff.omega[1:6] / rigid.omega[1:6] - 1.0))
        assert error < previous
        previous = error
        # the coupling mode goes to infinity like sqrt(k (1/J_m + 1/J_h))
        assert stiff.omega[-1] > 0.9 * math.sqrt(k / base.rotor_inertia)
    assert previous < 1e-5
    # the rigid case is the one where the rotor inertia simply adds to the hub
    lumped = beam_modal_data(
        assemble_beam(base.replace(rotor_inertia=0.0, hub_inertia=base.hub_inertia + 1.5e-4))
    )
    np.testing.assert_allclose(rigid.omega, lumped.omega, rtol=1e-13)


def test_torque_acts_on_the_rotor_and_the_motor_angle_is_the_rotor_angle() -> None:
    model = assemble_beam(
        ArmParameters(elements=3, rotor_inertia=1.5e-4, coupling_stiffness=1e3)
    )
    assert model.dof_names[:2] == ("rotor_angle", "hub_angle")
    np.testing.assert_array_equal(model.input, np.eye(model.n_dof)[0])
    np.testing.assert_array_equal(model.motor_angle_row, np.eye(model.n_dof)[0])
    assert model.stiffness[0, 0] == 1e3
    assert model.stiffness[0, 1] == -1e3


def test_config_coupling_mode_sits_at_the_notch_frequency() -> None:
    params = load_arm_parameters(CONFIG)
    assert math.isfinite(params.coupling_stiffness)
    model = assemble_beam(params)
    lam, phi = scipy.linalg.eigh(model.stiffness, model.mass)
    k = params.coupling_stiffness
    spring_share = k * (phi[0] - phi[1]) ** 2 / np.einsum("im,ij,jm->m", phi, model.stiffness, phi)
    mode = int(np.nanargmax(np.where(lam > 1.0, spring_share, np.nan)))
    assert spring_share[mode] > 0.9  # the mode is the rotor-hub coupling mode
    assert math.sqrt(lam[mode]) == pytest.approx(2640.0, rel=1e-3)


# --------------------------------------------------------------------------- state space, modes


def test_state_space_structure_and_outputs() -> None:
    params = ArmParameters(elements=5, payload_position=0.19, sensor_position=0.2)
    model = assemble_beam(params)
    plant = beam_state_space(model)
    d = model.n_dof
    assert plant.n_states == 2 * d
    assert plant.input_names == ("torque",)
    assert plant.output_names == (
        "motor_angle", "motor_velocity", "arm_displacement", "arm_acceleration"
    )
    assert plant.output_units == ("rad", "rad/s", "m", "m/s^2")
    assert plant.state_names[:2] == ("hub_angle", "deflection_1")
    assert plant.state_names[d] == "hub_angle_rate"
    np.testing.assert_array_equal(plant.A[:d, d:], np.eye(d))
    scale = np.max(np.abs(model.stiffness))
    np.testing.assert_allclose(model.mass @ plant.A[d:, :d], -model.stiffness, atol=1e-10 * scale)
    np.testing.assert_allclose(model.mass @ plant.B[d:, 0], model.input, atol=1e-12)
    # against the receptance (K - w^2 M)^-1 b of eq. (42): angle, velocity = j w * angle,
    # displacement, acceleration = -w^2 * displacement (checks C and the feedthrough D)
    omega = np.array([30.0, 400.0, 3000.0, 2e4])
    h = _response(plant, omega)
    angle = _direct(model, model.motor_angle_row, omega)
    disp = _direct(model, model.sensor_displacement_row, omega)
    np.testing.assert_allclose(h[0], angle, rtol=1e-9)
    np.testing.assert_allclose(h[1], 1j * omega * angle, rtol=1e-9)
    np.testing.assert_allclose(h[2], disp, rtol=1e-9)
    np.testing.assert_allclose(h[3], -(omega**2) * disp, rtol=1e-9)
    assert plant.D[3, 0] != 0.0
    # a rigid rotation moves the sensor point by r_s
    assert model.sensor_displacement_row @ model.rigid_rotation == pytest.approx(0.2, rel=1e-15)
    assert plant.metadata["formulation"] == "consistent"
    assert plant.metadata["load_position"] == 0.19


def test_modal_data_reproduces_the_state_space_response() -> None:
    params = ArmParameters(
        elements=6, payload_position=0.187, rotor_inertia=1.5e-4, coupling_stiffness=982.5
    )
    model = assemble_beam(params)
    data = beam_modal_data(model)
    assert data.n_modes == model.n_dof
    assert np.all(data.actuator >= 0.0)  # normalised signs
    assert data.sensor_names == ("motor_angle", "arm_displacement")
    assert data.metadata["source"] == "analytical"
    assert data.metadata["elements"] == 6
    assert data.metadata["load_position"] == 0.187
    assert data.metadata["formulation"] == "consistent"
    omega = np.array([50.0, 700.0, 2000.0, 9000.0])
    # mass-normalised modes: G(jw) = sum_i c_i b_i / (omega_i^2 - w^2)
    den = data.omega[:, None] ** 2 - omega[None, :] ** 2
    for name, row in (
        ("motor_angle", model.motor_angle_row),
        ("arm_displacement", model.sensor_displacement_row),
    ):
        modal = np.sum((data.sensor(name) * data.actuator)[:, None] / den, axis=0)
        np.testing.assert_allclose(modal, _direct(model, row, omega), rtol=1e-9)


def test_beam_poles_equal_eig_of_a() -> None:
    model = assemble_beam(ArmParameters(elements=3, payload_inertia=1e-4))
    poles = beam_poles(model)
    eig = beam_state_space(model).poles()
    np.testing.assert_allclose(_flexible(poles), _flexible(eig), rtol=1e-9)
    assert np.all(np.abs(poles[:-1]) <= np.abs(poles[1:]))  # sorted by magnitude
