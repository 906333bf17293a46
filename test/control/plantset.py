"""Test helper: a paper-like five-plant set (eq. 46) and the fixed filter of eq. (47).

Five modal velocity plants ``torque -> motor_velocity`` at load positions 180...200 mm: a
rigid-body mode (total inertia 0.06 kg m^2), two arm bending modes whose frequencies fall from
330 to 290 rad/s and from 1300 to 1200 rad/s as the load moves outwards, a motor-arm coupling
mode at 2640 rad/s, a base mode above it, optional further high modes (to reach the paper's
order 25) and a second-order current-loop actuator (omega_a = 2 pi 800 rad/s, zeta 0.7).

The module also holds the independent brute-force reference used by the tests and the benchmark:
a multi-level dense (kp, ki) grid evaluated on a dense frequency grid, with closed-loop poles for
stability. It shares no code with :mod:`flexarm_ros.control.hinf_region`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flexarm_ros.model.plant import Plant

LOAD_POSITIONS = (0.180, 0.185, 0.190, 0.195, 0.200)
TOTAL_INERTIA = 0.06  # kg m^2
ACTUATOR_OMEGA = 2.0 * np.pi * 800.0  # rad/s
ACTUATOR_ZETA = 0.7
NOTCH_OMEGA = 2640.0  # rad/s
NOTCH_ZETA_ZERO = 0.05
NOTCH_ZETA_POLE = 0.5
LOWPASS_OMEGA = 4750.0  # rad/s


def arm_modes(position: float, *, n_extra_modes: int = 0) -> list[tuple[float, float, float]]:
    """Modes ``(omega [rad/s], zeta, alpha)`` at load ``position`` [m]; residue = alpha / J."""
    x = (float(position) - 0.180) / 0.020  # 0 at 180 mm, 1 at 200 mm
    modes = [
        (330.0 - 40.0 * x, 0.015, 0.35 + 0.05 * x),  # first arm bending mode
        (1300.0 - 100.0 * x, 0.010, 0.060 + 0.010 * x),  # second arm bending mode
        (2640.0, 0.012, 0.50),  # motor-arm coupling mode (notched)
        (3600.0, 0.015, 0.05),  # base / support mode above the coupling mode
    ]
    for k in range(n_extra_modes):
        modes.append((6000.0 * 1.55**k, 0.02, 0.04 / (1.0 + k)))
    return modes


def velocity_plant(
    position: float, *, n_extra_modes: int = 0, with_angle: bool = False
) -> Plant:
    """Modal velocity plant ``torque -> motor_velocity`` with actuator, as a :class:`Plant`.

    States: actuator torque and its rate, rigid-body velocity, then (eta_k, eta_k') per mode;
    order ``3 + 2 * (4 + n_extra_modes)``. With ``with_angle`` a motor-angle state (the integral
    of the motor velocity, unobservable from it) and a ``motor_angle`` output are added, as in a
    ROM with several sensors.
    """
    modes = arm_modes(position, n_extra_modes=n_extra_modes)
    n = 3 + 2 * len(modes)
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((1, n))
    wa, za = ACTUATOR_OMEGA, ACTUATOR_ZETA
    # actuator: tau'' = wa^2 (u - tau) - 2 za wa tau'
    a[0, 1] = 1.0
    a[1, 0] = -(wa**2)
    a[1, 1] = -2.0 * za * wa
    b[1, 0] = wa**2
    # rigid body: v' = tau / J
    a[2, 0] = 1.0 / TOTAL_INERTIA
    c[0, 2] = 1.0
    for k, (w, z, alpha) in enumerate(modes):
        i = 3 + 2 * k
        a[i, i + 1] = 1.0
        a[i + 1, i] = -(w**2)
        a[i + 1, i + 1] = -2.0 * z * w
        a[i + 1, 0] = alpha / TOTAL_INERTIA
        c[0, i + 1] = 1.0
    meta = {"load_position": float(position), "name": f"l={1000 * position:.0f}mm"}
    if with_angle:
        a = np.block([[np.zeros((1, 1)), c], [np.zeros((n, 1)), a]])
        b = np.vstack([[[0.0]], b])
        c = np.vstack([np.eye(1, n + 1), np.hstack([[[0.0]], c])])
        return Plant(
            a, b, c, np.zeros((2, 1)),
            input_names=("torque",), output_names=("motor_angle", "motor_velocity"),
            input_units=("N m",), output_units=("rad", "rad/s"), metadata=meta,
        )
    return Plant(
        a,
        b,
        c,
        np.zeros((1, 1)),
        input_names=("torque",),
        output_names=("motor_velocity",),
        input_units=("N m",),
        output_units=("rad/s",),
        metadata=meta,
    )


def plant_set(
    positions: Sequence[float] = LOAD_POSITIONS,
    *,
    n_extra_modes: int = 0,
    with_angle: bool = False,
) -> tuple[Plant, ...]:
    """The five plants of eq. (46) (order 11 by default, 25 with ``n_extra_modes=7``)."""
    return tuple(
        velocity_plant(p, n_extra_modes=n_extra_modes, with_angle=with_angle) for p in positions
    )


def fixed_filter() -> Plant:
    """Notch (omega_n = 2640, zeta 0.05 / 0.5) times Butterworth (omega_f = 4750), eq. (47)."""
    wn, zz, zp, wf = NOTCH_OMEGA, NOTCH_ZETA_ZERO, NOTCH_ZETA_POLE, LOWPASS_OMEGA
    # notch: 1 + ((2 zz - 2 zp) wn s) / (s^2 + 2 zp wn s + wn^2)
    an = np.array([[0.0, 1.0], [-(wn**2), -2.0 * zp * wn]])
    bn = np.array([[0.0], [1.0]])
    cn = np.array([[0.0, 2.0 * (zz - zp) * wn]])
    dn = np.array([[1.0]])
    # low-pass: wf^2 / (s^2 + sqrt(2) wf s + wf^2)
    al = np.array([[0.0, 1.0], [-(wf**2), -np.sqrt(2.0) * wf]])
    bl = np.array([[0.0], [wf**2]])
    cl = np.array([[1.0, 0.0]])
    # series: notch -> low-pass
    a = np.block([[an, np.zeros((2, 2))], [bl @ cn, al]])
    b = np.vstack([bn, bl @ dn])
    c = np.hstack([np.zeros((1, 2)), cl])
    return Plant(a, b, c, np.zeros((1, 1)), input_names=("u",), output_names=("torque",))


def filter_response(omega: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Closed-form F(j omega) of :func:`fixed_filter` (for callable-F tests)."""
    s = 1j * np.asarray(omega, dtype=float)
    wn, zz, zp, wf = NOTCH_OMEGA, NOTCH_ZETA_ZERO, NOTCH_ZETA_POLE, LOWPASS_OMEGA
    notch = (s**2 + 2 * zz * wn * s + wn**2) / (s**2 + 2 * zp * wn * s + wn**2)
    low = wf**2 / (s**2 + np.sqrt(2.0) * wf * s + wf**2)
    return notch * low


def dense_omega(plants: Sequence[Plant]) -> NDArray[np.float64]:
    """Dense reference frequency grid [rad/s]: 1500 log points 1...1e5 plus 300 linear per pole."""
    parts = [np.logspace(0.0, 5.0, 1500)]
    for plant in plants:
        for lam in np.linalg.eigvals(plant.A):
            w = abs(lam)
            if w > 1.0 and abs(lam.imag) > 0.5 * w:
                zeta = max(-lam.real / w, 1e-3)
                parts.append(w * (1.0 + zeta * np.linspace(-6.0, 6.0, 300)))
    grid = np.unique(np.concatenate(parts))
    return grid[grid > 0]


@dataclass(frozen=True)
class BruteForceResult:
    """Best grid point of :func:`brute_force_max_ki` and the worst ||W S||_inf found there."""

    kp: float
    ki: float
    peak: float
    evaluated: int


def closed_loop_stable(plant: Plant, filt: Plant, kp: float, ki: float) -> bool:
    """Closed-loop poles of (kp + ki/s) F P in negative feedback, by explicit interconnection."""
    ap, bp, cp = plant.A, plant.B, plant.C
    af, bf, cf = filt.A, filt.B, filt.C
    npl, nf = ap.shape[0], af.shape[0]
    # states [xp, xf, xi]; e = -cp xp; v = kp e + ki xi; xf' = af xf + bf v; u = cf xf
    n = npl + nf + 1
    a = np.zeros((n, n))
    a[:npl, :npl] = ap
    a[:npl, npl : npl + nf] = bp @ cf
    a[npl : npl + nf, :npl] = -kp * bf @ cp
    a[npl : npl + nf, npl : npl + nf] = af
    a[npl : npl + nf, -1] = ki * bf[:, 0]
    a[-1, :npl] = -cp[0]
    return bool(np.max(np.linalg.eigvals(a).real) < 0.0)


def sensitivity_peaks(
    loop_tilde: NDArray[np.complex128],
    omega: NDArray[np.float64],
    kp: NDArray[np.float64],
    ki: NDArray[np.float64],
) -> NDArray[np.float64]:
    """max over omega of |1 / (1 + (kp + ki/(j omega)) F P)| for arrays of gains (any shape)."""
    kp = np.asarray(kp, dtype=float)
    ki = np.asarray(ki, dtype=float)
    flat_kp, flat_ki = kp.ravel(), ki.ravel()
    out = np.empty(flat_kp.size)
    inv_jw = 1.0 / (1j * omega)
    chunk = max(1, 2_000_000 // omega.size)
    for start in range(0, flat_kp.size, chunk):
        c = flat_kp[start : start + chunk, None] + flat_ki[start : start + chunk, None] * inv_jw
        out[start : start + chunk] = np.max(1.0 / np.abs(1.0 + c * loop_tilde[None, :]), axis=1)
    return out.reshape(kp.shape)


def brute_force_max_ki(
    plants: Sequence[Plant],
    filt: Plant,
    gamma: float,
    kp_bounds: tuple[float, float],
    ki_bounds: tuple[float, float],
    *,
    n_grid: int = 41,
    levels: int = 3,
    keep: int = 3,
) -> BruteForceResult:
    """Largest-ki grid point with max_k ||S_k||_inf < gamma and a stable loop, multi-level grid.

    Level 1 is an ``n_grid x n_grid`` grid over the bounds; each further level re-grids windows of
    +-2 cells around the ``keep`` best points found so far (distinct kp columns). The
    sensitivity is evaluated on :func:`dense_omega`; stability by closed-loop poles of the
    explicit interconnection.
    """
    omega = dense_omega(plants)
    fresp = filt.frequency_response(omega)[0, 0]
    ptilde = [p.frequency_response(omega)[0, 0] * fresp for p in plants]
    evaluated = 0

    def admissible(kp_arr: NDArray[np.float64], ki_arr: NDArray[np.float64]) -> NDArray[np.bool_]:
        nonlocal evaluated
        evaluated += kp_arr.size
        ok = np.ones(kp_arr.shape, dtype=bool)
        # cheap rejection on every 8th frequency first, then the full grid for the survivors
        for stride in (8, 1):
            for pt in ptilde:
                idx = np.flatnonzero(ok)
                if idx.size == 0:
                    return ok
                peak = sensitivity_peaks(
                    pt[::stride], omega[::stride], kp_arr.ravel()[idx], ki_arr.ravel()[idx]
                )
                ok.ravel()[idx[peak >= gamma]] = False
        return ok

    def best_stable(
        kp_arr: NDArray[np.float64], ki_arr: NDArray[np.float64], ok: NDArray[np.bool_]
    ) -> list[tuple[float, float]]:
        idx = np.flatnonzero(ok.ravel())
        order = idx[np.argsort(-ki_arr.ravel()[idx])]
        found = []
        cols: set[float] = set()
        for i in order:
            kpv, kiv = float(kp_arr.ravel()[i]), float(ki_arr.ravel()[i])
            if kpv in cols:
                continue
            if all(closed_loop_stable(p, filt, kpv, kiv) for p in plants):
                found.append((kpv, kiv))
                cols.add(kpv)
                if len(found) >= keep:
                    break
        return found

    kp_axis = np.linspace(*kp_bounds, n_grid)
    ki_axis = np.linspace(*ki_bounds, n_grid)
    dkp, dki = kp_axis[1] - kp_axis[0], ki_axis[1] - ki_axis[0]
    kk, ii = np.meshgrid(kp_axis, ki_axis, indexing="ij")
    candidates = best_stable(kk, ii, admissible(kk, ii))
    for _ in range(levels - 1):
        if not candidates:
            break
        pts_kp, pts_ki = [], []
        for kpv, kiv in candidates:
            a = np.linspace(kpv - 2 * dkp, kpv + 2 * dkp, n_grid)
            b = np.linspace(kiv - 2 * dki, kiv + 2 * dki, n_grid)
            ka, kb = np.meshgrid(a, b, indexing="ij")
            pts_kp.append(ka.ravel())
            pts_ki.append(kb.ravel())
        kk = np.concatenate(pts_kp)
        ii = np.concatenate(pts_ki)
        mask = (kk > 0) & (ii > 0)
        kk, ii = kk[mask], ii[mask]
        new = best_stable(kk, ii, admissible(kk, ii))
        candidates = sorted(set(candidates) | set(new), key=lambda t: -t[1])[:keep]
        dkp, dki = 4 * dkp / (n_grid - 1), 4 * dki / (n_grid - 1)
    if not candidates:
        return BruteForceResult(float("nan"), float("nan"), float("nan"), evaluated)
    kpv, kiv = candidates[0]
    peak = max(
        float(sensitivity_peaks(pt, omega, np.array(kpv), np.array(kiv))) for pt in ptilde
    )
    return BruteForceResult(kpv, kiv, peak, evaluated)
