"""Mechanical parameters of the flexible arm (Table 2 of the paper) and their YAML loader.

All quantities are SI (REP 103): m, kg, N m, rad. The YAML file is a ROS 2 parameter file
(``/**: ros__parameters: arm: {...}``) so that the same file configures the ``plant_sim`` node and
the offline ``flexarm`` command; a bare ``arm: {...}`` mapping is accepted as well.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from flexarm_ros.errors import ConfigError

__all__ = [
    "MAX_ELEMENTS",
    "ArmParameters",
    "PUBLISHED_PARAMETERS",
    "arm_parameters_from_mapping",
    "load_arm_parameters",
    "read_ros_parameters",
]

#: Largest number of beam elements accepted. The model is assembled and solved densely (a
#: generalised eigenproblem of order ~2n): 2000 elements took 45 s and 1.3 GB, 100000 run out of
#: memory, while 200 take a few seconds at most (4.8 s with 29 processes competing for 2 cores)
#: and the modes the ROM keeps have converged long before (the first three flexible natural
#: frequencies agree between 100 and 200 elements to 2e-8 relative).
MAX_ELEMENTS = 200


@dataclass(frozen=True)
class ArmParameters:
    """Parameters of the rotating flexible arm (sec. 2.1, Table 2).

    Parameters
    ----------
    hub_inertia : float
        Moment of inertia of the hub/flywheel about the rotation axis, J_h [kg m^2].
    arm_length : float
        Length of the flexible arm from the clamp at the hub, L [m].
    mass_per_length : float
        Arm mass per unit length, rho*S [kg/m].
    flexural_rigidity : float
        Bending stiffness of the arm, E*I [N m^2].
    payload_mass : float
        Point mass of the payload, m_p [kg].
    payload_position : float
        Distance of the payload's centre from the rotation axis along the arm, r_p [m]
        (the load-mass position, 0.18-0.20 m in the paper); any value in [0, L].
    payload_inertia : float
        Rotary inertia of the payload about its own centre, J_p [kg m^2] (0 for a point mass).
    sensor_position : float
        Distance of the accelerometer from the rotation axis along the arm, r_s [m].
    elements : int
        Number of Hermite-cubic beam elements, n, in ``[1, MAX_ELEMENTS]``.
    rotor_inertia : float
        Motor rotor inertia J_m [kg m^2]; with a rigid coupling it simply adds to the hub.
    coupling_stiffness : float
        Torsional stiffness of the shaft/disk coupling between rotor and hub [N m/rad];
        ``math.inf`` for a rigid connection (rotor and hub share one angle).
    """

    hub_inertia: float = 0.0024
    arm_length: float = 0.235
    mass_per_length: float = 8030.0 * 8.9274e-5
    flexural_rigidity: float = 190_295_301_291.7 * 6.5182e-11
    payload_mass: float = 1.049
    payload_position: float = 0.19
    payload_inertia: float = 0.0
    sensor_position: float = 0.235
    elements: int = 4
    rotor_inertia: float = 0.0
    coupling_stiffness: float = math.inf

    def __post_init__(self) -> None:
        positive = {
            "arm_length": self.arm_length,
            "mass_per_length": self.mass_per_length,
            "flexural_rigidity": self.flexural_rigidity,
            "coupling_stiffness": self.coupling_stiffness,
        }
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and value > 0.0) or math.isnan(value):
                msg = f"Arm parameter {name!r} must be a positive number, got {value!r}."
                raise ConfigError(msg)
        non_negative = {
            "hub_inertia": self.hub_inertia,
            "payload_mass": self.payload_mass,
            "payload_inertia": self.payload_inertia,
            "rotor_inertia": self.rotor_inertia,
        }
        for name, value in non_negative.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                msg = f"Arm parameter {name!r} must be a finite number >= 0, got {value!r}."
                raise ConfigError(msg)
        for name in ("payload_position", "sensor_position"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= self.arm_length):
                msg = (
                    f"Arm parameter {name!r} must lie on the arm, in [0, {self.arm_length!r}] m, "
                    f"got {value!r}."
                )
                raise ConfigError(msg)
        if not (isinstance(self.elements, int) and self.elements >= 1):
            msg = f"Arm parameter 'elements' must be an integer >= 1, got {self.elements!r}."
            raise ConfigError(msg)
        if self.elements > MAX_ELEMENTS:
            msg = (
                f"Arm parameter 'elements' must be at most {MAX_ELEMENTS} (the dense model "
                f"grows as n^3 in time and n^2 in memory; the modes the ROM keeps have "
                f"converged long before), got {self.elements!r}."
            )
            raise ConfigError(msg)
        if math.isfinite(self.coupling_stiffness) and self.rotor_inertia <= 0.0:
            msg = (
                "A finite 'coupling_stiffness' needs a positive 'rotor_inertia' (the rotor is a "
                f"separate degree of freedom), got rotor_inertia={self.rotor_inertia!r}."
            )
            raise ConfigError(msg)

    def replace(self, **changes: Any) -> ArmParameters:
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def rigid_body_inertia(self) -> float:
        """Total inertia about the axis, J_m + J_h + rho*S*L^3/3 + m_p*r_p^2 + J_p [kg m^2]."""
        return (
            self.rotor_inertia
            + self.hub_inertia
            + self.mass_per_length * self.arm_length**3 / 3.0
            + self.payload_mass * self.payload_position**2
            + self.payload_inertia
        )


#: The parameter set that, with the matrices as printed (``formulation='published'``),
#: reproduces the eight flexible poles listed in sec. 3.1 (see shared/notes/paper-model-notes.md):
#: L = n*l = 0.19 m, m2 = 2*rho*S, J_h = 0.002352 kg m^2, payload at the tip, n = 4.
PUBLISHED_PARAMETERS = ArmParameters(
    hub_inertia=0.002352,
    arm_length=0.19,
    mass_per_length=1.43374,
    flexural_rigidity=12.40383,
    payload_mass=1.049,
    payload_position=0.19,
    payload_inertia=0.0,
    sensor_position=0.19,
    elements=4,
)

_FIELDS = {f.name: f for f in dataclasses.fields(ArmParameters)}


def read_ros_parameters(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Read a ROS 2 parameter YAML file and return the merged ``ros__parameters`` mapping.

    Blocks for ``/**`` (wildcard) come first, then the block of ``node_name`` (with or without
    a leading slash) overrides them. A file without ``ros__parameters`` is returned as is.

    Raises
    ------
    ConfigError
        If the file is missing or is not a YAML mapping.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        msg = f"Configuration file {str(path)!r} does not exist."
        raise ConfigError(msg) from err
    except yaml.YAMLError as err:
        msg = f"Configuration file {str(path)!r} is not valid YAML: {err}."
        raise ConfigError(msg) from err
    if not isinstance(data, dict):
        msg = f"Configuration file {str(path)!r} must hold a mapping, found {type(data).__name__}."
        raise ConfigError(msg)
    if not any(isinstance(v, dict) and "ros__parameters" in v for v in data.values()):
        return data
    merged: dict[str, Any] = {}
    names = ["/**", "**"]
    if node_name is not None:
        names += [node_name, "/" + node_name.lstrip("/")]
    for key in names:
        block = data.get(key)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            _deep_update(merged, block["ros__parameters"])
    return merged


def _deep_update(target: dict[str, Any], source: dict[str, Any]) -> None:
    for key, value in source.items():
        if isinstance(value, dict) and isinstance(target.get(key), dict):
            _deep_update(target[key], value)
        else:
            target[key] = value


def arm_parameters_from_mapping(mapping: dict[str, Any], source: str = "mapping") -> ArmParameters:
    """Build :class:`ArmParameters` from a mapping of field names (SI units).

    Raises
    ------
    ConfigError
        On an unknown key or a value of the wrong type or range.
    """
    unknown = sorted(set(mapping) - set(_FIELDS))
    if unknown:
        msg = f"Unknown arm parameter(s) {unknown!r} in {source}; known: {sorted(_FIELDS)!r}."
        raise ConfigError(msg)
    values: dict[str, Any] = {}
    for key, value in mapping.items():
        if key == "elements":
            if isinstance(value, bool) or not isinstance(value, int):
                msg = f"Arm parameter 'elements' in {source} must be an integer, got {value!r}."
                raise ConfigError(msg)
            values[key] = value
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                msg = f"Arm parameter {key!r} in {source} must be a number, got {value!r}."
                raise ConfigError(msg)
            values[key] = float(value)
    return ArmParameters(**values)


def load_arm_parameters(path: str | Path) -> ArmParameters:
    """Load the ``arm`` block of a (ROS parameter) YAML file such as ``config/arm.yaml``."""
    params = read_ros_parameters(path)
    arm = params.get("arm")
    if not isinstance(arm, dict):
        msg = f"Configuration file {str(path)!r} has no 'arm' mapping."
        raise ConfigError(msg)
    return arm_parameters_from_mapping(arm, source=repr(str(path)))
