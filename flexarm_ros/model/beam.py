"""Analytical Euler–Bernoulli finite-element model of the rotating flexible arm (sec. 2.2, 3.1).

The arm is clamped to a rotating hub (hub angle ``theta``) and divided into ``n`` equal
Hermite-cubic beam elements of length ``l = L/n`` (eq. 3–6). The tangential displacement of the
point at radius ``x`` is ``u(x, t) = x*theta(t) + w(x, t)`` (extended shape vector ``[x, N(s)]``,
``x = s + (i-1)*l``, eq. 7), so the kinetic energy (8)–(9) couples the hub rotation with the
deflections and the potential energy (17)–(18) is the bending energy of ``w``. Linearised about
rest, the Lagrange equations (39) give ``M q'' + K q = b tau`` (42) and the state space (44).

Two formulations are provided and neither is tuned to the other:

``consistent`` (default)
    The self-consistent model: standard consistent mass ``rho*S * int N^T N``, the rotary
    coupling ``rho*S * int x N``, stiffness ``EI * int N''^T N''``, hub inertia ``J_h``, a payload
    point mass ``m_p`` at an arbitrary radius ``r_p`` (shape functions evaluated inside the element
    that contains ``r_p``), an optional payload rotary inertia ``J_p`` with kinetic energy
    ``J_p/2 * (theta' + w'(r_p)')^2``, and an optional motor rotor: with a finite
    ``coupling_stiffness`` the rotor is a separate DOF joined to the hub by a torsional spring,
    the torque acts on the rotor and the motor angle is the rotor angle; with a rigid coupling
    (``inf``) the rotor inertia adds to the hub inertia.
``published``
    The matrices exactly as printed in the paper: the element mass matrix (10) including its
    printed ``theta``-coupling row, the stiffness from ``N''`` printed under (17) and the product
    (19), and the payload matrix (16) with the lever ``l*(n+1)`` acting on the tip displacement;
    no payload rotary inertia. With :data:`~flexarm_ros.model.arm.PUBLISHED_PARAMETERS` it
    reproduces the eight flexible poles listed in sec. 3.1. The printed matrices only describe a
    payload at the tip, no payload inertia and a rigid rotor (which then adds to the hub); other
    parameter sets raise :class:`~flexarm_ros.errors.ModelError`. The sensor must sit on a node.

Degrees of freedom (the order of ``BeamModel.dof_names``): ``rotor_angle`` (only with a finite
coupling), ``hub_angle``, then for every node ``j = 1..n`` the deflection ``deflection_j`` [m]
and the slope ``slope_j`` [rad]; node 0 is clamped (``q1 = q2 = 0``, eq. 43).

References
----------
.. [1] L. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design—Flexible Manipulator Case Study", Appl. Sci. 11(8), 3689, 2021.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ModelError
from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.modal import ARM_DISPLACEMENT, MOTOR_ANGLE, ModalData
from flexarm_ros.model.plant import Plant

__all__ = [
    "BeamModel",
    "FORMULATIONS",
    "Formulation",
    "assemble_beam",
    "beam_modal_data",
    "beam_poles",
    "beam_state_space",
    "hermite_shape_functions",
]

FloatArray = NDArray[np.float64]

#: Name of a model formulation (see the module docstring).
Formulation = Literal["consistent", "published"]
#: The accepted formulation names.
FORMULATIONS: tuple[str, ...] = get_args(Formulation)

# Five-point Gauss-Legendre rule on [0, 1]: exact for polynomials up to degree 9, which covers
# every integrand of the element matrices (degree <= 6).
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)
_GAUSS_X = 0.5 * (_GAUSS_X + 1.0)
_GAUSS_W = 0.5 * _GAUSS_W

# Relative tolerance used to decide that a position lies on a node.
_NODE_TOL = 1e-9


def hermite_shape_functions(s: ArrayLike, length: float, *, derivative: int = 0) -> FloatArray:
    """Cubic Hermite shape functions N(s) of one beam element and their derivatives.

    Implements eq. (6): ``N = [1 - 3s^2/l^2 + 2s^3/l^3, s - 2s^2/l + s^3/l^2,
    3s^2/l^2 - 2s^3/l^3, -s^2/l + s^3/l^2]`` for the element DOFs
    ``[w_1, theta_1, w_2, theta_2]`` (deflection and slope at the element's two nodes).

    Parameters
    ----------
    s : array_like
        Local coordinate(s) along the element [m], shape (k,) or scalar, in ``[0, length]``.
    length : float
        Element length l [m], > 0.
    derivative : {0, 1, 2}, optional
        Order of the derivative with respect to ``s`` (``N``, ``N'`` [1/m], ``N''`` [1/m^2]).

    Returns
    -------
    ndarray
        Shape (k, 4) for an array ``s``, shape (4,) for a scalar.

    Raises
    ------
    ModelError
        If ``length`` is not positive or ``derivative`` is not 0, 1 or 2.
    """
    if not (math.isfinite(length) and length > 0.0):
        msg = f"Element 'length' must be a positive finite number, got {length!r}."
        raise ModelError(msg)
    if derivative not in (0, 1, 2):
        msg = f"Shape function 'derivative' must be 0, 1 or 2, got {derivative!r}."
        raise ModelError(msg)
    s_arr = np.asarray(s, dtype=float)
    xi = np.atleast_1d(s_arr) / length
    one = np.ones_like(xi)
    if derivative == 0:
        cols = [
            1.0 - 3.0 * xi**2 + 2.0 * xi**3,
            length * (xi - 2.0 * xi**2 + xi**3),
            3.0 * xi**2 - 2.0 * xi**3,
            length * (-(xi**2) + xi**3),
        ]
    elif derivative == 1:
        cols = [
            (-6.0 * xi + 6.0 * xi**2) / length,
            one - 4.0 * xi + 3.0 * xi**2,
            (6.0 * xi - 6.0 * xi**2) / length,
            -2.0 * xi + 3.0 * xi**2,
        ]
    else:
        cols = [
            (-6.0 + 12.0 * xi) / length**2,
            (-4.0 + 6.0 * xi) / length,
            (6.0 - 12.0 * xi) / length**2,
            (-2.0 + 6.0 * xi) / length,
        ]
    out = np.stack(cols, axis=-1)
    return out[0] if s_arr.ndim == 0 else out


def _published_second_derivative(s: FloatArray, length: float) -> FloatArray:
    """``N''(s)`` exactly as printed under eq. (17) of [1], shape (k, 4) [1/m^2, 1/m, ...]."""
    l = length  # noqa: E741 - the paper's symbol
    return np.stack(
        [
            -12.0 * s / l**3 + 6.0 / l**2,
            6.0 * s / l**2 - 2.0 / l,
            12.0 * s / l**3 - 6.0 / l**2,
            6.0 * s / l**2 - 4.0 / l,
        ],
        axis=-1,
    )


def _symmetric(a: FloatArray) -> FloatArray:
    """Remove the round-off asymmetry of a quadrature product ``A^T W A``."""
    return 0.5 * (a + a.T)


def _consistent_element(
    index: int, length: float, mass_per_length: float, rigidity: float
) -> tuple[FloatArray, FloatArray]:
    """Extended element mass (5, 5) and stiffness (4, 4) of element ``index`` (1-based).

    Mass: eq. (9), ``rho*S * int_0^l [x, N(s)]^T [x, N(s)] ds`` with ``x = s + (i-1) l``;
    stiffness: eq. (18), ``EI * int_0^l N''^T N'' ds``; both by exact Gauss quadrature.
    """
    s = _GAUSS_X * length
    w = _GAUSS_W * length
    shape = np.empty((s.size, 5))
    shape[:, 0] = s + (index - 1) * length  # eq. (7)
    shape[:, 1:] = hermite_shape_functions(s, length)
    mass = mass_per_length * (shape.T * w) @ shape  # eq. (9)
    curv = hermite_shape_functions(s, length, derivative=2)
    stiff = rigidity * (curv.T * w) @ curv  # eq. (18)
    return _symmetric(mass), _symmetric(stiff)


def _published_element(
    index: int, length: float, mass_per_length: float, rigidity: float
) -> tuple[FloatArray, FloatArray]:
    """Element mass (10) and stiffness (18)–(19) exactly as printed in [1]."""
    i = float(index)
    l = length  # noqa: E741 - the paper's symbol
    m2 = mass_per_length
    c1 = l**2 * (10.0 * i - 3.0) / 20.0
    c2 = l**3 * (-i / 12.0 + 1.0 / 30.0)
    c3 = l**2 * (10.0 * i - 7.0) / 20.0
    c4 = l**3 * (5.0 * i - 3.0) / 60.0
    mass = m2 * np.array(  # eq. (10) as printed
        [
            [l**3 * (3.0 * i**2 - 3.0 * i + 1.0) / 3.0, c1, c2, c3, c4],
            [c1, 13.0 * l / 35.0, -11.0 * l**2 / 210.0, 9.0 * l / 70.0, 13.0 * l**2 / 420.0],
            [c2, -11.0 * l**2 / 210.0, l**3 / 105.0, -13.0 * l**2 / 420.0, -(l**3) / 140.0],
            [c3, 9.0 * l / 70.0, -13.0 * l**2 / 420.0, 13.0 * l / 35.0, 11.0 * l**2 / 210.0],
            [c4, 13.0 * l**2 / 420.0, -(l**3) / 140.0, 11.0 * l**2 / 210.0, l**3 / 105.0],
        ]
    )
    s = _GAUSS_X * l
    curv = _published_second_derivative(s, l)
    stiff = rigidity * (curv.T * (_GAUSS_W * l)) @ curv  # eq. (18) with the product (19)
    return mass, _symmetric(stiff)


def _locate(position: float, length: float, elements: int) -> tuple[int, float]:
    """Element (1-based) containing ``position`` and the local coordinate s in [0, l]."""
    ratio = position / length
    nearest = round(ratio)
    if abs(ratio - nearest) <= _NODE_TOL * max(1.0, abs(ratio)):
        ratio = float(nearest)  # snap to the node to avoid s = l*(1 - 1e-16) artefacts
    index = min(int(math.floor(ratio)), elements - 1)
    s = min(max((ratio - index) * length, 0.0), length)
    return index + 1, s


def _element_dofs(index: int, offset: int) -> list[int]:
    """Global indices of ``[theta, w_{i-1}, t_{i-1}, w_i, t_i]`` in the unconstrained layout."""
    first = offset + 1 + 2 * (index - 1)
    return [offset, first, first + 1, first + 2, first + 3]


def _check_published(params: ArmParameters) -> None:
    length = params.arm_length
    problems = []
    if abs(params.payload_position - length) > _NODE_TOL * length:
        problems.append(
            f"the payload must sit at the tip (payload_position={params.payload_position!r}, "
            f"arm_length={length!r})"
        )
    if params.payload_inertia != 0.0:
        problems.append(f"payload_inertia must be 0, got {params.payload_inertia!r}")
    if math.isfinite(params.coupling_stiffness):
        problems.append(
            f"coupling_stiffness must be inf (rigid), got {params.coupling_stiffness!r}"
        )
    ratio = params.sensor_position / (length / params.elements)
    if abs(ratio - round(ratio)) > _NODE_TOL * max(1.0, ratio):
        problems.append(
            f"the sensor must sit on a node (sensor_position={params.sensor_position!r}, "
            f"node spacing {length / params.elements!r})"
        )
    if problems:
        msg = (
            "The 'published' formulation uses the matrices printed in the paper, which do not "
            "support this parameter set: " + "; ".join(problems) + ". Use formulation="
            "'consistent' for it."
        )
        raise ModelError(msg)


@dataclass(frozen=True)
class BeamModel:
    """Linearised mechanical model ``M q'' + K q = b tau`` of the arm (eq. 42–43).

    Parameters
    ----------
    mass : array_like
        Mass matrix M, shape (d, d), symmetric positive definite [kg, kg m, kg m^2].
    stiffness : array_like
        Stiffness matrix K, shape (d, d), symmetric positive semidefinite.
    input : array_like
        Torque input vector b, shape (d,) (1 at the actuated rotation DOF).
    dof_names : sequence of str
        Names of the d generalised coordinates (see the module docstring).
    parameters : ArmParameters
        The parameters the model was built from.
    formulation : {'consistent', 'published'}
        The formulation that produced the matrices.
    motor_angle_row : array_like
        Row vector c, shape (d,), with ``motor angle = c @ q`` [rad].
    sensor_displacement_row : array_like
        Row vector c, shape (d,), with the tangential arm displacement at the sensor,
        ``r_s*theta + w(r_s) = c @ q`` [m].

    Raises
    ------
    ModelError
        If the shapes disagree, an entry is not finite, M or K is not symmetric, or M is not
        positive definite.
    """

    mass: FloatArray
    stiffness: FloatArray
    input: FloatArray
    dof_names: tuple[str, ...]
    parameters: ArmParameters
    formulation: Formulation
    motor_angle_row: FloatArray
    sensor_displacement_row: FloatArray

    def __post_init__(self) -> None:
        mass = np.array(self.mass, dtype=float)
        stiffness = np.array(self.stiffness, dtype=float)
        d = mass.shape[0] if mass.ndim == 2 else -1
        if mass.shape != (d, d) or d < 1:
            msg = f"Beam model: 'mass' must be a square matrix, found shape {mass.shape}."
            raise ModelError(msg)
        if stiffness.shape != (d, d):
            msg = f"Beam model: 'stiffness' expected shape ({d}, {d}) but found {stiffness.shape}."
            raise ModelError(msg)
        vectors = {}
        for name in ("input", "motor_angle_row", "sensor_displacement_row"):
            vec = np.array(getattr(self, name), dtype=float)
            if vec.shape != (d,):
                msg = f"Beam model: {name!r} expected shape ({d},) but found {vec.shape}."
                raise ModelError(msg)
            vectors[name] = vec
        for name, arr in (("mass", mass), ("stiffness", stiffness), *vectors.items()):
            if not np.all(np.isfinite(arr)):
                msg = f"Beam model: {name!r} contains NaN or infinite entries."
                raise ModelError(msg)
        for name, arr in (("mass", mass), ("stiffness", stiffness)):
            scale = max(float(np.max(np.abs(arr))), np.finfo(float).tiny)
            asym = float(np.max(np.abs(arr - arr.T)))
            if asym > 1e-12 * scale:
                msg = f"Beam model: {name!r} is not symmetric (max |A - A^T| = {asym!r})."
                raise ModelError(msg)
        try:
            scipy.linalg.cholesky(mass, lower=True)
        except np.linalg.LinAlgError as err:
            msg = "Beam model: 'mass' is not positive definite."
            raise ModelError(msg) from err
        names = tuple(str(n) for n in self.dof_names)
        if len(names) != d:
            msg = f"Beam model: {d} DOFs but {len(names)} dof_names {names!r}."
            raise ModelError(msg)
        if self.formulation not in FORMULATIONS:
            msg = (
                f"Beam model: 'formulation' must be one of {FORMULATIONS!r}, "
                f"got {self.formulation!r}."
            )
            raise ModelError(msg)
        for name, arr in (("mass", mass), ("stiffness", stiffness), *vectors.items()):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dof_names", names)

    @property
    def n_dof(self) -> int:
        """Number of generalised coordinates d."""
        return int(self.mass.shape[0])

    @property
    def rigid_rotation(self) -> FloatArray:
        """Rigid-body rotation vector r (d,): 1 at the rotor/hub angles, 0 at the deflections."""
        r = np.zeros(self.n_dof)
        for k, name in enumerate(self.dof_names):
            if name in ("rotor_angle", "hub_angle"):
                r[k] = 1.0
        return r

    def sensor_acceleration(self) -> tuple[FloatArray, float]:
        """Row ``c_a`` (d,) and feedthrough ``d_a`` with ``a = c_a @ q + d_a * tau`` [m/s^2].

        From ``q'' = M^-1 (b tau - K q)`` (eq. 42): ``c_a = -c M^-1 K``, ``d_a = c M^-1 b`` with
        ``c`` the sensor displacement row.
        """
        factor = scipy.linalg.cho_factor(self.mass)
        g = scipy.linalg.cho_solve(factor, self.sensor_displacement_row)  # M^-1 c^T (M symm.)
        return -(g @ self.stiffness), float(g @ self.input)


def assemble_beam(
    params: ArmParameters, *, formulation: Formulation = "consistent"
) -> BeamModel:
    """Assemble the linearised FE model of the rotating arm.

    Implements eq. (7)–(10) and (16)–(19) summed as (41) and constrained as (43) for the
    ``published`` formulation; the ``consistent`` formulation uses the same energies (8), (17)
    with the shape vector of eq. (7) evaluated consistently (module docstring).

    Parameters
    ----------
    params : ArmParameters
        Arm parameters (SI units).
    formulation : {'consistent', 'published'}, keyword-only
        Which matrices to build (see the module docstring).

    Returns
    -------
    BeamModel
        M, K (d, d), b (d,) with ``d = 2n + 1`` (``2n + 2`` with a finite coupling stiffness).

    Raises
    ------
    ModelError
        If ``formulation`` is unknown, or the ``published`` formulation is asked for a
        parameter set its printed matrices do not describe.
    """
    if not isinstance(params, ArmParameters):
        msg = f"Argument 'params' must be ArmParameters, got {type(params).__name__!r}."
        raise ModelError(msg)
    if formulation not in FORMULATIONS:
        msg = f"Argument 'formulation' must be one of {FORMULATIONS!r}, got {formulation!r}."
        raise ModelError(msg)
    if formulation == "published":
        _check_published(params)
    n = params.elements
    length = params.arm_length / n
    rotor = math.isfinite(params.coupling_stiffness)
    offset = 1 if rotor else 0  # index of hub_angle
    full = offset + 1 + 2 * (n + 1)  # with the clamped node 0
    mass = np.zeros((full, full))
    stiff = np.zeros((full, full))
    element = _published_element if formulation == "published" else _consistent_element
    for i in range(1, n + 1):  # eq. (41): sum of the element energies
        me, ke = element(i, length, params.mass_per_length, params.flexural_rigidity)
        dofs = _element_dofs(i, offset)
        mass[np.ix_(dofs, dofs)] += me
        stiff[np.ix_(dofs[1:], dofs[1:])] += ke
    mass[offset, offset] += params.hub_inertia  # T_h = J_h theta'^2 / 2
    if rotor:
        mass[0, 0] += params.rotor_inertia
        k = params.coupling_stiffness
        stiff[np.ix_([0, offset], [0, offset])] += k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    else:
        mass[offset, offset] += params.rotor_inertia

    if formulation == "published":
        # eq. (16): lever l*(n+1) on the tip displacement q_{2n+1}
        tip = offset + 1 + 2 * n
        lever = length * (n + 1)
        dofs = [offset, tip]
        payload = np.array([[lever**2, lever], [lever, 1.0]])
        mass[np.ix_(dofs, dofs)] += params.payload_mass * payload
    else:
        index, s = _locate(params.payload_position, length, n)
        dofs = _element_dofs(index, offset)
        vec = np.concatenate(([params.payload_position], hermite_shape_functions(s, length)))
        mass[np.ix_(dofs, dofs)] += params.payload_mass * np.outer(vec, vec)
        if params.payload_inertia > 0.0:  # T = J_p (theta' + w'(r_p)')^2 / 2
            rot = np.concatenate(([1.0], hermite_shape_functions(s, length, derivative=1)))
            mass[np.ix_(dofs, dofs)] += params.payload_inertia * np.outer(rot, rot)

    sensor = np.zeros(full)
    index, s = _locate(params.sensor_position, length, n)
    dofs = _element_dofs(index, offset)
    sensor[dofs] += np.concatenate(([params.sensor_position], hermite_shape_functions(s, length)))

    keep = np.r_[0 : offset + 1, offset + 3 : full]  # eq. (43): q1 = q2 = 0
    names = (["rotor_angle"] if rotor else []) + ["hub_angle"]
    for j in range(1, n + 1):
        names += [f"deflection_{j}", f"slope_{j}"]
    b = np.zeros(keep.size)
    b[0] = 1.0  # torque on the rotor (finite coupling) or on the hub
    motor = np.zeros(keep.size)
    motor[0] = 1.0
    return BeamModel(
        mass=mass[np.ix_(keep, keep)],
        stiffness=stiff[np.ix_(keep, keep)],
        input=b,
        dof_names=tuple(names),
        parameters=params,
        formulation=formulation,
        motor_angle_row=motor,
        sensor_displacement_row=sensor[keep],
    )


def _metadata(model: BeamModel) -> dict[str, object]:
    p = model.parameters
    coupling = p.coupling_stiffness if math.isfinite(p.coupling_stiffness) else None
    return {
        "source": "analytical",
        "formulation": model.formulation,
        "elements": p.elements,
        "load_position": p.payload_position,
        "sensor_position": p.sensor_position,
        "arm_length": p.arm_length,
        "coupling_stiffness": coupling,  # [N m/rad]; None for a rigid coupling
    }


def beam_state_space(model: BeamModel) -> Plant:
    """Linearised state-space model of eq. (44) with motor and arm outputs.

    Parameters
    ----------
    model : BeamModel
        Model from :func:`assemble_beam` (d DOFs).

    Returns
    -------
    Plant
        ``z = [q, q']`` (2d states, named ``<dof>`` and ``<dof>_rate``),
        ``A = [[0, I], [-M^-1 K, 0]]``, ``B = [0; M^-1 b]`` (eq. 44); input ``torque`` [N m];
        outputs ``motor_angle`` [rad], ``motor_velocity`` [rad/s], ``arm_displacement`` [m]
        (``r_s*theta + w(r_s)``, eq. 45) and ``arm_acceleration`` [m/s^2] (its second
        derivative, with a direct feedthrough from the torque).
    """
    d = model.n_dof
    factor = scipy.linalg.cho_factor(model.mass)
    minv_k = scipy.linalg.cho_solve(factor, model.stiffness)
    minv_b = scipy.linalg.cho_solve(factor, model.input)
    a = np.block([[np.zeros((d, d)), np.eye(d)], [-minv_k, np.zeros((d, d))]])  # eq. (44)
    b = np.concatenate((np.zeros(d), minv_b))[:, None]
    zero = np.zeros(d)
    acc_row, acc_ff = model.sensor_acceleration()
    c = np.vstack(
        [
            np.concatenate((model.motor_angle_row, zero)),
            np.concatenate((zero, model.motor_angle_row)),
            np.concatenate((model.sensor_displacement_row, zero)),
            np.concatenate((acc_row, zero)),
        ]
    )
    dmat = np.array([[0.0], [0.0], [0.0], [acc_ff]])
    return Plant(
        a,
        b,
        c,
        dmat,
        input_names=("torque",),
        output_names=(MOTOR_ANGLE, "motor_velocity", ARM_DISPLACEMENT, "arm_acceleration"),
        state_names=model.dof_names + tuple(f"{n}_rate" for n in model.dof_names),
        input_units=("N m",),
        output_units=("rad", "rad/s", "m", "m/s^2"),
        metadata=_metadata(model),
    )


def beam_modal_data(model: BeamModel) -> ModalData:
    """Natural frequencies and mass-normalised mode shapes of the beam model.

    Solves ``K phi = omega^2 M phi`` (scipy.linalg.eigh). The rigid-body rotation ``r`` (1 at the
    rotor and hub angles) satisfies ``K r = 0`` exactly; it is taken as the first mode with
    ``omega = 0`` exactly and ``phi_0 = r / sqrt(r^T M r)``, and the flexible modes are computed in
    the M-orthogonal complement of ``r``, so round-off cannot leave a spurious small frequency.

    Parameters
    ----------
    model : BeamModel
        Model from :func:`assemble_beam` (d DOFs).

    Returns
    -------
    ModalData
        d modes (ascending ``omega`` [rad/s]); ``actuator`` is the mode shape at the torque DOF;
        sensors ``motor_angle`` [rad] and ``arm_displacement`` [m]; signs normalised with
        :meth:`ModalData.normalised_signs`; metadata ``source='analytical'``, ``formulation``,
        ``elements``, ``load_position`` [m], ``sensor_position`` [m].

    Raises
    ------
    ModelError
        If the stiffness matrix does not vanish on the rigid rotation.
    """
    m, k = model.mass, model.stiffness
    r = model.rigid_rotation
    residual = float(np.linalg.norm(k @ r))
    if residual > 1e-9 * max(float(np.linalg.norm(k)), 1.0) * float(np.linalg.norm(r)):
        msg = (
            "Beam model: the stiffness does not vanish on the rigid rotation "
            f"(|K r| = {residual!r})."
        )
        raise ModelError(msg)
    mr = m @ r
    phi0 = r / math.sqrt(float(r @ mr))
    basis = scipy.linalg.null_space(mr[None, :])  # (d, d-1), M-orthogonal to r
    lam, y = scipy.linalg.eigh(basis.T @ k @ basis, basis.T @ m @ basis)
    if lam.size and lam[0] <= 0.0:
        msg = f"Beam model: a flexible mode has a non-positive eigenvalue {lam[0]!r}."
        raise ModelError(msg)
    omega = np.concatenate(([0.0], np.sqrt(lam)))
    shapes = np.column_stack((phi0, basis @ y))  # (d, d), phi^T M phi = I
    actuator = model.input @ shapes  # b^T phi: the mode shape at the torque DOF
    sensors = np.vstack((model.motor_angle_row @ shapes, model.sensor_displacement_row @ shapes))
    data = ModalData(
        omega,
        actuator,
        sensors,
        (MOTOR_ANGLE, ARM_DISPLACEMENT),
        ("rad", "m"),
        _metadata(model),
    )
    return data.normalised_signs()


def beam_poles(model: BeamModel) -> NDArray[np.complex128]:
    """Poles of the undamped state space (44) [rad/s]: ``0, 0`` and ``±j*omega_k``.

    Computed from :func:`beam_modal_data` (more accurate than ``eig(A)``, equal up to
    rounding), sorted like :meth:`Plant.poles` (by magnitude, then imaginary part).

    Returns
    -------
    ndarray
        Complex array of shape (2d,).
    """
    omega = beam_modal_data(model).omega
    poles = np.concatenate((-1j * omega, 1j * omega))
    order = np.lexsort((poles.imag, np.abs(poles)))
    return np.asarray(poles[order], dtype=complex)
