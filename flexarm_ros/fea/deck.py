"""CalculiX input deck of the rotating flexible arm, generated from :class:`ArmParameters`.

The deck describes the same mechanism as the analytical model of sec. 2.2 (and the Abaqus model of
sec. 3.2.1 of [1], reduced to the parts that :class:`~flexarm_ros.model.arm.ArmParameters`
describes), in SI units (m, kg, s, N):

Arm
    A prismatic steel strip from the rotation axis (x = 0, the clamp) to x = L along the global
    x axis, in the horizontal x-y plane; the vertical axis is z. Its cross-section is the
    rectangle of :class:`StripSection`: thickness h along y (the tangential, bending direction of
    the motion) and width b along z, with ``b*h = S`` and ``b*h^3/12 = I`` (S and I from
    :class:`FeaOptions`; Table 2 gives S = 8.9274e-5 m^2, I = 6.5182e-11 m^4, so h = 2.960 mm,
    b = 30.16 mm). Young's modulus and density are ``E = EI/I`` and ``rho = rho*S/S`` from the
    parameters, so that the FEA and the analytical model share EI and rho*S exactly.
    Meshed with 20-node bricks (C3D20, full integration, by default): ``elements_along``
    elements along the arm (element ends placed on the payload and sensor radii),
    ``elements_thickness`` x ``elements_width`` across. One brick across the section is the
    topology CalculiX makes of a B32R beam element (it expands each B32R into one 20-node brick
    with its own 50-point rule, ``C3D20RB``; see :func:`write_cantilever_deck` with
    ``element_type='B32R'``); both bend like a Timoshenko beam with shear coefficient 1, since
    one quadratic element through h has a constant shear strain.
Hub
    Default (``hub_model='lever'``): linear ``*EQUATION`` constraints. The hub angle is the
    tangential DOF 2 of a lever node H at radius R (``theta_h = u_y(H)/R``) that carries the
    point mass ``J_h/R^2``; every node of the clamped face (x = 0) follows the rigid rotation
    ``u_x = -y theta_h``, ``u_y = u_z = 0``. CalculiX 2.20 has no rotary-inertia element
    (``ROTARYI`` is rejected as an unknown element type; ``*ROTARY INERTIA`` is not a
    keyword), hence the lever. Alternative (``hub_model='rigid_body'``): a ``*RIGID BODY`` of
    the clamped face and a ring of four ``MASS`` points ``J_h/(4 R^2)`` (REF NODE fixed, ROT
    NODE held in DOF 1, 2, its DOF 3 the hub angle); same modes (tested), but CalculiX leaves
    the rigid-body masses out of its participation factors. Only the rotation about the
    vertical axis is free (``hub='free'``) or it is held too (``hub='fixed'``, the cantilever
    of the beam-only check): the stage's bearings.
Rotor and coupling
    With a finite ``coupling_stiffness`` the motor rotor is a second lever node Q (mass
    ``J_m/R^2``, ``theta_m = u_y(Q)/R``) and the torque acts on it; the shaft/disc coupling is a
    ``SPRINGA`` between H and Q along y of stiffness ``k/R^2``, i.e. a torsional spring k (with
    rigid bodies: a second body and two tangential springs ``k/(2 R^2)``). With a rigid
    coupling the rotor inertia is added to the hub (as in the analytical model).
Payload
    A point mass m_p at (r_p, 0, 0) whose displacement is tied by ``*EQUATION`` to the mean
    displacement of the arm's section nodes at x = r_p (the centroid motion; no rotary inertia,
    as the analytical model with ``payload_inertia = 0``).
Sensor
    A massless node at (r_s, 0, 0) tied likewise to the section at x = r_s; its y displacement
    is the tangential arm displacement seen by the accelerometer. The motor angle is the rotor's
    (or, with a rigid coupling, the hub's) angle.

What does not work in CalculiX 2.20 (found while building this deck)
    ``*RIGID BODY`` with beam elements aborts the solver (``free(): invalid pointer``);
    ``*EQUATION`` terms on rotational DOFs of a B32R node are not carried over to its expanded
    nodes, so a B32R arm cannot be clamped to a rotating hub (B32R only for the fixed
    cantilever). C3D20R bricks give spurious negative eigenvalues once more than about 15 modes
    are requested (C3D20 does not). More than one brick across the section with the free hub
    makes the matrix assembly fail (``*ERROR in add_sm_ei: coefficient should be 0``); the
    parser rejects such runs.

References
----------
.. [1] M. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design—Flexible Manipulator Case Study", Appl. Sci. 11(8), 3689, 2021.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import ArmParameters

__all__ = [
    "ELEMENT_TYPES",
    "HUB_CONDITIONS",
    "HUB_MODELS",
    "CalculixDeck",
    "DeckLayout",
    "ElementType",
    "FeaOptions",
    "HubCondition",
    "HubModel",
    "StripSection",
    "write_arm_deck",
    "write_cantilever_deck",
]

#: Element types of the arm: 20-node bricks (full or reduced integration) or CalculiX's B32R
#: beam (expanded by CalculiX into one 20-node brick; only for the fixed-hub cantilever).
ElementType = Literal["C3D20", "C3D20R", "B32R"]
ELEMENT_TYPES: tuple[str, ...] = get_args(ElementType)
#: Hub boundary condition: rotation about the vertical axis free, or held (cantilever).
HubCondition = Literal["free", "fixed"]
HUB_CONDITIONS: tuple[str, ...] = get_args(HubCondition)
#: How the rigid hub and rotor are written: linear lever constraints or CalculiX rigid bodies.
HubModel = Literal["lever", "rigid_body"]
HUB_MODELS: tuple[str, ...] = get_args(HubModel)

# Node and element numbers of the lumped parts (the arm uses 1 .. 99_999).
_HUB_REF, _HUB_ROT = 100_001, 100_002
_HUB_RING = (100_011, 100_012, 100_013, 100_014)
_HUB_ANCHORS = (100_021, 100_022)
_ROTOR_REF, _ROTOR_ROT = 100_101, 100_102
_ROTOR_RING = (100_111, 100_112, 100_113, 100_114)
_ROTOR_ANCHORS = (100_121, 100_122)
_HUB_LEVER, _ROTOR_LEVER = 100_031, 100_131
_PAYLOAD_NODE = 100_201
_SENSOR_NODE = 100_301
_MAX_ARM_NODES = 99_999


@dataclass(frozen=True)
class StripSection:
    """Rectangular cross-section of the arm: a thin strip.

    Parameters
    ----------
    thickness : float
        h [m], along the tangential (bending) direction y.
    width : float
        b [m], along the vertical axis z.
    """

    thickness: float
    width: float

    def __post_init__(self) -> None:
        for name in ("thickness", "width"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                msg = f"Strip section {name!r} must be a positive length in metres, got {value!r}."
                raise ModelError(msg)

    @classmethod
    def from_area_and_inertia(cls, area: float, second_moment: float) -> StripSection:
        """Return the rectangle with ``b*h = S`` and ``b*h^3/12 = I``.

        That is ``h = sqrt(12 I/S)`` and ``b = S/h``.

        Parameters
        ----------
        area : float
            Cross-section area S [m^2], > 0.
        second_moment : float
            Second moment of area I about the bending axis (z) [m^4], > 0.

        Raises
        ------
        ModelError
            If S or I is not positive, or the result is not a strip (h > b).
        """
        for name, value in (("area", area), ("second_moment", second_moment)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                msg = f"Section {name!r} must be a positive number, got {value!r}."
                raise ModelError(msg)
        thickness = math.sqrt(12.0 * second_moment / area)
        width = area / thickness
        if thickness > width:
            msg = (
                f"Section area {area!r} m^2 and second moment {second_moment!r} m^4 give "
                f"h = {thickness!r} m > b = {width!r} m: the bending would be about the strong "
                "axis, which is not the arm of the paper."
            )
            raise ModelError(msg)
        return cls(thickness=thickness, width=width)

    @property
    def area(self) -> float:
        """S = b*h [m^2]."""
        return self.thickness * self.width

    @property
    def second_moment(self) -> float:
        """I = b*h^3/12 about z [m^4] (bending in y)."""
        return self.width * self.thickness**3 / 12.0


@dataclass(frozen=True)
class FeaOptions:
    """Geometry, material and mesh choices of the CalculiX model that the parameters lack.

    Parameters
    ----------
    cross_section_area : float
        Arm cross-section S [m^2] (Table 2: 8.9274e-5).
    second_moment : float
        Arm second moment of area I [m^4] (Table 2: 6.5182e-11).
    poisson_ratio : float
        Poisson's ratio of the arm's steel (0.3); 0 switches the 3-D Poisson coupling off.
    elements_along : int
        Target number of elements along the arm (the payload and sensor radii become element
        ends, so the count can differ by one or two).
    elements_thickness, elements_width : int
        Bricks across the thickness h and the width b (1 x 1 = CalculiX's B32R topology; more
        only for the fixed cantilever, see the module docstring).
    element_type : {'C3D20', 'C3D20R', 'B32R'}
        Element of the arm (default C3D20); ``B32R`` only in :func:`write_cantilever_deck`;
        C3D20R only for up to about 15 modes (see the module docstring).
    hub_radius : float
        Lever arm R [m] of the lumped hub and rotor inertias and of the coupling spring (any
        positive value gives the same inertia and stiffness; it only sets the size of the lumped
        parts).
    hub_model : {'lever', 'rigid_body'}
        How the rigid hub and rotor are written (see the module docstring): linear
        ``*EQUATION`` constraints with lever masses (default), or CalculiX ``*RIGID BODY`` with
        rings of point masses. Both describe the same linearised mechanism (same modes, tested);
        CalculiX leaves the masses of rigid-body nodes out of its participation factors, so the
        parser's participation checks apply to the lever only.
    """

    cross_section_area: float = 8.9274e-5
    second_moment: float = 6.5182e-11
    poisson_ratio: float = 0.3
    elements_along: int = 40
    elements_thickness: int = 1
    elements_width: int = 1
    element_type: ElementType = "C3D20"
    hub_radius: float = 0.03
    hub_model: HubModel = "lever"

    def __post_init__(self) -> None:
        StripSection.from_area_and_inertia(self.cross_section_area, self.second_moment)
        nu = self.poisson_ratio
        if not (isinstance(nu, (int, float)) and math.isfinite(nu) and 0.0 <= nu < 0.5):
            msg = f"FEA option 'poisson_ratio' must lie in [0, 0.5), got {nu!r}."
            raise ModelError(msg)
        for name in ("elements_along", "elements_thickness", "elements_width"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                msg = f"FEA option {name!r} must be an integer >= 1, got {value!r}."
                raise ModelError(msg)
        if self.element_type not in ELEMENT_TYPES:
            msg = (
                f"FEA option 'element_type' must be one of {ELEMENT_TYPES!r}, "
                f"got {self.element_type!r}."
            )
            raise ModelError(msg)
        if self.hub_model not in HUB_MODELS:
            msg = f"FEA option 'hub_model' must be one of {HUB_MODELS!r}, got {self.hub_model!r}."
            raise ModelError(msg)
        r = self.hub_radius
        if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0.0):
            msg = f"FEA option 'hub_radius' must be a positive length in metres, got {r!r}."
            raise ModelError(msg)

    @property
    def section(self) -> StripSection:
        """The strip cross-section of S and I."""
        return StripSection.from_area_and_inertia(self.cross_section_area, self.second_moment)

    def material(self, params: ArmParameters) -> tuple[float, float]:
        """Young's modulus ``E = EI/I`` [Pa] and density ``rho = rho*S/S`` [kg/m^3]."""
        return (
            params.flexural_rigidity / self.second_moment,
            params.mass_per_length / self.cross_section_area,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable copy (plus the derived section h and b [m])."""
        sec = self.section
        return {
            "cross_section_area": self.cross_section_area,
            "second_moment": self.second_moment,
            "poisson_ratio": self.poisson_ratio,
            "elements_along": self.elements_along,
            "elements_thickness": self.elements_thickness,
            "elements_width": self.elements_width,
            "element_type": self.element_type,
            "hub_radius": self.hub_radius,
            "hub_model": self.hub_model,
            "section_thickness": sec.thickness,
            "section_width": sec.width,
        }


@dataclass(frozen=True)
class DeckLayout:
    """Where the actuator and the sensors are in a deck, and what the solver should find.

    Attributes
    ----------
    motor_dof : tuple of (int, int, float)
        ``(node, dof, scale)``: the motor angle is ``scale * u[node, dof]`` [rad] and the torque
        acts on that DOF (rotor, or the hub with a rigid coupling); ``(0, 0, 0.0)`` for a fixed
        hub. With the lever hub it is the tangential DOF 2 of the rotor's lever node and
        ``scale = 1/R``; with the rigid-body hub DOF 3 of the rotor's ROT NODE and ``scale = 1``.
    hub_dof : tuple of (int, int, float)
        ``(node, dof, scale)`` of the hub angle; ``(0, 0, 0.0)`` when there is none (B32R).
    sensor_node : int
        Node whose DOF 2 is the tangential arm displacement at the sensor radius.
    payload_node : int
        Node of the payload point mass (0 without payload).
    hub : {'free', 'fixed'}
        Hub boundary condition.
    expected_rigid_modes : int
        Rigid-body modes the model must have (1 with a free hub, else 0).
    modes : int
        Eigenmodes requested in the ``*FREQUENCY`` step.
    output_set : str
        Name of the node set printed to the .dat file.
    arm_nodes : int
        Number of nodes of the arm mesh; ``arm_elements`` of its elements.
    stations : tuple of float
        Radii of the element ends along the arm [m].
    total_inertia : float
        Inertia about the rotation axis of everything that rotates with the hub [kg m^2]
        (hub, rotor, payload, the strip with its finite thickness), from the deck's own geometry.
    metadata : dict
        JSON-ready description (options, parameters used, section).
    """

    motor_dof: tuple[int, int, float]
    hub_dof: tuple[int, int, float]
    sensor_node: int
    payload_node: int
    hub: HubCondition
    expected_rigid_modes: int
    modes: int
    output_set: str
    arm_nodes: int
    arm_elements: int
    stations: tuple[float, ...]
    total_inertia: float
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CalculixDeck:
    """A CalculiX input deck (``text`` is the .inp file) and its :class:`DeckLayout`."""

    text: str
    layout: DeckLayout


def _fmt(value: float) -> str:
    return f"{value:.12e}"


def _lines(values: Iterable[object], per_line: int) -> list[str]:
    """Comma-separated data lines of at most ``per_line`` entries (CalculiX reads 16 per line)."""
    items = [str(v) for v in values]
    return [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]


def _stations(length: float, marks: Sequence[float], target: int) -> list[float]:
    """Element-end radii on [0, L]: each mark becomes an element end, spacing near L/target."""
    points = sorted({0.0, length, *(m for m in marks if 0.0 < m < length)})
    step = length / target
    out = [0.0]
    for a, b in itertools.pairwise(points):
        n = max(1, round((b - a) / step))
        out += [a + (b - a) * (i + 1) / n for i in range(n - 1)]
        out.append(b)  # the mark itself, exactly
    return out


def _check_frequency_request(modes: int) -> None:
    if isinstance(modes, bool) or not isinstance(modes, int) or not 1 <= modes <= 500:
        msg = f"Argument 'modes' must be an integer in [1, 500], got {modes!r}."
        raise ModelError(msg)


def _equation_rows(
    dependent: tuple[int, int], terms: Sequence[tuple[int, int, float]]
) -> list[str]:
    """``*EQUATION`` data: ``u_dep - sum(c_i u_i) = 0`` (4 terms per line)."""
    entries: list[str] = [f"{dependent[0]}, {dependent[1]}, 1.0"]
    entries += [f"{node}, {dof}, {_fmt(-coef)}" for node, dof, coef in terms]
    rows = [str(len(entries))]
    rows += [", ".join(entries[i : i + 4]) for i in range(0, len(entries), 4)]
    return rows


class _BrickMesh:
    """Structured 20-node brick mesh of the strip (serendipity node grid)."""

    def __init__(self, stations: Sequence[float], section: StripSection, nt: int, nw: int) -> None:
        x_ends = np.asarray(stations, dtype=float)
        x = np.empty(2 * x_ends.size - 1)
        x[0::2] = x_ends
        x[1::2] = 0.5 * (x_ends[:-1] + x_ends[1:])
        self.x = x
        self.y = np.linspace(-0.5 * section.thickness, 0.5 * section.thickness, 2 * nt + 1)
        self.z = np.linspace(-0.5 * section.width, 0.5 * section.width, 2 * nw + 1)
        self.nx, self.nt, self.nw = x_ends.size - 1, nt, nw
        self.ids: dict[tuple[int, int, int], int] = {}
        for i in range(self.x.size):
            for j in range(self.y.size):
                for k in range(self.z.size):
                    if (i % 2) + (j % 2) + (k % 2) <= 1:
                        self.ids[(i, j, k)] = len(self.ids) + 1
        if len(self.ids) > _MAX_ARM_NODES:
            msg = (
                f"The arm mesh would need {len(self.ids)} nodes, more than {_MAX_ARM_NODES}; "
                "use fewer elements."
            )
            raise ModelError(msg)

    def node_lines(self) -> list[str]:
        return [
            f"{nid}, {_fmt(self.x[i])}, {_fmt(self.y[j])}, {_fmt(self.z[k])}"
            for (i, j, k), nid in self.ids.items()
        ]

    def element_lines(self) -> list[str]:
        rows = []
        eid = 0
        for ex in range(self.nx):
            for et in range(self.nt):
                for ew in range(self.nw):
                    i, j, k = 2 * ex, 2 * et, 2 * ew
                    # Node order of the 20-node brick (CalculiX/Abaqus): corners of the face
                    # k, then of the face k+2, then the mid-edge nodes of both faces, then the
                    # mid-edge nodes between them.
                    grid = [
                        (i, j, k), (i + 2, j, k), (i + 2, j + 2, k), (i, j + 2, k),
                        (i, j, k + 2), (i + 2, j, k + 2), (i + 2, j + 2, k + 2), (i, j + 2, k + 2),
                        (i + 1, j, k), (i + 2, j + 1, k), (i + 1, j + 2, k), (i, j + 1, k),
                        (i + 1, j, k + 2), (i + 2, j + 1, k + 2), (i + 1, j + 2, k + 2),
                        (i, j + 1, k + 2),
                        (i, j, k + 1), (i + 2, j, k + 1), (i + 2, j + 2, k + 1), (i, j + 2, k + 1),
                    ]  # fmt: skip
                    nodes = [self.ids[g] for g in grid]
                    eid += 1
                    rows.append(", ".join(str(v) for v in [eid, *nodes[:15]]) + ",")
                    rows.append(", ".join(str(v) for v in nodes[15:]))
        return rows

    @property
    def n_elements(self) -> int:
        return self.nx * self.nt * self.nw

    def section_nodes(self, station: int) -> list[int]:
        """Nodes of the cross-section at element end ``station`` (index into the stations)."""
        i = 2 * station
        return [nid for (a, _, _), nid in self.ids.items() if a == i]

    def strip_inertia(self, density: float) -> float:
        """Inertia of the strip about the z axis, rho * int (x^2 + y^2) dV [kg m^2]."""
        length = float(self.x[-1] - self.x[0])
        h = float(self.y[-1] - self.y[0])
        b = float(self.z[-1] - self.z[0])
        x0, x1 = float(self.x[0]), float(self.x[-1])
        return density * b * h * ((x1**3 - x0**3) / 3.0 + length * h**2 / 12.0)


def _check_common(params: ArmParameters, hub: str) -> None:
    if not isinstance(params, ArmParameters):
        msg = f"Argument 'params' must be ArmParameters, got {type(params).__name__!r}."
        raise ModelError(msg)
    if hub not in HUB_CONDITIONS:
        msg = f"Argument 'hub' must be one of {HUB_CONDITIONS!r}, got {hub!r}."
        raise ModelError(msg)


_HubParts = tuple[list[str], list[str], list[str], tuple[int, int, float], tuple[int, int, float]]


def _hub_lever(
    mesh: _BrickMesh,
    params: ArmParameters,
    radius: float,
    section: StripSection,
    hub_inertia: float,
    *,
    rotor: bool,
    fixed: bool,
) -> _HubParts:
    """Hub and rotor as linear lever constraints (small rotations, exact to first order).

    The hub angle is carried by the tangential DOF of a lever node H at (R, 0, z_h):
    ``theta_h = u_y(H)/R``; H can only move in y and carries the point mass ``J_h/R^2``, whose
    kinetic energy ``m (R theta')^2/2`` is exactly ``J_h theta'^2/2``. Each node P of the clamped
    face (x = 0) follows the rigid rotation: ``u_x(P) = -y_P theta_h``,
    ``u_y(P) = x_P theta_h = 0``, ``u_z(P) = 0``. The rotor is a second lever node Q at
    (R, R/2, z_h) (mass ``J_m/R^2``, y only, ``theta_m = u_y(Q)/R``) joined to H by a
    ``SPRINGA`` along y of stiffness ``k/R^2``, whose elongation
    ``u_y(Q) - u_y(H) = R (theta_m - theta_h)`` gives the torsion ``k``.
    """
    z_hub = -(0.5 * section.width + radius)
    lines = ["** Hub: lever node H (tangential DOF 2 = R * hub angle), point mass J_h/R^2; the"]
    lines += ["** clamped face follows the rigid rotation u_x = -y * u_y(H)/R, u_y = u_z = 0."]
    lines += ["*NODE", f"{_HUB_LEVER}, {_fmt(radius)}, 0.0, {_fmt(z_hub)}"]
    if hub_inertia > 0.0:
        lines += ["*ELEMENT, TYPE=MASS, ELSET=EHUBMASS", f"200001, {_HUB_LEVER}"]
        lines += ["*MASS, ELSET=EHUBMASS", _fmt(hub_inertia / radius**2)]
    boundary = [f"{_HUB_LEVER}, 1, 1", f"{_HUB_LEVER}, 3, 3"]
    if fixed:
        boundary.append(f"{_HUB_LEVER}, 2, 2")
    equations: list[str] = []
    face = [(nid, mesh.y[j]) for (i, j, _), nid in mesh.ids.items() if i == 0]
    for nid, y in face:
        boundary += [f"{nid}, 2, 3"]
        if y == 0.0:
            boundary.append(f"{nid}, 1, 1")
        else:
            equations += _equation_rows((nid, 1), [(_HUB_LEVER, 2, -y / radius)])
    hub_dof = (_HUB_LEVER, 2, 1.0 / radius)
    motor = hub_dof
    if rotor:
        lines += ["** Rotor: lever node Q (DOF 2 = R * motor angle), point mass J_m/R^2; the"]
        lines += ["** coupling is a SPRINGA H-Q along y of stiffness k/R^2 (torsion k)."]
        lines += ["*NODE", f"{_ROTOR_LEVER}, {_fmt(radius)}, {_fmt(0.5 * radius)}, {_fmt(z_hub)}"]
        lines += ["*ELEMENT, TYPE=MASS, ELSET=EROTORMASS", f"200101, {_ROTOR_LEVER}"]
        lines += ["*MASS, ELSET=EROTORMASS", _fmt(params.rotor_inertia / radius**2)]
        lines += ["*ELEMENT, TYPE=SPRINGA, ELSET=ECOUPLING"]
        lines += [f"300001, {_HUB_LEVER}, {_ROTOR_LEVER}"]
        lines += ["*SPRING, ELSET=ECOUPLING", "", _fmt(params.coupling_stiffness / radius**2)]
        boundary += [f"{_ROTOR_LEVER}, 1, 1", f"{_ROTOR_LEVER}, 3, 3"]
        motor = (_ROTOR_LEVER, 2, 1.0 / radius)
    return lines, boundary, equations, motor, hub_dof


def _hub_rigid_body(
    mesh: _BrickMesh,
    params: ArmParameters,
    radius: float,
    section: StripSection,
    hub_inertia: float,
    *,
    rotor: bool,
    fixed: bool,
) -> _HubParts:
    """Hub and rotor as CalculiX ``*RIGID BODY`` with rings of four point masses (cross-check).

    The hub body holds the clamped face and a ring of four masses ``J_h/(4 R^2)`` at radius R
    (inertia J_h about z); its REF NODE on the axis is fixed, its ROT NODE held in DOF 1, 2
    (DOF 3 = hub angle). The rotor is a second body with its ring (J_m); the coupling is two
    tangential ``SPRINGA`` between anchor points of both bodies at radius R, each ``k/(2 R^2)``.
    """
    z_hub = -(0.5 * section.width + radius)
    ring = [(radius, 0.0), (0.0, radius), (-radius, 0.0), (0.0, -radius)]
    lines = ["** Hub: rigid body (clamp face + mass ring of inertia J_h about z)."]
    lines += ["*NODE", f"{_HUB_REF}, 0.0, 0.0, 0.0", f"{_HUB_ROT}, 0.0, 0.0, 0.0"]
    lines += [
        f"{n}, {_fmt(x)}, {_fmt(y)}, {_fmt(z_hub)}"
        for n, (x, y) in zip(_HUB_RING, ring, strict=True)
    ]
    hub_set = mesh.section_nodes(0) + list(_HUB_RING)
    if hub_inertia > 0.0:
        lines += ["*ELEMENT, TYPE=MASS, ELSET=EHUBMASS"]
        lines += [f"{200_000 + i + 1}, {n}" for i, n in enumerate(_HUB_RING)]
        lines += ["*MASS, ELSET=EHUBMASS", _fmt(hub_inertia / (4.0 * radius**2))]
    boundary = [f"{_HUB_REF}, 1, 3", f"{_HUB_ROT}, 1, {3 if fixed else 2}"]
    motor = (_HUB_ROT, 3, 1.0)
    if rotor:
        z_rotor = z_hub - 2.0 * radius
        z_spring = 0.5 * (z_hub + z_rotor)
        a = 0.25 * radius
        lines += ["** Rotor: rigid body with a mass ring of inertia J_m; coupling: 2 tangential"]
        lines += ["** springs k/(2 R^2) at radius R between hub and rotor anchors (torsion k)."]
        lines += ["*NODE", f"{_ROTOR_REF}, 0.0, 0.0, 0.0", f"{_ROTOR_ROT}, 0.0, 0.0, 0.0"]
        lines += [
            f"{n}, {_fmt(x)}, {_fmt(y)}, {_fmt(z_rotor)}"
            for n, (x, y) in zip(_ROTOR_RING, ring, strict=True)
        ]
        lines += [
            f"{_HUB_ANCHORS[0]}, {_fmt(radius)}, {_fmt(-a)}, {_fmt(z_spring)}",
            f"{_HUB_ANCHORS[1]}, {_fmt(-radius)}, {_fmt(a)}, {_fmt(z_spring)}",
            f"{_ROTOR_ANCHORS[0]}, {_fmt(radius)}, {_fmt(a)}, {_fmt(z_spring)}",
            f"{_ROTOR_ANCHORS[1]}, {_fmt(-radius)}, {_fmt(-a)}, {_fmt(z_spring)}",
        ]
        hub_set += list(_HUB_ANCHORS)
        lines += ["*ELEMENT, TYPE=MASS, ELSET=EROTORMASS"]
        lines += [f"{200_100 + i + 1}, {n}" for i, n in enumerate(_ROTOR_RING)]
        lines += ["*MASS, ELSET=EROTORMASS", _fmt(params.rotor_inertia / (4.0 * radius**2))]
        lines += ["*ELEMENT, TYPE=SPRINGA, ELSET=ECOUPLING"]
        lines += [
            f"{300_001 + i}, {h}, {r}"
            for i, (h, r) in enumerate(zip(_HUB_ANCHORS, _ROTOR_ANCHORS, strict=True))
        ]
        lines += [
            "*SPRING, ELSET=ECOUPLING",
            "",
            _fmt(params.coupling_stiffness / (2.0 * radius**2)),
        ]
        lines += ["*NSET, NSET=NROTOR", *_lines([*_ROTOR_RING, *_ROTOR_ANCHORS], 16)]
        lines += [f"*RIGID BODY, NSET=NROTOR, REF NODE={_ROTOR_REF}, ROT NODE={_ROTOR_ROT}"]
        boundary += [f"{_ROTOR_REF}, 1, 3", f"{_ROTOR_ROT}, 1, 2"]
        motor = (_ROTOR_ROT, 3, 1.0)
    lines += ["*NSET, NSET=NHUB", *_lines(hub_set, 16)]
    lines += [f"*RIGID BODY, NSET=NHUB, REF NODE={_HUB_REF}, ROT NODE={_HUB_ROT}"]
    return lines, boundary, [], motor, (_HUB_ROT, 3, 1.0)


def write_arm_deck(
    params: ArmParameters,
    *,
    options: FeaOptions | None = None,
    modes: int = 40,
    hub: HubCondition = "free",
    include_payload: bool = True,
    title: str = "flexarm_ros rotating flexible arm",
) -> CalculixDeck:
    """Write the CalculiX deck of the arm with hub, rotor/coupling, payload and sensor.

    Implements the FE model of sec. 3.2.1 of [1] for the parts :class:`ArmParameters` holds (see
    the module docstring): one ``*FREQUENCY`` step for the ``modes`` lowest eigenmodes, with the
    displacements of the hub, rotor, payload and sensor nodes printed to the .dat file
    (``*NODE PRINT``) and all nodal displacements written to the .frd file (``*NODE FILE``).

    Parameters
    ----------
    params : ArmParameters
        Arm parameters (SI units): hub and rotor inertia, coupling stiffness, L, rho*S, EI,
        payload mass and radius, sensor radius. ``elements`` is not used (see ``options``).
    options : FeaOptions, optional
        Section, Poisson's ratio, mesh and element type (default :class:`FeaOptions`).
    modes : int
        Number of eigenmodes to compute, 1..500.
    hub : {'free', 'fixed'}
        Rotation of the hub about the vertical axis free (the stage) or held (cantilever); a
        fixed hub leaves out the rotor.
    include_payload : bool
        Attach the payload point mass at ``params.payload_position``.
    title : str
        ``*HEADING`` text (one line).

    Returns
    -------
    CalculixDeck
        The .inp text and the :class:`DeckLayout` the parser needs.

    Raises
    ------
    ModelError
        If ``element_type`` is ``B32R`` (only :func:`write_cantilever_deck` takes it), the
        payload has a rotary inertia (not modelled), the payload or the sensor sits on the clamp
        (radius 0), or an argument is out of range.
    """
    _check_common(params, hub)
    options = options or FeaOptions()
    _check_frequency_request(modes)
    if options.element_type == "B32R":
        msg = (
            "element_type 'B32R' is only available for the fixed-hub cantilever "
            "(write_cantilever_deck): in CalculiX 2.20 a *RIGID BODY that holds beam elements "
            "aborts the solver (free(): invalid pointer), and an *EQUATION on a rotational DOF "
            "of a beam node is not carried over to its expanded nodes, so the clamp of a B32R "
            "arm cannot be tied to a rotating hub. Use 'C3D20' bricks (one across the section "
            "is the topology B32R expands into)."
        )
        raise ModelError(msg)
    payload = include_payload and params.payload_mass > 0.0
    if payload and params.payload_inertia != 0.0:
        msg = (
            "The CalculiX deck models the payload as a point mass; payload_inertia must be 0, "
            f"got {params.payload_inertia!r}."
        )
        raise ModelError(msg)
    if payload and params.payload_position <= 0.0:
        msg = (
            "The payload must sit on the flexible arm (payload_position > 0), got "
            f"{params.payload_position!r}."
        )
        raise ModelError(msg)
    if params.sensor_position <= 0.0:
        msg = (
            "The sensor must sit on the flexible arm (sensor_position > 0), got "
            f"{params.sensor_position!r}."
        )
        raise ModelError(msg)
    section = options.section
    young, density = options.material(params)
    length = params.arm_length
    marks = [params.sensor_position] + ([params.payload_position] if payload else [])
    stations = _stations(length, marks, options.elements_along)
    mesh = _BrickMesh(stations, section, options.elements_thickness, options.elements_width)
    rotor = hub == "free" and math.isfinite(params.coupling_stiffness)
    radius = options.hub_radius
    hub_inertia = params.hub_inertia + (0.0 if rotor else params.rotor_inertia)
    if hub == "fixed":
        hub_inertia = params.hub_inertia

    out: list[str] = ["*HEADING", title.replace("\n", " ")]
    out += ["** Arm: 20-node bricks of the strip; x radial, y tangential, z vertical [m]."]
    out += ["*NODE, NSET=NARM", *mesh.node_lines()]
    out += [f"*ELEMENT, TYPE={options.element_type}, ELSET=EARM", *mesh.element_lines()]
    out += ["*MATERIAL, NAME=ARMSTEEL", "*ELASTIC", f"{_fmt(young)}, {options.poisson_ratio!r}"]
    out += ["*DENSITY", _fmt(density), "*SOLID SECTION, ELSET=EARM, MATERIAL=ARMSTEEL"]

    if options.hub_model == "lever":
        hub_lines, boundary, equations, motor, hub_dof = _hub_lever(
            mesh, params, radius, section, hub_inertia, rotor=rotor, fixed=hub == "fixed"
        )
    else:
        hub_lines, boundary, equations, motor, hub_dof = _hub_rigid_body(
            mesh, params, radius, section, hub_inertia, rotor=rotor, fixed=hub == "fixed"
        )
    out += hub_lines

    # Payload point mass and sensor node, tied to the mean of their section's nodes.
    station_of = {s: i for i, s in enumerate(stations)}
    total = hub_inertia + (params.rotor_inertia if rotor else 0.0)
    total += mesh.strip_inertia(density)
    if payload:
        sec_nodes = mesh.section_nodes(station_of[params.payload_position])
        w = 1.0 / len(sec_nodes)
        out += ["** Payload: point mass tied to the mean displacement of its section."]
        out += ["*NODE", f"{_PAYLOAD_NODE}, {_fmt(params.payload_position)}, 0.0, 0.0"]
        out += ["*ELEMENT, TYPE=MASS, ELSET=EPAYLOAD", f"200201, {_PAYLOAD_NODE}"]
        out += ["*MASS, ELSET=EPAYLOAD", _fmt(params.payload_mass)]
        for dof in (1, 2, 3):
            equations += _equation_rows((_PAYLOAD_NODE, dof), [(n, dof, w) for n in sec_nodes])
        total += params.payload_mass * params.payload_position**2
    sec_nodes = mesh.section_nodes(station_of[params.sensor_position])
    w = 1.0 / len(sec_nodes)
    out += ["** Sensor: massless node tied to the mean displacement of its section."]
    out += ["*NODE", f"{_SENSOR_NODE}, {_fmt(params.sensor_position)}, 0.0, 0.0"]
    for dof in (1, 2, 3):
        equations += _equation_rows((_SENSOR_NODE, dof), [(n, dof, w) for n in sec_nodes])
    out += ["*EQUATION", *equations]
    out += ["** Bearings: the hub (and rotor) can only turn about the vertical axis."]
    out += ["*BOUNDARY", *boundary]
    output = [hub_dof[0]] + ([motor[0]] if rotor else []) + [_SENSOR_NODE]
    output += [_PAYLOAD_NODE] if payload else []
    out += ["*NSET, NSET=NOUT", *_lines(output, 16)]
    out += _step_lines(modes, "NOUT")
    layout = DeckLayout(
        motor_dof=motor if hub == "free" else (0, 0, 0.0),
        hub_dof=hub_dof,
        sensor_node=_SENSOR_NODE,
        payload_node=_PAYLOAD_NODE if payload else 0,
        hub=hub,
        expected_rigid_modes=1 if hub == "free" else 0,
        modes=modes,
        output_set="NOUT",
        arm_nodes=len(mesh.ids),
        arm_elements=mesh.n_elements,
        stations=tuple(stations),
        total_inertia=total,
        metadata=_layout_metadata(
            params, options, hub, payload=payload, rotor=rotor, young=young, density=density
        ),
    )
    return CalculixDeck(text="\n".join(out) + "\n", layout=layout)


def _step_lines(modes: int, output_set: str) -> list[str]:
    return [
        "*STEP",
        "*FREQUENCY",
        str(modes),
        f"*NODE PRINT, NSET={output_set}",
        "U",
        "*NODE FILE",
        "U",
        "*END STEP",
    ]


def _layout_metadata(
    params: ArmParameters,
    options: FeaOptions,
    hub: str,
    *,
    payload: bool,
    rotor: bool,
    young: float,
    density: float,
) -> dict[str, Any]:
    return {
        "hub": hub,
        "payload": payload,
        "rotor": rotor,
        "youngs_modulus": young,
        "density": density,
        "options": options.to_dict(),
        "load_position": params.payload_position if payload else None,
        "sensor_position": params.sensor_position,
        "arm_length": params.arm_length,
        "coupling_stiffness": params.coupling_stiffness if rotor else None,
    }


def write_cantilever_deck(
    params: ArmParameters,
    *,
    options: FeaOptions | None = None,
    modes: int = 12,
    title: str = "flexarm_ros arm as a clamped cantilever",
) -> CalculixDeck:
    """Deck of the bare arm clamped at the axis (fixed hub, no payload): the beam-only check.

    With ``element_type='B32R'`` the arm is a line of CalculiX B32R beam elements (rectangular
    ``*BEAM SECTION`` h x b, local direction 1 = y) clamped by ``*BOUNDARY`` on all six DOFs of
    the root node; CalculiX expands each element into one 20-node brick (its ``C3D20RB``) and
    holds the root section. With a brick type the deck is :func:`write_arm_deck` with
    ``hub='fixed'`` and no payload (the clamped face held by the fixed hub). Both have the same
    topology and bend alike (to the bricks' discretisation error, tested).

    Parameters
    ----------
    params : ArmParameters
        L, rho*S, EI and the sensor radius are used.
    options : FeaOptions, optional
        Section, Poisson's ratio, mesh, element type.
    modes : int
        Number of eigenmodes to compute.
    title : str
        ``*HEADING`` text.

    Returns
    -------
    CalculixDeck
        Deck and layout (``motor_dof = (0, 0, 0.0)``: no actuator; ``sensor_node`` is the node at
        the sensor radius).
    """
    options = options or FeaOptions()
    if options.element_type != "B32R":
        return write_arm_deck(
            params, options=options, modes=modes, hub="fixed", include_payload=False, title=title
        )
    _check_common(params, "fixed")
    _check_frequency_request(modes)
    if options.elements_thickness != 1 or options.elements_width != 1:
        msg = (
            "A B32R beam is expanded into one brick across its section; elements_thickness and "
            f"elements_width must be 1, got {options.elements_thickness!r} and "
            f"{options.elements_width!r}."
        )
        raise ModelError(msg)
    section = options.section
    young, density = options.material(params)
    stations = _stations(params.arm_length, [params.sensor_position], options.elements_along)
    x = np.empty(2 * len(stations) - 1)
    x[0::2] = stations
    x[1::2] = 0.5 * (np.asarray(stations[:-1]) + np.asarray(stations[1:]))
    out = ["*HEADING", title.replace("\n", " "), "*NODE, NSET=NARM"]
    out += [f"{i + 1}, {_fmt(xi)}, 0.0, 0.0" for i, xi in enumerate(x)]
    out += ["*ELEMENT, TYPE=B32R, ELSET=EARM"]
    out += [f"{e + 1}, {2 * e + 1}, {2 * e + 2}, {2 * e + 3}" for e in range(len(stations) - 1)]
    out += ["*MATERIAL, NAME=ARMSTEEL", "*ELASTIC", f"{_fmt(young)}, {options.poisson_ratio!r}"]
    out += ["*DENSITY", _fmt(density)]
    out += ["*BEAM SECTION, ELSET=EARM, MATERIAL=ARMSTEEL, SECTION=RECT"]
    out += [f"{_fmt(section.thickness)}, {_fmt(section.width)}", "0.0, 1.0, 0.0"]
    out += ["*BOUNDARY", "1, 1, 6"]
    sensor = 1 + 2 * stations.index(params.sensor_position)
    out += ["*NSET, NSET=NOUT", str(sensor)]
    out += _step_lines(modes, "NOUT")
    layout = DeckLayout(
        motor_dof=(0, 0, 0.0),
        hub_dof=(0, 0, 0.0),
        sensor_node=sensor,
        payload_node=0,
        hub="fixed",
        expected_rigid_modes=0,
        modes=modes,
        output_set="NOUT",
        arm_nodes=int(x.size),
        arm_elements=len(stations) - 1,
        stations=tuple(stations),
        total_inertia=density
        * section.area
        * (params.arm_length**3 / 3.0 + params.arm_length * section.thickness**2 / 12.0),
        metadata=_layout_metadata(
            params, options, "fixed", payload=False, rotor=False, young=young, density=density
        ),
    )
    return CalculixDeck(text="\n".join(out) + "\n", layout=layout)
