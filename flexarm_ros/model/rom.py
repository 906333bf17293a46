"""Reduced-order model (ROM) from modal data: truncation, balanced mode selection, damping, actuator.

Implements the two-step reduction of sec. 2.3.2 / 3.2.2 of the paper:

1. modal truncation: every mode above a cutoff frequency is dropped;
2. balanced truncation used as a *mode-selection* method: the Hankel singular values of the
   flexible part (the rigid-body mode set aside, because the Gramians of an integrator do not
   exist, and restored afterwards) rank the balanced states; each balanced state is attributed to
   the physical modes it is made of, and the modes carrying the largest Hankel singular values
   are kept (Fig. 11).

Then modal damping (one ratio for all modes or one per mode, sec. 3.5) and the actuator's internal
current loop as a 2nd-order element at the input (sec. 3.7) are added. The state layout is

    [tau_a, tau_a', eta_0, eta_0', eta_1, eta_1', ...]

(actuator torque and its rate, then each kept mode's coordinate and velocity), with input
``torque`` [N m] (the torque command) and outputs ``motor_angle`` [rad], ``motor_velocity``
[rad/s] and ``arm_acceleration`` [m/s^2] (tangential, at the accelerometer).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ModelError
from flexarm_ros.model.modal import ARM_DISPLACEMENT, MOTOR_ANGLE, ModalData
from flexarm_ros.model.plant import Plant

__all__ = [
    "ActuatorModel",
    "ModeSelection",
    "Rom",
    "build_rom",
    "modal_state_space",
    "select_modes_balanced",
]

FloatArray = NDArray[np.float64]

OUTPUTS = ("motor_angle", "motor_velocity", "arm_acceleration")
OUTPUT_UNITS = ("rad", "rad/s", "m/s^2")


@dataclass(frozen=True)
class ActuatorModel:
    """Closed current loop of the drive as ``w_a^2 / (s^2 + 2 zeta_a w_a s + w_a^2)``.

    Parameters
    ----------
    bandwidth : float
        Natural frequency w_a [rad/s]; ``math.inf`` for an ideal actuator (no states).
    damping : float
        Damping ratio zeta_a (> 0).
    """

    bandwidth: float = 2.0 * math.pi * 800.0
    damping: float = 0.7

    def __post_init__(self) -> None:
        if not (self.bandwidth > 0.0) or math.isnan(self.bandwidth):
            msg = f"Actuator bandwidth must be > 0 rad/s (inf for ideal), got {self.bandwidth!r}."
            raise ModelError(msg)
        if not (math.isfinite(self.damping) and self.damping > 0.0):
            msg = f"Actuator damping ratio must be a positive number, got {self.damping!r}."
            raise ModelError(msg)

    @property
    def ideal(self) -> bool:
        """True when the actuator has no dynamics (infinite bandwidth)."""
        return math.isinf(self.bandwidth)


@dataclass(frozen=True)
class ModeSelection:
    """Outcome of the balanced mode selection (Fig. 11 of the paper).

    Attributes
    ----------
    kept : tuple of int
        Indices (into the input modal data) of the kept modes, rigid-body modes included.
    candidates : tuple of int
        Flexible modes below the cutoff that took part in the selection.
    hankel_singular_values : ndarray
        Hankel singular values of the flexible candidate model, descending.
    score : ndarray
        Per candidate mode: the sum of the Hankel singular values attributed to it.
    controllability, observability : ndarray
        Per candidate mode: trace of its 2x2 block of the controllability / observability
        Gramian, normalised to a maximum of 1 (the bars of Fig. 11).
    """

    kept: tuple[int, ...]
    candidates: tuple[int, ...]
    hankel_singular_values: FloatArray
    score: FloatArray
    controllability: FloatArray
    observability: FloatArray

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary."""
        return {
            "kept": list(self.kept),
            "candidates": list(self.candidates),
            "hankel_singular_values": self.hankel_singular_values.tolist(),
            "score": self.score.tolist(),
            "controllability": self.controllability.tolist(),
            "observability": self.observability.tolist(),
        }


