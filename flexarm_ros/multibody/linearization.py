"""The bench arm's own linearisation about its operating point, and Ms of a controller on it.

The multibody model (:class:`~flexarm_ros.multibody.MultibodyPlant`) is linearised at rest in its
undeformed configuration with Exudyn's own system matrices (``mbs.ComputeLinearizedSystem``:
mass M, stiffness K = -d(rhs)/dq and damping D = -d(rhs)/dq' of the ODE2 equations, and the
constraint Jacobian C_q of the joints). The constrained coordinates are eliminated by a basis N
of the null space of C_q (``q = N z``; the constraints are linear at rest), giving
``N^T M N z'' + N^T D N z' + N^T K N z = N^T b tau`` with ``b`` the torque's direction (+ on the
rotor, - on the stator of a flexible base). Bearing friction enters as its slope dF/dv at the
operating velocity (a viscous term between rotor and stator; the Coulomb/Stribeck part is flat
there); torque ripple is a disturbance of the moving rotor, not a stiffness, and is left out.

The drive is the plant's own per-sample chain (:class:`~flexarm_ros.multibody.plant._Drive`):
``delay_samples`` of delay, the current loop discretised exactly with the torque held over a
sample equal to the loop output's mean over it, then the mechanics discretised exactly for that
held torque (zero-order hold). Outputs follow the sample timing of the plant: ``y[k]`` is the
state at ``kT`` before the command ``c[k]`` acts, so ``P(z) = C (zI - A)^-1 B`` from the command
to the motor velocity (rotor minus stator) [rad/s] and the accelerometer (normal acceleration
at r_s; it feeds through the torque of the previous sample, kept as a state) [m/s^2].

The sensitivity ``S = 1 / (1 + C(e^{jwT}) P(e^{jwT}))`` of a PI + filter controller (anything
with ``frequency_response(omega)`` and ``dt``, e.g. :class:`flexarm_ros.control.ControllerDesign`)
then gives ``Ms = ||S||_inf`` on a dense grid up to the Nyquist frequency (eq. 48 of [1]).

References
----------
.. [1] L. Goubej et al., Appl. Sci. 11(8), 3689, 2021.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import SimulationError
from flexarm_ros.multibody.parameters import BenchArmParameters
from flexarm_ros.multibody.plant import MultibodyPlant

__all__ = [
    "BenchLinearization",
    "SensitivityPeak",
    "bench_sensitivity_peaks",
    "closed_loop_pole_radius",
    "dense_grid",
    "linearize",
    "sensitivity_peak",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Output names of the linearisation, in row order.
OUTPUT_NAMES = ("motor_velocity", "arm_acceleration")


class _Controller(Protocol):
    dt: float

    def frequency_response(self, omega: ArrayLike) -> ComplexArray: ...

    def discrete_state_space(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]: ...


@dataclass(frozen=True)
class BenchLinearization:
    """Discrete state space of the bench arm from the torque command to the sensors.

    Attributes
    ----------
    A, B, C : ndarray
        ``x[k+1] = A x[k] + B c[k]``, ``y[k] = C x[k]`` (no feedthrough), shapes (n, n),
        (n, 1), (2, n); rows of C: :data:`OUTPUT_NAMES`.
    sample_time : float
        T [s].
    load_position : float
        Payload radius r_p of the linearised arm [m].
    frequencies : ndarray
        Undamped natural frequencies of the constrained mechanics [rad/s], ascending (the rigid
        rotation first, 0).
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    sample_time: float
    load_position: float
    frequencies: FloatArray
    output_names: tuple[str, ...] = OUTPUT_NAMES

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """``P(e^{j omega T})`` of both outputs, shape (2, k); omega [rad/s]."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        z = np.exp(1j * w * self.sample_time)
        # one linear solve per point: the overdamped axial modes make the eigenvectors of A
        # nearly dependent, so a modal form would lose the accelerometer's response
        n = self.A.shape[0]
        out = np.empty((self.C.shape[0], w.size), dtype=complex)
        eye = np.eye(n)
        for start in range(0, w.size, 128):
            zz = z[start:start + 128]
            lhs = zz[:, None, None] * eye[None] - self.A[None]
            rhs = np.broadcast_to(self.B.astype(complex), (zz.size, n, 1))
            out[:, start:start + 128] = self.C @ np.linalg.solve(lhs, rhs)[..., 0].T
        return out

    def simulate(self, commands: ArrayLike) -> FloatArray:
        """Outputs y[k] before each command, shape (N, 2), from rest."""
        u = np.asarray(commands, dtype=float)
        x = np.zeros(self.A.shape[0])
        out = np.empty((u.size, 2))
        for k, value in enumerate(u):
            out[k] = self.C @ x
            x = self.A @ x + self.B[:, 0] * value
        return out


def _drive_rows(plant: MultibodyPlant) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Discrete drive chain command -> held torque: (Ad, Bd, Cd, Dd), the plant's own numbers."""
    drive = plant._drive  # noqa: SLF001 - the same subpackage: one implementation of the chain
    d = drive.delay
    n = d + (2 if drive.loop else 0)
    a, b = np.zeros((n, n)), np.zeros((n, 1))
    cu, du = np.zeros((1, n)), np.zeros((1, 1))  # the delayed command u
    if d:
        a[1:d, : d - 1] = np.eye(d - 1)
        b[0, 0] = 1.0
        cu[0, d - 1] = 1.0
    else:
        du[0, 0] = 1.0
    if not drive.loop:
        return a, b, cu, du
    i = slice(d, d + 2)
    a[i, :] += np.outer(drive.bd, cu[0])
    a[i, i] += drive.ad
    b[i, 0] += drive.bd * du[0, 0]
    c = np.zeros((1, n))
    c[0, i] = drive.mean_x
    c += drive.mean_u * cu
    return a, b, c, drive.mean_u * du


