"""Modal data: eigenfrequencies and mode shapes at the actuator and sensor DOFs, and its file format.

This is what every FEA package exports (Abaqus, CalculiX, Code_Aster, OOFELIE) and what the
ROM builder (:mod:`flexarm_ros.model.rom`, sec. 2.3.2) consumes. Mode shapes are
**mass-normalised** (``phi^T M phi = I``), so that each mode obeys

    eta_i'' + 2 zeta_i omega_i eta_i' + omega_i^2 eta_i = phi_i(actuator) * tau,

and a sensor reads ``sum_i phi_i(sensor) * eta_i``.

File format (``.npz``, see :func:`save_modal_data`):

* ``omega`` (k,): natural frequencies [rad/s], ascending; rigid-body modes have ``omega = 0``;
* ``actuator`` (k,): mode shape at the actuator DOF (hub/rotor rotation) [rad/sqrt(kg m^2)];
* ``sensors`` (s, k): mode shapes at the sensor DOFs, one row per sensor;
* ``sensor_names`` (s,): names, e.g. ``motor_angle`` [rad] and ``arm_displacement`` [m];
* ``sensor_units`` (s,): units of a sensor displacement per unit modal coordinate;
* optional ``metadata``: 0-d string array holding a JSON object (load position, source...).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ModelError, PlantFileError
from flexarm_ros.npz import read_npz

__all__ = [
    "MOTOR_ANGLE",
    "ARM_DISPLACEMENT",
    "ModalData",
    "load_modal_data",
    "save_modal_data",
]

#: Sensor name of the motor (encoder) angle, collocated with the actuator.
MOTOR_ANGLE = "motor_angle"
#: Sensor name of the arm's tangential displacement at the accelerometer.
ARM_DISPLACEMENT = "arm_displacement"


@dataclass(frozen=True)
class ModalData:
    """Natural frequencies and mass-normalised mode shapes at actuator and sensor DOFs.

    Parameters
    ----------
    omega : array_like
        Natural frequencies [rad/s], shape (k,), ascending, >= 0 (0 for rigid-body modes).
    actuator : array_like
        Mode shapes at the actuated DOF, shape (k,).
    sensors : array_like
        Mode shapes at the sensor DOFs, shape (s, k).
    sensor_names : sequence of str
        One name per sensor row (``motor_angle``, ``arm_displacement``...).
    sensor_units : sequence of str, optional
        Unit of each sensor's displacement.
    metadata : dict, optional
        JSON-serialisable provenance (``load_position`` [m], ``source``...).
    """

    omega: NDArray[np.float64]
    actuator: NDArray[np.float64]
    sensors: NDArray[np.float64]
    sensor_names: tuple[str, ...]
    sensor_units: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        omega = np.array(self.omega, dtype=float).ravel()
        actuator = np.array(self.actuator, dtype=float).ravel()
        sensors = np.atleast_2d(np.array(self.sensors, dtype=float))
        k = omega.size
        if k == 0:
            raise ModelError("Modal data must hold at least one mode, found none.")
        if actuator.shape != (k,):
            msg = f"Modal data: 'actuator' expected shape ({k},) but found {actuator.shape}."
            raise ModelError(msg)
        if sensors.ndim != 2 or sensors.shape[1] != k:
            msg = f"Modal data: 'sensors' expected shape (s, {k}) but found {sensors.shape}."
            raise ModelError(msg)
        for name, arr in (("omega", omega), ("actuator", actuator), ("sensors", sensors)):
            if not np.all(np.isfinite(arr)):
                msg = f"Modal data: {name!r} contains NaN or infinite entries."
                raise ModelError(msg)
        if np.any(omega < 0.0):
            msg = f"Modal data: natural frequencies must be >= 0, found {omega[omega < 0]!r}."
            raise ModelError(msg)
        if np.any(np.diff(omega) < 0.0):
            raise ModelError("Modal data: natural frequencies must be in ascending order.")
        names = tuple(str(n) for n in self.sensor_names)
        if len(names) != sensors.shape[0]:
            msg = (
                f"Modal data: {sensors.shape[0]} sensor rows but {len(names)} sensor names "
                f"{names!r}."
            )
            raise ModelError(msg)
        if len(set(names)) != len(names):
            msg = f"Modal data: sensor names must be unique, found {names!r}."
            raise ModelError(msg)
        units = tuple(str(u) for u in self.sensor_units) or ("",) * len(names)
        if len(units) != len(names):
            msg = f"Modal data: {len(names)} sensors but {len(units)} units {units!r}."
            raise ModelError(msg)
        for arr in (omega, actuator, sensors):
            arr.setflags(write=False)
        object.__setattr__(self, "omega", omega)
        object.__setattr__(self, "actuator", actuator)
        object.__setattr__(self, "sensors", sensors)
        object.__setattr__(self, "sensor_names", names)
        object.__setattr__(self, "sensor_units", units)

    @property
    def n_modes(self) -> int:
        """Number of modes k."""
        return int(self.omega.size)

    def sensor(self, name: str) -> NDArray[np.float64]:
        """Mode shape row of the sensor ``name`` (shape (k,))."""
        try:
            return self.sensors[self.sensor_names.index(name)]
        except ValueError as err:
            msg = f"Modal data has no sensor {name!r}; sensors are {self.sensor_names!r}."
            raise ModelError(msg) from err

    def rigid_body_modes(self, tolerance: float = 1e-6) -> NDArray[np.intp]:
        """Indices of rigid-body modes: ``omega <= tolerance * max(omega)``."""
        scale = float(np.max(self.omega)) if self.omega.size else 0.0
        return np.flatnonzero(self.omega <= tolerance * max(scale, 1.0))

    def subset(self, modes: ArrayLike) -> ModalData:
        """Return the modal data restricted to the mode indices ``modes`` (kept in order)."""
        idx = np.sort(np.asarray(modes, dtype=int).ravel())
        return ModalData(
            self.omega[idx],
            self.actuator[idx],
            self.sensors[:, idx],
            self.sensor_names,
            self.sensor_units,
            dict(self.metadata),
        )

    def normalised_signs(self) -> ModalData:
        """Return a copy whose mode shapes have a non-negative actuator entry (sign convention).

        Mode shapes are defined up to sign; fixing the sign makes modal data from neighbouring
        load positions comparable and interpolable.
        """
        sign = np.where(self.actuator < 0.0, -1.0, 1.0)
        return ModalData(
            self.omega,
            self.actuator * sign,
            self.sensors * sign[None, :],
            self.sensor_names,
            self.sensor_units,
            dict(self.metadata),
        )


def save_modal_data(path: str | Path, data: ModalData) -> Path:
    """Write modal data to an NPZ file (format in the module docstring); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(
            fh,
            omega=data.omega,
            actuator=data.actuator,
            sensors=data.sensors,
            sensor_names=np.array(data.sensor_names, dtype=str),
            sensor_units=np.array(data.sensor_units, dtype=str),
            metadata=np.array(json.dumps(data.metadata, sort_keys=True)),
        )
    return path


def load_modal_data(path: str | Path) -> ModalData:
    """Read a modal-data NPZ file.

    Raises
    ------
    PlantFileError
        If the file is missing or unreadable, lacks a required array, or its arrays are
        inconsistent (the message names the array and the problem).
    """
    content = read_npz(path, what="Modal data file", error=PlantFileError,
                       required=("omega", "actuator", "sensors", "sensor_names"),
                       kinds=dict.fromkeys(("omega", "actuator", "sensors"), "number"))
    arrays, metadata = content.arrays, content.metadata
    try:
        return ModalData(
            arrays["omega"],
            arrays["actuator"],
            arrays["sensors"],
            tuple(arrays["sensor_names"]),
            tuple(arrays.get("sensor_units", ())),
            metadata,
        )
    except (ModelError, ValueError, TypeError) as err:
        msg = f"{content.where} is inconsistent: {err}"
        raise PlantFileError(msg) from err
