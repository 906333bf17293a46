"""Tests of modal data and its NPZ file format (flexarm_ros.model.modal)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.errors import ModelError, PlantFileError
from flexarm_ros.model.modal import (
    ARM_DISPLACEMENT,
    MOTOR_ANGLE,
    ModalData,
    load_modal_data,
    save_modal_data,
)


def _arrays() -> dict[str, np.ndarray]:
    """Four modes (one rigid), two sensors, as an FEA export would hold them."""
    return {
        "omega": np.array([0.0, 281.1, 1669.4, 2640.1]),
        "actuator": np.array([4.79, 19.0, -6.0, 79.0]),
        "sensors": np.array([[4.79, 19.0, -6.0, 79.0], [1.13, -0.77, 4.04, -0.26]]),
        "sensor_names": np.array([MOTOR_ANGLE, ARM_DISPLACEMENT]),
        "sensor_units": np.array(["rad", "m"]),
    }


def _modal() -> ModalData:
    a = _arrays()
    return ModalData(
        a["omega"], a["actuator"], a["sensors"], tuple(a["sensor_names"]),
        tuple(a["sensor_units"]), {"load_position": 0.19, "source": "fea"},
    )


def test_round_trip_keeps_everything(tmp_path: Path) -> None:
    data = _modal()
    path = save_modal_data(tmp_path / "d" / "modal.npz", data)
    back = load_modal_data(path)
    np.testing.assert_array_equal(back.omega, data.omega)
    np.testing.assert_array_equal(back.actuator, data.actuator)
    np.testing.assert_array_equal(back.sensors, data.sensors)
    assert back.sensor_names == (MOTOR_ANGLE, ARM_DISPLACEMENT)
    assert back.sensor_units == ("rad", "m")
    assert back.metadata == {"load_position": 0.19, "source": "fea"}
    assert all(type(n) is str for n in back.sensor_names)


def test_minimal_file_loads_with_empty_units(tmp_path: Path) -> None:
    a = _arrays()
    del a["sensor_units"]
    path = tmp_path / "minimal.npz"
    np.savez(path, **a)
    back = load_modal_data(path)
    assert back.sensor_units == ("", "")
    assert back.metadata == {}
    assert back.n_modes == 4


def test_accessors() -> None:
    data = _modal()
    np.testing.assert_array_equal(data.sensor(ARM_DISPLACEMENT), [1.13, -0.77, 4.04, -0.26])
    np.testing.assert_array_equal(data.rigid_body_modes(), [0])
    sub = data.subset([3, 0])
    np.testing.assert_array_equal(sub.omega, [0.0, 2640.1])
    np.testing.assert_array_equal(sub.sensors, [[4.79, 79.0], [1.13, -0.26]])
    signs = data.normalised_signs()
    np.testing.assert_array_equal(signs.actuator, [4.79, 19.0, 6.0, 79.0])
    np.testing.assert_array_equal(signs.sensors[1], [1.13, -0.77, -4.04, -0.26])
    with pytest.raises(ModelError, match="no sensor 'tip_angle'"):
        data.sensor("tip_angle")


def _bad(**changes: object) -> dict[str, object]:
    a: dict[str, object] = dict(_arrays())
    for key, value in changes.items():
        if value is None:
            del a[key]
        else:
            a[key] = value
    return a


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"actuator": np.ones(3)}, r"'actuator' expected shape \(4,\) but found \(3,\)"),
        ({"sensors": np.ones((2, 5))}, r"'sensors' expected shape \(s, 4\) but found \(2, 5\)"),
        ({"omega": np.array([0.0, 1669.4, 281.1, 2640.1])}, "must be in ascending order"),
        ({"omega": np.array([-1.0, 281.1, 1669.4, 2640.1])}, "must be >= 0"),
        ({"omega": np.array([0.0, math.nan, 1669.4, 2640.1])}, "'omega' contains NaN"),
        ({"sensors": np.array([[1.0, 2.0, 3.0, math.inf], [1.0, 2.0, 3.0, 4.0]])},
         "'sensors' contains NaN or infinite"),
        ({"sensor_names": np.array([MOTOR_ANGLE])}, "2 sensor rows but 1 sensor names"),
        ({"sensor_names": np.array([MOTOR_ANGLE, MOTOR_ANGLE])}, "sensor names must be unique"),
        ({"sensor_units": np.array(["rad"])}, "2 sensors but 1 units"),
        ({"omega": np.zeros(0), "actuator": np.zeros(0), "sensors": np.zeros((2, 0))},
         "at least one mode"),
        ({"omega": None}, r"lacks the required array\(s\) \['omega'\]"),
        ({"sensors": None, "sensor_names": None},
         r"lacks the required array\(s\) \['sensors', 'sensor_names'\]"),
        ({"metadata": np.array("{not json")}, "metadata that is not JSON"),
    ],
)
def test_malformed_files_are_rejected(
    tmp_path: Path, changes: dict[str, object], match: str
) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, **_bad(**changes))
    with pytest.raises(PlantFileError, match=match) as info:
        load_modal_data(path)
    assert "bad.npz" in str(info.value)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(PlantFileError, match=r"missing\.npz' does not exist"):
        load_modal_data(tmp_path / "missing.npz")
    text = tmp_path / "text.npz"
    text.write_text("omega: [0, 1]\n")
    with pytest.raises(PlantFileError, match="is not a readable NPZ archive"):
        load_modal_data(text)
    npy = tmp_path / "omega.npy"
    np.save(npy, np.arange(3.0))
    with pytest.raises(PlantFileError, match="not an NPZ archive"):
        load_modal_data(npy)


def test_constructor_validates_like_the_loader() -> None:
    a = _arrays()
    with pytest.raises(ModelError, match="ascending"):
        ModalData(a["omega"][::-1], a["actuator"], a["sensors"], (MOTOR_ANGLE, ARM_DISPLACEMENT))
    with pytest.raises(ModelError, match="'actuator' contains NaN"):
        ModalData(a["omega"], [0.0, 1.0, math.nan, 1.0], a["sensors"],
                  (MOTOR_ANGLE, ARM_DISPLACEMENT))