def linearize(
    params: BenchArmParameters, *, load_position: float | None = None,
    friction_velocity: float = 10.0,
) -> BenchLinearization:
    """Linearise the bench arm at rest, drive chain included, discretised at the sample time.

    Parameters
    ----------
    params : BenchArmParameters
        The arm (``stage.payload_position`` unless ``load_position`` is given [m]).
    load_position : float, optional
        Payload radius r_p [m].
    friction_velocity : float
        Motor velocity [rad/s] at which the friction slope dF/dv is taken (10 rad/s, the demo's
        velocity step: the viscous coefficient; 0 would give the regularised stiction slope).

    Raises
    ------
    SimulationError
        If the constrained mass matrix is singular.
    """
    if load_position is not None:
        params = dataclasses.replace(
            params, stage=params.stage.replace(payload_position=float(load_position)))
    plant = MultibodyPlant(params)
    mbs = plant.mbs
    m, k, d, cq = mbs.ComputeLinearizedSystem(
        plant.settings, returnConstraintJacobian=True)[:4]
    m, k, d = (np.asarray(x, dtype=float) for x in (m, k, d))
    nq = m.shape[0]
    g = np.zeros(nq)  # the relative rotor coordinate (encoder, friction)
    g[plant._i_rotor] = 1.0  # noqa: SLF001
    b = g.copy()
    if plant._i_stator is not None:  # noqa: SLF001
        g[plant._i_stator] = -1.0  # noqa: SLF001
        b[plant._i_stator] = -1.0  # noqa: SLF001
    drive = params.drive
    if drive.has_friction:
        h = 1e-6 * max(1.0, abs(friction_velocity))
        slope = (drive.friction_torque(friction_velocity + h)
                 - drive.friction_torque(friction_velocity - h)) / (2.0 * h)
        d = d + slope * np.outer(g, g)
    cq = np.atleast_2d(np.asarray(cq, dtype=float))
    if cq.size and cq.shape[1] != nq:  # Exudyn returns the Jacobian as (n_ode2, n_ae)
        cq = cq.T
    basis = scipy.linalg.null_space(cq) if cq.size else np.eye(nq)
    mz, kz, dz = (basis.T @ x @ basis for x in (m, k, d))
    if np.linalg.cond(mz) > 1e14:
        msg = "The constrained mass matrix of the bench arm is singular; no linearisation."
        raise SimulationError(msg)
    # modal coordinates z = V eta (an exact congruence for any V); the rigid rotation eta_0
    # (K V_0 = 0, and damping acts on its rate only) feeds nothing and is seen by no output, so
    # its angle is dropped (the loop's poles then exclude it; no Jordan block at z = 1).
    omega2, vec = scipy.linalg.eigh(0.5 * (kz + kz.T), mz)
    basis = basis @ vec
    mz, kz, dz = (vec.T @ x @ vec for x in (mz, kz, dz))
    minv = np.linalg.inv(mz)
    nz = basis.shape[1]
    a_c = np.block([[np.zeros((nz, nz)), np.eye(nz)], [-minv @ kz, -minv @ dz]])
    b_c = np.r_[np.zeros(nz), minv @ basis.T @ b]
    acc_row = np.zeros(nq)  # normal acceleration at r_s at rest = the y component
    acc_row[plant._sensor_idx] = plant._sensor_shape[1]  # noqa: SLF001
    acc_z = acc_row @ basis
    c_vel = np.r_[np.zeros(nz), g @ basis]
    c_acc = np.r_[acc_z @ (-minv @ kz), acc_z @ (-minv @ dz)]
    d_acc = float(acc_z @ minv @ basis.T @ b)

    keep = np.r_[1:2 * nz]  # drop the rigid angle (the lowest mode's coordinate)
    a_c, b_c, c_vel, c_acc = a_c[np.ix_(keep, keep)], b_c[keep], c_vel[keep], c_acc[keep]
    t = plant.sample_time
    nx = 2 * nz - 1
    big = np.zeros((nx + 1, nx + 1))
    big[:nx, :nx] = a_c
    big[:nx, nx] = b_c
    e = scipy.linalg.expm(big * t)
    phi, gam = e[:nx, :nx], e[:nx, nx]

    ad, bd, cd, dd = _drive_rows(plant)
    nd = ad.shape[0]
    n = nd + nx + 1  # [drive; mechanics; torque of the previous sample]
    a = np.zeros((n, n))
    bb = np.zeros((n, 1))
    a[:nd, :nd] = ad
    bb[:nd] = bd
    a[nd:nd + nx, nd:nd + nx] = phi
    a[nd:nd + nx, :nd] = np.outer(gam, cd[0])
    bb[nd:nd + nx, 0] = gam * dd[0, 0]
    a[-1, :nd] = cd[0]
    bb[-1, 0] = dd[0, 0]
    c = np.zeros((2, n))
    c[0, nd:nd + nx] = c_vel
    c[1, nd:nd + nx] = c_acc
    c[1, -1] = d_acc
    return BenchLinearization(
        A=a, B=bb, C=c, sample_time=t, load_position=plant.load_position,
        frequencies=np.sqrt(np.clip(np.sort(omega2), 0.0, None)),
    )