@dataclass(frozen=True)
class Rom:
    """A reduced-order model: its plant, the modal data and damping it was built from."""

    plant: Plant
    modal: ModalData
    damping: FloatArray
    actuator: ActuatorModel
    selection: ModeSelection | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_modes(self) -> int:
        """Number of modes in the ROM (rigid-body modes included)."""
        return self.modal.n_modes


def _damping_vector(damping: float | ArrayLike, modal: ModalData) -> FloatArray:
    zeta = np.asarray(damping, dtype=float)
    if zeta.ndim == 0:
        zeta = np.full(modal.n_modes, float(zeta))
    if zeta.shape != (modal.n_modes,):
        msg = (
            f"Modal damping expected one ratio or {modal.n_modes} ratios (one per mode), "
            f"found shape {zeta.shape}."
        )
        raise ModelError(msg)
    if not np.all(np.isfinite(zeta)) or np.any(zeta < 0.0):
        msg = f"Modal damping ratios must be finite and >= 0, got {zeta!r}."
        raise ModelError(msg)
    zeta = zeta.copy()
    zeta[modal.rigid_body_modes()] = 0.0
    return zeta


def modal_state_space(
    modal: ModalData,
    damping: float | ArrayLike = 0.01,
    actuator: ActuatorModel | None = None,
    *,
    metadata: dict[str, Any] | None = None,
) -> Plant:
    """State space of a modal model with modal damping and actuator (the ROM's plant).

    Parameters
    ----------
    modal : ModalData
        Frequencies and mass-normalised mode shapes; needs the sensors ``motor_angle`` and
        ``arm_displacement``.
    damping : float or array_like
        Modal damping ratio, one for all modes or one per mode (rigid-body modes get 0).
    actuator : ActuatorModel, optional
        Current-loop dynamics at the input (default :class:`ActuatorModel`); pass
        ``ActuatorModel(bandwidth=math.inf)`` for none.

    Returns
    -------
    Plant
        Input ``torque``; outputs ``motor_angle``, ``motor_velocity``, ``arm_acceleration``.
        Each mode obeys ``eta'' + 2 zeta w eta' + w^2 eta = phi_a tau_a`` (sec. 3.5).
    """
    actuator = actuator or ActuatorModel()
    zeta = _damping_vector(damping, modal)
    phi_m = modal.sensor(MOTOR_ANGLE)
    phi_s = modal.sensor(ARM_DISPLACEMENT)
    phi_a = modal.actuator
    w = modal.omega
    k = modal.n_modes
    na = 0 if actuator.ideal else 2
    n = na + 2 * k
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((3, n))
    d = np.zeros((3, 1))
    names: list[str] = []
    if na:
        wa, za = actuator.bandwidth, actuator.damping
        a[0, 1] = 1.0
        a[1, 0] = -(wa**2)
        a[1, 1] = -2.0 * za * wa
        b[1, 0] = wa**2
        names += ["actuator_torque", "actuator_torque_rate"]
    for i in range(k):
        q, v = na + 2 * i, na + 2 * i + 1
        a[q, v] = 1.0
        a[v, q] = -(w[i] ** 2)
        a[v, v] = -2.0 * zeta[i] * w[i]
        if na:
            a[v, 0] = phi_a[i]
        else:
            b[v, 0] = phi_a[i]
        c[0, q] = phi_m[i]
        c[1, v] = phi_m[i]
        # Acceleration at the sensor: sum phi_s * eta'' (eq. 44 outputs, second derivative).
        c[2, q] = -phi_s[i] * w[i] ** 2
        c[2, v] = -phi_s[i] * 2.0 * zeta[i] * w[i]
        if na:
            c[2, 0] += phi_s[i] * phi_a[i]
        else:
            d[2, 0] += phi_s[i] * phi_a[i]
        names += [f"mode{i}", f"mode{i}_rate"]
    meta = dict(modal.metadata)
    meta.update(metadata or {})
    meta.update(
        {
            "modal_omega": w.tolist(),
            "modal_damping": zeta.tolist(),
            "modal_actuator": phi_a.tolist(),
            "actuator_states": na,
            "actuator_bandwidth": None if actuator.ideal else actuator.bandwidth,
            "actuator_damping": actuator.damping,
        }
    )
    return Plant(
        a,
        b,
        c,
        d,
        input_names=("torque",),
        output_names=OUTPUTS,
        state_names=tuple(names),
        input_units=("N m",),
        output_units=OUTPUT_UNITS,
        metadata=meta,
    )


