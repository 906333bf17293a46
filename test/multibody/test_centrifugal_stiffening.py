"""Geometric nonlinearity: the first bending mode of the spinning arm (centrifugal stiffening).

The multibody plant is spun up to a steady 50 rad/s (free spin afterwards, no torque), a short
torque pulse excites the arm, and the first-mode frequency is fitted to the motor velocity. The
reference is an independent rotating-frame linearisation on the same Hermite mesh as the FE model
of :mod:`flexarm_ros.model.beam`: ``(K + K_G(Omega) - Omega^2 M_ww) phi = omega^2 M phi`` with the
geometric stiffness of the centrifugal tension
``T(x) = Omega^2 (rho S (L^2 - x^2)/2 + m_p r_p [x < r_p])``, ``K_G = int T N'^T N' dx``, and the
spin softening ``-Omega^2 M_ww`` on the deflection DOFs (the centrifugal force's component normal
to the arm; the rigid hub rotation is unaffected).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.optimize

from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.beam import assemble_beam, beam_modal_data, hermite_shape_functions
from flexarm_ros.multibody import BenchArmParameters, MultibodyPlant, StageParameters

DT = 2e-4
ELEMENTS = 4


def _rotating_frame_first_mode(params: ArmParameters, omega: float) -> float:
    model = assemble_beam(params)
    n, length = params.elements, params.arm_length / params.elements
    geometric = np.zeros_like(model.stiffness)
    gx, gw = np.polynomial.legendre.leggauss(5)

    def tension(x: float) -> float:
        inner = params.payload_mass * params.payload_position if x < params.payload_position else 0
        return omega**2 * (params.mass_per_length * (params.arm_length**2 - x**2) / 2 + inner)

    for e in range(n):
        dofs = [None, None] if e == 0 else [1 + 2 * (e - 1), 2 + 2 * (e - 1)]
        dofs += [1 + 2 * e, 2 + 2 * e]
        x0 = e * length
        cuts = [0.0, length]
        if x0 < params.payload_position < x0 + length:  # T jumps at the payload
            cuts = [0.0, params.payload_position - x0, length]
        ke = np.zeros((4, 4))
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            s = s0 + (s1 - s0) * (gx + 1) / 2
            w = gw * (s1 - s0) / 2 * np.array([tension(x0 + v) for v in s])
            d = hermite_shape_functions(s, length, derivative=1)
            ke += (d.T * w) @ d
        for i, gi in enumerate(dofs):
            for k, gk in enumerate(dofs):
                if gi is not None and gk is not None:
                    geometric[gi, gk] += ke[i, k]
    deflection = np.ones(model.n_dof)
    deflection[0] = 0.0  # hub angle
    softening = omega**2 * model.mass * np.outer(deflection, deflection)
    lam = scipy.linalg.eigh(model.stiffness + geometric - softening, model.mass, eigvals_only=True)
    return float(np.sqrt(lam[lam > 1.0][0]))


def _fit_first_mode(signal: np.ndarray, lo: float, hi: float) -> float:
    """Frequency [rad/s] of the dominant damped sinusoid in [lo, hi] (plus the 2nd mode)."""
    t = np.arange(signal.size) * DT
    windowed = (signal - signal.mean()) * np.hanning(signal.size)
    spec = np.abs(np.fft.rfft(windowed, 16 * signal.size))
    w = 2 * np.pi * np.fft.rfftfreq(16 * signal.size, DT)
    w1 = w[np.argmax(spec * ((w > lo) & (w < hi)))]
    w2 = w[np.argmax(spec * ((w > 4 * lo) & (w < 12 * hi)))]

    def residual(p: np.ndarray) -> np.ndarray:
        c, a, b, s, om, c2, d2, s2, om2 = p
        model = c + np.exp(-s * t) * (a * np.cos(om * t) + b * np.sin(om * t))
        model += np.exp(-s2 * t) * (c2 * np.cos(om2 * t) + d2 * np.sin(om2 * t))
        return model - signal

    start = [signal.mean(), signal.std(), 0.0, 1.0, w1, 0.1 * signal.std(), 0.0, 30.0, w2]
    fit = scipy.optimize.least_squares(residual, start, x_scale="jac")
    assert np.sqrt(np.mean(fit.fun**2)) < 1e-2 * signal.std()  # the two-mode model explains it
    return float(fit.x[4])


def test_first_mode_shift_at_50_rad_s_matches_rotating_frame_linearisation() -> None:
    stage = StageParameters(rotor_inertia=0.0, coupling_stiffness=math.inf, elements=ELEMENTS,
                            stiffness_damping=2.8e-5)
    plant = MultibodyPlant(BenchArmParameters(stage=stage))
    inertia = (stage.hub_inertia + stage.mass_per_length * stage.arm_length**3 / 3
               + stage.payload_mass * stage.payload_position**2)
    spin_up = 500  # 0.1 s, smooth sin^2 torque to 50 rad/s
    t = (np.arange(spin_up) + 0.5) * DT
    peak = 2 * inertia * 50.0 / (spin_up * DT)
    commands = np.concatenate([peak * np.sin(np.pi * t / (spin_up * DT)) ** 2,
                               np.full(5, 1.0), np.zeros(770)])
    readings = plant.simulate(commands)
    assert plant.status()["state"] == "running"
    velocity = readings[spin_up + 25:, 1]
    omega = float(velocity.mean())
    assert abs(omega - 50.0) < 0.5

    names = ("hub_inertia", "arm_length", "mass_per_length", "flexural_rigidity", "payload_mass",
             "payload_position", "payload_inertia", "sensor_position", "elements",
             "rotor_inertia", "coupling_stiffness")
    params = ArmParameters(**{n: getattr(stage, n) for n in names})
    at_rest = float(beam_modal_data(assemble_beam(params)).omega[1])
    spinning = _fit_first_mode(velocity, 0.5 * at_rest, 1.5 * at_rest)
    estimate = _rotating_frame_first_mode(params, omega)
    measured_shift, estimated_shift = spinning - at_rest, estimate - at_rest
    assert 0.03 * at_rest < estimated_shift < 0.08 * at_rest  # ~5 % stiffening at 50 rad/s
    assert abs(measured_shift - estimated_shift) <= 0.01 * abs(estimated_shift), (
        spinning, estimate, at_rest)