@dataclass(frozen=True)
class SensitivityPeak:
    """``Ms = max |S|`` of one linearisation, where it occurs [rad/s], and loop stability.

    ``max_pole_radius`` is the largest ``|z|`` of the closed loop without the rigid angle (which
    the velocity loop cannot see); ``Ms`` only means a margin when ``stable``.
    """

    load_position: float
    ms: float
    omega: float
    max_pole_radius: float
    stable: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {"load_position": self.load_position, "ms": self.ms, "omega": self.omega,
                "max_pole_radius": self.max_pole_radius, "stable": self.stable}


def closed_loop_pole_radius(lin: BenchLinearization, controller: _Controller) -> float:
    """Largest ``|z|`` of the loop ``c = C(z) (0 - v)`` on the linearisation.

    The rigid angle (at z = 1 whatever the gains) is not a state of the linearisation.
    """
    ac, bc, cc, dc = (np.atleast_2d(np.asarray(x, dtype=float))
                      for x in controller.discrete_state_space())
    a, b, cv = lin.A, lin.B, lin.C[:1]
    n, nc = a.shape[0], ac.shape[0]
    big = np.zeros((n + nc, n + nc))
    big[:n, :n] = a - b @ dc @ cv
    big[:n, n:] = b @ cc
    big[n:, :n] = -bc @ cv
    big[n:, n:] = ac
    return float(np.max(np.abs(np.linalg.eigvals(big))))


def dense_grid(sample_time: float, points: int = 8000) -> FloatArray:
    """Log-spaced grid from 0.1 rad/s to just below the Nyquist frequency pi/T.

    8000 points: 0.15 % spacing, below a tenth of the half-power width of any mode with
    zeta >= 1 % (the peak is then refined between the neighbours of the largest point).
    """
    return np.geomspace(0.1, (1.0 - 1e-6) * math.pi / sample_time, points)


def sensitivity_peak(
    lin: BenchLinearization, controller: _Controller, omega: ArrayLike | None = None,
) -> SensitivityPeak:
    """``Ms = ||S||_inf`` of ``controller`` on the linearisation (grid, then refined locally).

    Raises
    ------
    SimulationError
        If the controller's sample time is not the linearisation's.
    """
    if not math.isclose(controller.dt, lin.sample_time, rel_tol=1e-12):
        msg = (f"The controller's sample time {controller.dt!r} s is not the plant's "
               f"{lin.sample_time!r} s.")
        raise SimulationError(msg)
    w = dense_grid(lin.sample_time) if omega is None else np.asarray(omega, dtype=float)

    def s_abs(freq: FloatArray) -> FloatArray:
        loop = controller.frequency_response(freq) * lin.frequency_response(freq)[0]
        return np.abs(1.0 / (1.0 + loop))

    values = s_abs(w)
    i = int(np.argmax(values))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    fine = np.linspace(lo, hi, 401)
    fine_values = s_abs(fine)
    j = int(np.argmax(fine_values))
    ms, at = ((fine_values[j], fine[j]) if fine_values[j] > values[i] else (values[i], w[i]))
    radius = closed_loop_pole_radius(lin, controller)
    return SensitivityPeak(lin.load_position, float(ms), float(at), radius, radius < 1.0 - 1e-12)


def bench_sensitivity_peaks(
    params: BenchArmParameters, controller: _Controller, positions: ArrayLike, *,
    mounting_offset: float = 0.0, omega: ArrayLike | None = None,
) -> list[SensitivityPeak]:
    """Ms of ``controller`` on the bench arm's linearisation at each dial position [m].

    The payload sits at ``position + mounting_offset`` (see
    :func:`flexarm_ros.multibody.backend.bench_parameters_for`); the reported
    ``load_position`` is that radius.
    """
    return [
        sensitivity_peak(linearize(params, load_position=float(p) + mounting_offset),
                         controller, omega)
        for p in np.atleast_1d(np.asarray(positions, dtype=float))
    ]
