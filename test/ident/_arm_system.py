"""Test systems shared by the identification tests: a flexible-arm-like velocity plant at 5 kHz.

Imported by the test modules of this folder (``from _arm_system import ...``).

The plant is a modal state space whose truth is known exactly: a 2nd-order actuator (current loop)
driving a rigid-body mode (one integrator for the velocity) and lightly damped flexible modes,
with the outputs ``motor_velocity`` (collocated) and ``arm_acceleration``. With 11 modes it has
2 + 1 + 22 = 25 states, like the paper's eq. (46) plants.
"""

from __future__ import annotations

import functools

import numpy as np

from flexarm_ros.model.plant import Plant
from flexarm_ros.sim.discrete import DiscretePlant

SAMPLE_RATE = 5000.0
DT = 1.0 / SAMPLE_RATE
MODE_HZ = np.array([40.0, 150.0, 320.0, 520.0, 760.0, 1000.0, 1250.0, 1500.0, 1750.0, 2000.0,
                    2250.0])
MODE_ZETA = np.array([0.03, 0.02, 0.015, 0.01, 0.012, 0.02, 0.015, 0.025, 0.01, 0.02, 0.015])
MODE_GAIN = np.array([0.6, 0.3, 0.2, 0.12, 0.08, 0.06, 0.05, 0.04, 0.03, 0.025, 0.02])
HUB_INERTIA = 0.065  # kg m^2 (total, rigid body)
ARM_LEVER = 0.19  # m
ACTUATOR_HZ = 1200.0
ACTUATOR_ZETA = 0.7


def arm_plant(n_modes: int = 11) -> Plant:
    """Torque -> (motor_velocity [rad/s], arm_acceleration [m/s^2]); 3 + 2 n_modes states."""
    wa = 2 * np.pi * ACTUATOR_HZ
    w = 2 * np.pi * MODE_HZ[:n_modes]
    z = MODE_ZETA[:n_modes]
    phi_a = np.sqrt(MODE_GAIN[:n_modes] / HUB_INERTIA)  # actuator mode shapes
    phi_s = ARM_LEVER * phi_a * (-1.0) ** np.arange(1, n_modes + 1) * 0.8  # sensor mode shapes
    n = 3 + 2 * n_modes
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    # actuator: tau'' = wa^2 (tau_cmd - tau) - 2 za wa tau'
    a[0, 1] = 1.0
    a[1, 0] = -wa**2
    a[1, 1] = -2 * ACTUATOR_ZETA * wa
    b[1, 0] = wa**2
    # rigid body: theta_dot' = tau / J
    a[2, 0] = 1.0 / HUB_INERTIA
    c = np.zeros((2, n))
    c[0, 2] = 1.0
    c[1, 0] = ARM_LEVER / HUB_INERTIA
    for i in range(n_modes):
        q, qd = 3 + 2 * i, 4 + 2 * i
        a[q, qd] = 1.0
        a[qd, q] = -w[i] ** 2
        a[qd, qd] = -2 * z[i] * w[i]
        a[qd, 0] = phi_a[i]
        c[0, qd] = phi_a[i]
        c[1, q] = -phi_s[i] * w[i] ** 2
        c[1, qd] = -phi_s[i] * 2 * z[i] * w[i]
        c[1, 0] += phi_s[i] * phi_a[i]
    return Plant(
        a, b, c, np.zeros((2, 1)),
        input_names=("torque",), output_names=("motor_velocity", "arm_acceleration"),
        input_units=("N m",), output_units=("rad/s", "m/s^2"),
    )


def true_poles(n_modes: int = 11) -> np.ndarray:
    """Exact continuous-time poles of :func:`arm_plant` [rad/s]."""
    wa = 2 * np.pi * ACTUATOR_HZ
    w = 2 * np.pi * MODE_HZ[:n_modes]
    z = MODE_ZETA[:n_modes]
    pa = wa * (-ACTUATOR_ZETA + 1j * np.sqrt(1 - ACTUATOR_ZETA**2))
    pm = w * (-z + 1j * np.sqrt(1 - z**2))
    return np.concatenate(([0.0, pa, np.conj(pa)], pm, np.conj(pm)))


def discrete_response(dplant: DiscretePlant, omega: np.ndarray) -> np.ndarray:
    """``Cd (e^{jwT} I - Ad)^-1 Bd + Dd`` for input 0, shape (p, L)."""
    return dplant.frequency_response(omega)[:, 0, :]


def simulate_dt(ad, bd, cd, dd, u: np.ndarray) -> np.ndarray:
    """Discrete simulation ``x+ = A x + B u``, ``y = C x + D u`` from rest.

    ``u`` has shape (K, m) or (K, m, R) for R independent runs at once; returns (K, p[, R]).
    """
    batched = u.ndim == 3
    uu = u if batched else u[:, :, None]
    steps, _, runs = uu.shape
    x = np.zeros((ad.shape[0], runs))
    y = np.empty((steps, cd.shape[0], runs))
    for k in range(steps):
        y[k] = cd @ x + dd @ uu[k]
        x = ad @ x + bd @ uu[k]
    return y if batched else y[:, :, 0]


def pi_loop(dplant: DiscretePlant, kp: float, ki: float, output: int = 0):
    """Discrete closed loop: u = r + PI(-(y_out + n)); inputs [r, n], outputs [u, y_0.., y_meas].

    PI: u_c[k] = kp e[k] + ki xi[k], xi[k+1] = xi[k] + T e[k], e = -(y + n). The plant has no
    feedthrough, so the loop is causal. Returns (A, B, C, D) of the loop.
    """
    ad, bd, cd = dplant.Ad, dplant.Bd, dplant.Cd
    n, p = ad.shape[0], cd.shape[0]
    t = dplant.dt
    cy = cd[output : output + 1]  # (1, n)
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = ad - kp * bd @ cy
    a[:n, n:] = ki * bd
    a[n:, :n] = -t * cy
    a[n, n] = 1.0
    b = np.zeros((n + 1, 2))
    b[:n, 0:1] = bd
    b[:n, 1:2] = -kp * bd
    b[n, 1] = -t
    c = np.zeros((2 + p, n + 1))
    d = np.zeros((2 + p, 2))
    c[0, :n] = -kp * cy[0]
    c[0, n] = ki
    d[0] = [1.0, -kp]
    c[1 : 1 + p, :n] = cd
    c[1 + p, :n] = cy[0]
    d[1 + p, 1] = 1.0
    return a, b, c, d


@functools.lru_cache(maxsize=4)
def discrete_arm(n_modes: int = 11) -> DiscretePlant:
    """:func:`arm_plant` discretised with ZOH at 5 kHz (cached)."""
    return DiscretePlant(arm_plant(n_modes), DT)


__all__ = [
    "DT",
    "MODE_HZ",
    "MODE_ZETA",
    "SAMPLE_RATE",
    "arm_plant",
    "discrete_arm",
    "discrete_response",
    "pi_loop",
    "simulate_dt",
    "true_poles",
]