def select_modes_balanced(
    modal: ModalData,
    n_modes: int,
    *,
    damping: float | ArrayLike = 0.01,
    cutoff: float = math.inf,
    outputs: tuple[str, ...] = ("motor_velocity", "arm_acceleration"),
) -> ModeSelection:
    """Select ``n_modes`` flexible modes by balanced truncation (sec. 3.2.2, Fig. 11).

    The rigid-body modes are set aside (their Gramians do not exist) and always kept. For the
    flexible modes below ``cutoff`` the modal state space (no actuator; outputs ``outputs``, each
    scaled to a unit H2 norm so that velocity and acceleration weigh alike) is balanced by the
    square-root method; balanced state ``j`` is attributed to mode ``i`` in proportion to the
    share of ``|T[rows_i, j]|^2`` (``x = T z``), and the mode score is the sum of the Hankel
    singular values attributed to it. The ``n_modes`` best-scoring modes are kept.
    """
    if not (isinstance(n_modes, int) and n_modes >= 0):
        msg = f"n_modes must be an integer >= 0, got {n_modes!r}."
        raise ModelError(msg)
    rigid = modal.rigid_body_modes()
    flexible = np.array([i for i in range(modal.n_modes) if i not in set(rigid.tolist())])
    candidates = flexible[modal.omega[flexible] <= cutoff] if flexible.size else flexible
    if n_modes > candidates.size:
        msg = (
            f"Cannot keep {n_modes} flexible modes: only {candidates.size} lie below the cutoff "
            f"{cutoff!r} rad/s."
        )
        raise ModelError(msg)
    if candidates.size == 0:
        empty = np.zeros(0)
        return ModeSelection(tuple(int(i) for i in rigid), (), empty, empty, empty, empty)
    sub = modal.subset(candidates)
    zeta = _damping_vector(damping, modal)[candidates]
    if np.any(zeta <= 0.0):
        raise ModelError("Balanced mode selection needs positive damping on every flexible mode.")
    plant = modal_state_space(sub, zeta, ActuatorModel(bandwidth=math.inf))
    rows = [plant.output_index(o) for o in outputs]
    # Gramians in scaled coordinates x_s = S x, S = diag(w_i, 1) per mode (eta*w, eta'): in the
    # physical coordinates ||A|| ~ w_max^2 and the Lyapunov solves lose the small Hankel singular
    # values (and even the leading ones to ~1e-3); scaled, ||A_s|| ~ w_max.
    scale = np.repeat(sub.omega, 2)
    scale[1::2] = 1.0
    a = plant.A * scale[:, None] / scale[None, :]
    b = plant.B * scale[:, None]
    c = plant.C[rows] / scale[None, :]
    with warnings.catch_warnings():
        # Lightly damped modes trip scipy's near-singularity warning; the residual is checked.
        warnings.simplefilter("ignore", RuntimeWarning)
        wc = scipy.linalg.solve_continuous_lyapunov(a, -b @ b.T)
    h2_sq = np.einsum("ij,jk,ik->i", c, wc, c)
    if not (np.all(np.isfinite(h2_sq)) and np.all(h2_sq > 0.0)):
        msg = (
            "Gramian computation failed for the balanced mode selection (damping too small?); "
            f"squared H2 norms of the outputs {h2_sq!r}."
        )
        raise ModelError(msg)
    c = c / np.sqrt(h2_sq)[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        wo = scipy.linalg.solve_continuous_lyapunov(a.T, -c.T @ c)
    for gram, rhs, mat in ((wc, b @ b.T, a), (wo, c.T @ c, a.T)):
        residual = np.linalg.norm(mat @ gram + gram @ mat.T + rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not residual <= 1e-6:
            msg = f"Gramian computation is inaccurate (relative residual {residual:.2e})."
            raise ModelError(msg)
    wc = 0.5 * (wc + wc.T)
    wo = 0.5 * (wo + wo.T)
    lc = _psd_factor(wc)
    lo = _psd_factor(wo)
    u, hsv, vt = scipy.linalg.svd(lo.T @ lc)
    keep = hsv > hsv[0] * 1e-14
    # x = T z, (n, r), back in the physical coordinates x = S^-1 x_s.
    t = (lc @ vt.T[:, keep] / np.sqrt(hsv[keep])[None, :]) / scale[:, None]
    wc = wc / (scale[:, None] * scale[None, :])  # physical-coordinate Gramians
    wo = wo * (scale[:, None] * scale[None, :])
    k = candidates.size
    energy = (t**2).reshape(k, 2, -1).sum(axis=1)  # (k modes, r balanced states)
    share = energy / energy.sum(axis=0, keepdims=True)
    score = share @ hsv[keep]
    ctrb = np.array([np.trace(wc[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]) for i in range(k)])
    obsv = np.array([np.trace(wo[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]) for i in range(k)])
    best = np.sort(np.argsort(-score, kind="stable")[:n_modes])
    kept = sorted(rigid.tolist() + candidates[best].tolist())
    return ModeSelection(
        kept=tuple(int(i) for i in kept),
        candidates=tuple(int(i) for i in candidates),
        hankel_singular_values=hsv,
        score=score,
        controllability=ctrb / ctrb.max(),
        observability=obsv / obsv.max(),
    )


def _psd_factor(mat: FloatArray) -> FloatArray:
    """A factor L with ``L L^T = mat`` for a symmetric positive semidefinite matrix."""
    vals, vecs = scipy.linalg.eigh(mat)
    return vecs * np.sqrt(np.clip(vals, 0.0, None))[None, :]


def build_rom(
    modal: ModalData,
    *,
    n_modes: int | None = None,
    cutoff: float = math.inf,
    damping: float | ArrayLike = 0.01,
    actuator: ActuatorModel | None = None,
    kept: tuple[int, ...] | None = None,
) -> Rom:
    """Build a ROM from modal data by the paper's two-step reduction (sec. 2.3.2).

    Parameters
    ----------
    modal : ModalData
        All available modes (e.g. the 50 lowest of an FEA, or the analytical model's).
    n_modes : int, optional
        Flexible modes to keep by balanced selection; all below ``cutoff`` when omitted (then no
        selection is run and ``Rom.selection`` is None).
    cutoff : float
        Modal-truncation frequency [rad/s].
    damping : float or array_like
        Modal damping ratio(s), one per mode of ``modal`` when a sequence.
    actuator : ActuatorModel, optional
        Current-loop dynamics at the input.
    kept : tuple of int, optional
        Use exactly these mode indices (skips the selection; used by ROM families so that all
        members share one mode set).
    """
    zeta_all = _damping_vector(damping, modal)
    selection: ModeSelection | None = None
    if kept is None:
        rigid = modal.rigid_body_modes()
        below = [
            i for i in range(modal.n_modes) if i not in set(rigid.tolist()) and modal.omega[i] <= cutoff
        ]
        if n_modes is None:
            # Everything below the cutoff is kept: no selection (and no Gramians, which do not
            # exist for undamped modes) is needed.
            kept = tuple(sorted(rigid.tolist() + below))
        else:
            selection = select_modes_balanced(modal, n_modes, damping=zeta_all, cutoff=cutoff)
            kept = selection.kept
    bad = [i for i in kept if not 0 <= i < modal.n_modes]
    if bad:
        msg = f"Mode indices {bad!r} do not exist (modal data holds {modal.n_modes} modes)."
        raise ModelError(msg)
    sub = modal.subset(kept)
    zeta = zeta_all[list(sorted(kept))]
    actuator = actuator or ActuatorModel()
    plant = modal_state_space(
        sub, zeta, actuator, metadata={"kept_modes": [int(i) for i in sorted(kept)]}
    )
    return Rom(plant=plant, modal=sub, damping=zeta, actuator=actuator, selection=selection)
