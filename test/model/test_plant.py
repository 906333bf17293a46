"""Tests of the continuous plant and its NPZ file format (flexarm_ros.model.plant)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.errors import ModelError, PlantFileError
from flexarm_ros.model.plant import Plant, evaluate_state_space, load_plant, save_plant

RNG = np.random.default_rng(20210415)


def _small_plant() -> Plant:
    """A 4-state, 2-input, 3-output plant with well separated, damped poles."""
    poles = np.array([-1.0, -2.5, -7.0, -12.0])
    basis = np.linalg.qr(RNG.standard_normal((4, 4)))[0] + 2.0 * np.eye(4)  # cond ~ few
    a = basis @ np.diag(poles) @ np.linalg.inv(basis)
    return Plant(
        a,
        RNG.standard_normal((4, 2)),
        RNG.standard_normal((3, 4)),
        RNG.standard_normal((3, 2)),
        input_names=("torque", "disturbance"),
        output_names=("motor_angle", "motor_velocity", "arm_acceleration"),
        state_names=("a", "b", "c", "d"),
        input_units=("N m", "N m"),
        output_units=("rad", "rad/s", "m/s^2"),
        metadata={"load_position": 0.19, "source": "test", "kept_modes": [0, 1, 2]},
    )


def _rigid_body(inertia: float) -> Plant:
    """Double integrator J theta'' = tau with outputs angle and velocity."""
    return Plant(
        [[0.0, 1.0], [0.0, 0.0]],
        [[0.0], [1.0 / inertia]],
        [[1.0, 0.0], [0.0, 1.0]],
        [[0.0], [0.0]],
        input_names=("torque",),
        output_names=("motor_angle", "motor_velocity"),
    )


# ------------------------------------------------------------------------------ round trip


def test_save_load_round_trip_keeps_arrays_names_and_metadata(tmp_path: Path) -> None:
    plant = _small_plant()
    path = save_plant(tmp_path / "sub" / "plant.npz", plant)
    assert path.is_file()
    back = load_plant(path)
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plant, name))
    assert back.input_names == plant.input_names
    assert back.output_names == plant.output_names
    assert back.state_names == plant.state_names
    assert back.input_units == plant.input_units
    assert back.output_units == plant.output_units
    assert back.metadata == {"load_position": 0.19, "source": "test", "kept_modes": [0, 1, 2]}
    assert all(type(n) is str for n in back.output_names)


def test_plain_abcd_file_from_another_tool_loads_with_default_names(tmp_path: Path) -> None:
    a = np.array([[0.0, 1.0], [-4.0, -0.4]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 3.0]])
    d = np.zeros((3, 1))
    path = tmp_path / "other_tool.npz"
    np.savez(path, A=a, B=b, C=c, D=d)
    plant = load_plant(path)
    np.testing.assert_array_equal(plant.A, a)
    np.testing.assert_array_equal(plant.C, c)
    assert plant.input_names == ("u0",)
    assert plant.output_names == ("y0", "y1", "y2")
    assert plant.state_names == ("x0", "x1")
    assert plant.metadata == {}
    assert (plant.n_states, plant.n_inputs, plant.n_outputs) == (2, 1, 3)


def test_integer_matrices_are_accepted_as_float(tmp_path: Path) -> None:
    path = tmp_path / "ints.npz"
    np.savez(path, A=np.array([[0, 1], [-2, -3]]), B=np.array([[0], [1]]),
             C=np.array([[1, 0]]), D=np.array([[0]]))
    plant = load_plant(path)
    assert plant.A.dtype == np.float64
    np.testing.assert_array_equal(plant.poles(), np.array([-1.0, -2.0]))


# -------------------------------------------------------------------------- bad files


def _write(path: Path, **arrays: object) -> Path:
    np.savez(path, **arrays)
    return path


def _abcd() -> dict[str, np.ndarray]:
    return {
        "A": np.array([[0.0, 1.0], [-4.0, -0.4]]),
        "B": np.array([[0.0], [1.0]]),
        "C": np.array([[1.0, 0.0]]),
        "D": np.array([[0.0]]),
    }


def test_missing_file_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "nope.npz"
    with pytest.raises(PlantFileError, match=r"nope\.npz' does not exist"):
        load_plant(path)


def test_text_file_is_not_an_npz(tmp_path: Path) -> None:
    path = tmp_path / "plant.npz"
    path.write_text("A = [[0, 1], [0, 0]]\n")
    with pytest.raises(PlantFileError, match="is not a readable NPZ archive"):
        load_plant(path)


def test_truncated_archive_is_not_an_npz(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.savez(buf, **_abcd())
    path = tmp_path / "truncated.npz"
    path.write_bytes(buf.getvalue()[: len(buf.getvalue()) // 2])
    with pytest.raises(PlantFileError, match="is not a readable NPZ archive"):
        load_plant(path)


def test_single_npy_array_is_not_an_npz(tmp_path: Path) -> None:
    path = tmp_path / "a.npy"
    np.save(path, np.eye(2))
    with pytest.raises(PlantFileError, match=r"single NumPy array \(\.npy\), not an NPZ"):
        load_plant(path)


def test_missing_d_is_named(tmp_path: Path) -> None:
    arrays = _abcd()
    del arrays["D"]
    path = _write(tmp_path / "no_d.npz", **arrays)
    with pytest.raises(PlantFileError, match=r"lacks the required array\(s\) \['D'\]"):
        load_plant(path)


def test_shape_mismatch_is_named(tmp_path: Path) -> None:
    arrays = _abcd()
    arrays["C"] = np.array([[1.0, 0.0, 0.0]])  # (1, 3) for n = 2
    path = _write(tmp_path / "shape.npz", **arrays)
    match = r"inconsistent: Plant matrix C expected shape \(1, 2\)"
    with pytest.raises(PlantFileError, match=match):
        load_plant(path)


def test_nan_entry_is_named(tmp_path: Path) -> None:
    arrays = _abcd()
    arrays["B"] = np.array([[0.0], [math.nan]])
    path = _write(tmp_path / "nan.npz", **arrays)
    with pytest.raises(PlantFileError, match="Plant matrix B contains NaN or infinite"):
        load_plant(path)


def test_bad_metadata_json_is_named(tmp_path: Path) -> None:
    path = _write(tmp_path / "meta.npz", **_abcd(), metadata=np.array("{load_position: 0.19"))
    with pytest.raises(PlantFileError, match="metadata that is not JSON"):
        load_plant(path)


def test_metadata_that_is_not_an_object_is_rejected(tmp_path: Path) -> None:
    path = _write(tmp_path / "meta_list.npz", **_abcd(), metadata=np.array(json.dumps([1, 2])))
    with pytest.raises(PlantFileError, match="metadata that is not a JSON object"):
        load_plant(path)


def test_wrong_number_of_names_is_rejected(tmp_path: Path) -> None:
    path = _write(tmp_path / "names.npz", **_abcd(), output_names=np.array(["a", "b"]))
    with pytest.raises(PlantFileError, match="Expected 1 output names, found 2"):
        load_plant(path)


def test_non_numeric_matrix_is_rejected(tmp_path: Path) -> None:
    arrays = _abcd()
    arrays["A"] = np.array([["0", "1"], ["0", "0"]])
    path = _write(tmp_path / "strings.npz", **arrays)
    with pytest.raises(PlantFileError, match="array A is not numeric"):
        load_plant(path)


def test_complex_matrix_is_rejected(tmp_path: Path) -> None:
    arrays = _abcd()
    arrays["A"] = arrays["A"] + 1e-3j
    path = _write(tmp_path / "complex.npz", **arrays)
    with pytest.raises(PlantFileError, match="Plant matrix A must be real"):
        load_plant(path)


def test_constructor_rejects_non_2d_and_inconsistent_matrices() -> None:
    with pytest.raises(ModelError, match="must be 2-D"):
        Plant(np.zeros(2), np.zeros((2, 1)), np.zeros((1, 2)), np.zeros((1, 1)))
    with pytest.raises(ModelError, match=r"Plant matrix D expected shape \(1, 1\)"):
        Plant(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros((1, 2)), np.zeros((1, 2)))


# ------------------------------------------------------------------- frequency response


def test_frequency_response_equals_direct_solve() -> None:
    plant = _small_plant()
    omega = np.logspace(-2, 3, 37)
    got = plant.frequency_response(omega)
    assert got.shape == (3, 2, omega.size)
    eye = np.eye(plant.n_states)
    for k, w in enumerate(omega):
        ref = plant.C @ np.linalg.solve(1j * w * eye - plant.A, plant.B) + plant.D
        np.testing.assert_allclose(got[:, :, k], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_evaluate_state_space_at_complex_points() -> None:
    plant = _small_plant()
    s = np.array([0.3 + 2.0j, -0.5 + 0.1j, 4.0, 1e3j])
    got = evaluate_state_space(plant.A, plant.B, plant.C, plant.D, s)
    eye = np.eye(plant.n_states)
    for k, sk in enumerate(s):
        ref = plant.C @ np.linalg.solve(sk * eye - plant.A, plant.B) + plant.D
        np.testing.assert_allclose(got[:, :, k], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_frequency_response_of_rigid_body_is_one_over_js() -> None:
    inertia = 0.04352
    plant = _rigid_body(inertia)
    omega = np.logspace(-3, 5, 50)
    resp = plant.frequency_response(omega)
    s = 1j * omega
    np.testing.assert_allclose(resp[1, 0], 1.0 / (inertia * s), rtol=1e-12)
    np.testing.assert_allclose(resp[0, 0], 1.0 / (inertia * s**2), rtol=1e-12)


def test_frequency_response_of_badly_scaled_oscillator() -> None:
    # Physical-coordinate scaling as in eq. (44): ||A|| ~ w^2 = 1e10;
    # closed form w^2 / (s^2 + 2 zeta w s + w^2).
    w, zeta = 1e5, 1e-3
    plant = Plant([[0.0, 1.0], [-(w**2), -2 * zeta * w]], [[0.0], [w**2]], [[1.0, 0.0]], [[0.0]])
    omega = np.array([1.0, 1e3, 0.9e5, 1e5, 1.1e5, 1e7])
    s = 1j * omega
    ref = w**2 / (s**2 + 2 * zeta * w * s + w**2)
    np.testing.assert_allclose(plant.frequency_response(omega)[0, 0], ref, rtol=1e-10)


def test_zero_state_plant_is_pure_feedthrough() -> None:
    plant = Plant(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((2, 0)), [[2.0], [-3.0]])
    resp = plant.frequency_response([1.0, 10.0])
    np.testing.assert_array_equal(resp[:, 0, :], [[2.0, 2.0], [-3.0, -3.0]])


# -------------------------------------------------------------------------- helpers


def test_select_picks_named_outputs_and_inputs() -> None:
    plant = _small_plant()
    sub = plant.select(outputs=["arm_acceleration", "motor_angle"], inputs=["disturbance"])
    assert sub.output_names == ("arm_acceleration", "motor_angle")
    assert sub.output_units == ("m/s^2", "rad")
    omega = np.array([0.5, 5.0])
    np.testing.assert_allclose(
        sub.frequency_response(omega)[:, 0], plant.frequency_response(omega)[[2, 0], 1],
        rtol=1e-13,
    )
    with pytest.raises(ModelError, match="Plant has no output 'arm_displacement'"):
        plant.select(outputs=["arm_displacement"])


def test_poles_are_the_eigenvalues_sorted_by_magnitude() -> None:
    plant = _small_plant()
    np.testing.assert_allclose(plant.poles(), [-1.0, -2.5, -7.0, -12.0], rtol=1e-12)
    osc = Plant([[0.0, 1.0], [-25.0, -6.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    np.testing.assert_allclose(osc.poles(), [-3.0 - 4.0j, -3.0 + 4.0j], rtol=1e-12)
