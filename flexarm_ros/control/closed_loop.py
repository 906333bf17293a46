"""Offline velocity loop: the exact discrete controller around a ZOH-discretised plant.

Sample timing (the ROS lock-step loop, reproduced here sample for sample)::

    k = 0, 1, ..., N-1, t[k] = k T:
      1. the plant publishes y[k] = Cd x[k] + Dd τ[k−1]      (τ[−1] = 0; the input held over
                                                              [(k−1)T, kT), i.e. the output just
                                                              before the new command arrives)
      2. the controller computes u[k] = controller(r[k] − y_m[k])      (y_m: measured output)
      3. the plant applies τ[k] = u[k] + d[k] over [kT, (k+1)T):  x[k+1] = Ad x[k] + Bd τ[k]

``d`` is the additive torque (excitation / input disturbance of Fig. 22 and 24, "adding it to the
controller output", sec. 3.8). It does **not** pass through the controller's clamp (the clamp is
the controller's last element, and its anti-windup sees only the controller's own output); the
drive's own torque limit is separate: ``torque_limit`` saturates the sum ``u + d`` (default none).
The plant is discretised and stepped by :class:`flexarm_ros.sim.DiscretePlant` only.

The same loop, linear (no clamp, no torque limit), is :func:`closed_loop_state_space`; its
eigenvalues are :func:`closed_loop_poles`. Frequency-domain analysis: :func:`sensitivity_functions`
(S, T, PS, CS of Fig. 7 of the paper, continuous or discrete).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.control.velocity_controller import ControllerDesign, VelocityController
from flexarm_ros.errors import ControlError, ModelError
from flexarm_ros.model.plant import Plant
from flexarm_ros.sim.discrete import DiscretePlant

__all__ = [
    "MARGINAL_TOLERANCE",
    "ClosedLoopResponse",
    "ClosedLoopSystem",
    "LoopResponse",
    "closed_loop_poles",
    "closed_loop_state_space",
    "is_stable",
    "sensitivity_functions",
    "simulate_closed_loop",
    "simulate_step_disturbance",
    "simulate_step_reference",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

MEASURED_OUTPUT = "motor_velocity"
INPUT_NAME = "torque"
#: Poles with ``|z| >= 1 - MARGINAL_TOLERANCE`` count as marginal in :func:`is_stable`.
MARGINAL_TOLERANCE = 1e-12


# ----------------------------------------------------------------------------- helpers
def _continuous(plant: Plant | DiscretePlant) -> Plant:
    if isinstance(plant, DiscretePlant):
        return plant.plant
    if isinstance(plant, Plant):
        return plant
    msg = f"Plant must be a Plant or a DiscretePlant, got {type(plant).__name__!r}."
    raise ControlError(msg)


def _indices(plant: Plant, measured_output: str, input_name: str) -> tuple[int, int]:
    try:
        return plant.output_index(measured_output), plant.input_index(input_name)
    except ModelError as err:
        raise ControlError(str(err)) from err


def _discrete(plant: Plant | DiscretePlant, dt: float) -> DiscretePlant:
    """Return the given DiscretePlant (checking its dt) or a new one built from a Plant."""
    if isinstance(plant, DiscretePlant):
        if not math.isclose(plant.dt, dt, rel_tol=1e-12, abs_tol=0.0):
            msg = (
                f"Plant sample time {plant.dt!r} s differs from the controller's dt = {dt!r} s; "
                "discretise the plant at the loop rate."
            )
            raise ControlError(msg)
        return plant
    return DiscretePlant(_continuous(plant), dt)


def _design_of(controller: ControllerDesign | VelocityController) -> ControllerDesign:
    if isinstance(controller, VelocityController):
        return controller.design
    if isinstance(controller, ControllerDesign):
        return controller
    msg = (
        "Controller must be a ControllerDesign or a VelocityController, "
        f"got {type(controller).__name__!r}."
    )
    raise ControlError(msg)


# ------------------------------------------------------------------- simulation
@dataclass(frozen=True)
class ClosedLoopResponse:
    """Time series of a closed-loop run (one row per sample k).

    Attributes
    ----------
    time : ndarray
        t[k] = k T [s], shape (N,).
    reference : ndarray
        Velocity set-point r[k] [rad/s], shape (N,).
    measurement : ndarray
        Measured output y_m[k] as published at step k [rad/s], shape (N,).
    error : ndarray
        r[k] − y_m[k] [rad/s], shape (N,).
    controller_output : ndarray
        Clamped controller command u[k] [N m], shape (N,).
    unsaturated_output : ndarray
        Controller command before its clamp [N m], shape (N,).
    torque : ndarray
        Plant input τ[k] (u + d, drive-limited) applied over [kT, (k+1)T) [N m], shape (N,).
    disturbance : ndarray
        Additive torque d[k] [N m], shape (N,).
    integral_term : ndarray
        Controller integral term after sample k [N m], shape (N,).
    outputs : ndarray
        All plant outputs as published at step k, shape (N, p).
    output_names : tuple of str
        Names of the columns of ``outputs``.
    dt : float
        Sample time T [s].
    """

    time: FloatArray
    reference: FloatArray
    measurement: FloatArray
    error: FloatArray
    controller_output: FloatArray
    unsaturated_output: FloatArray
    torque: FloatArray
    disturbance: FloatArray
    integral_term: FloatArray
    outputs: FloatArray
    output_names: tuple[str, ...]
    dt: float

    def output(self, name: str) -> FloatArray:
        """Column of :attr:`outputs` called ``name``, shape (N,)."""
        try:
            return self.outputs[:, self.output_names.index(name)]
        except ValueError as err:
            msg = f"Response has no output {name!r}; outputs are {self.output_names!r}."
            raise ControlError(msg) from err


def _sequence(values: ArrayLike, n: int | None, what: str) -> FloatArray:
    arr = np.array(values, dtype=float)
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        expected = "(N,)" if n is None else f"({n},)"
        msg = f"The {what} sequence expected shape {expected} but found {np.shape(values)}."
        raise ControlError(msg)
    if not np.all(np.isfinite(arr)):
        msg = f"The {what} sequence contains NaN or infinite samples."
        raise ControlError(msg)
    return arr


def simulate_closed_loop(
    plant: Plant | DiscretePlant,
    controller: ControllerDesign | VelocityController,
    reference: ArrayLike,
    *,
    torque: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
    torque_limit: float | None = None,
) -> ClosedLoopResponse:
    """Simulate the velocity loop sample by sample (the reference implementation).

    Parameters
    ----------
    plant : Plant or DiscretePlant
        Model with input ``input_name`` and output ``measured_output``; a Plant is discretised
        by :class:`DiscretePlant` at the controller's dt, a DiscretePlant must have that dt (its
        matrices are used, its own state is not touched: a fresh copy runs from ``x0``).
        Other inputs of a multi-input plant are held at 0.
    controller : ControllerDesign or VelocityController
        A design (a fresh controller is made) or a controller in its current state (advanced).
    reference : array_like
        Velocity set-point r[k] [rad/s], shape (N,).
    torque : array_like, optional
        Additive torque d[k] at the plant input [N m], shape (N,) or a scalar; zero by default.
    x0 : array_like, optional
        Initial plant state (n,); zero by default.
    measured_output, input_name : str
        Names of the fed-back output and of the torque input.
    torque_limit : float, optional
        Drive saturation |τ| ≤ torque_limit [N m] applied to ``u + d``.

    Returns
    -------
    ClosedLoopResponse
        Time series, see the module docstring for the timing (``y[k]`` uses ``Dd τ[k−1]``).
    """
    design = _design_of(controller)
    ctrl = controller if isinstance(controller, VelocityController) else VelocityController(design)
    cont = _continuous(plant)
    out_idx, in_idx = _indices(cont, measured_output, input_name)
    if isinstance(plant, DiscretePlant):
        _discrete(plant, design.dt)  # checks the sample time; a fresh copy runs below
    sim = DiscretePlant(cont, design.dt, x0)
    ref = _sequence(reference, None, "reference")
    n = ref.shape[0]
    dist = np.zeros(n) if torque is None else _sequence(torque, n, "torque")
    lim = _torque_limit(torque_limit)
    p = cont.n_outputs
    outputs = np.empty((n, p))
    meas, err, u_out, r_out, tau_out, integ = np.empty((6, n))
    u_vec = np.zeros(cont.n_inputs)
    update = ctrl.update
    step = sim.step
    # y[k] = Cd x[k] + Dd tau[k-1] (what DiscretePlant.output(tau[k-1]) returns, without its
    # per-call broadcasting overhead); only the torque column of Dd acts, other inputs are 0.
    cd = sim.Cd
    dd_col = np.array(sim.Dd[:, in_idx])
    has_feedthrough = bool(np.any(dd_col != 0.0))
    dot = np.dot
    ref_l = ref.tolist()
    dist_l = dist.tolist()
    tau_prev = 0.0
    for k in range(n):
        y = dot(cd, sim.state)
        if has_feedthrough:
            y += dd_col * tau_prev
        outputs[k] = y
        ym = float(y[out_idx])
        e = ref_l[k] - ym
        try:
            u = update(e)
        except ControlError as err:
            msg = (
                f"The closed loop diverged: the measured output is not finite at sample {k} "
                f"(t = {k * design.dt!r} s); see closed_loop_poles."
            )
            raise ControlError(msg) from err
        tau = u + dist_l[k]
        if tau > lim:
            tau = lim
        elif tau < -lim:
            tau = -lim
        u_vec[in_idx] = tau
        step(u_vec)  # x[k+1] = Ad x[k] + Bd tau[k]
        meas[k] = ym
        err[k] = e
        u_out[k] = u
        r_out[k] = ctrl.last_unsaturated_output
        tau_out[k] = tau
        integ[k] = ctrl.integral_term
        tau_prev = tau
    return ClosedLoopResponse(
        time=np.arange(n) * design.dt,
        reference=ref,
        measurement=meas,
        error=err,
        controller_output=u_out,
        unsaturated_output=r_out,
        torque=tau_out,
        disturbance=dist,
        integral_term=integ,
        outputs=outputs,
        output_names=cont.output_names,
        dt=design.dt,
    )


def _torque_limit(torque_limit: float | None) -> float:
    if torque_limit is None:
        return math.inf
    if not (_is_number(torque_limit) and math.isfinite(torque_limit) and torque_limit > 0.0):
        msg = f"Drive torque_limit must be a positive finite number in N m, got {torque_limit!r}."
        raise ControlError(msg)
    return float(torque_limit)


def _is_number(value: object) -> bool:
    real = isinstance(value, int | float | np.integer | np.floating)
    return real and not isinstance(value, bool)


def _step_sequence(duration: float, dt: float, step_time: float, amplitude: float) -> FloatArray:
    checks = (("duration", duration), ("step_time", step_time), ("amplitude", amplitude))
    for name, value in checks:
        if not math.isfinite(value):
            msg = f"Step {name} must be finite, got {value!r}."
            raise ControlError(msg)
    if not duration > 0.0 or step_time < 0.0:
        msg = f"Step needs duration > 0 and step_time >= 0, got {duration!r} and {step_time!r} s."
        raise ControlError(msg)
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    return np.where(t >= step_time - 1e-9 * dt, amplitude, 0.0)


def simulate_step_reference(
    plant: Plant | DiscretePlant,
    controller: ControllerDesign | VelocityController,
    *,
    amplitude: float = 1.0,
    duration: float = 0.5,
    step_time: float = 0.0,
    torque: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
    torque_limit: float | None = None,
) -> ClosedLoopResponse:
    """Set-point step of ``amplitude`` [rad/s] at ``step_time`` [s] (Fig. 22 left, Fig. 23).

    ``round(duration/T) + 1`` samples from t = 0 (t = k T ≥ step_time gets the step); the other
    options are those of :func:`simulate_closed_loop`.
    """
    ref = _step_sequence(duration, _design_of(controller).dt, step_time, amplitude)
    return simulate_closed_loop(
        plant,
        controller,
        ref,
        torque=torque,
        x0=x0,
        measured_output=measured_output,
        input_name=input_name,
        torque_limit=torque_limit,
    )


def simulate_step_disturbance(
    plant: Plant | DiscretePlant,
    controller: ControllerDesign | VelocityController,
    *,
    amplitude: float = 1.0,
    duration: float = 0.5,
    step_time: float = 0.0,
    x0: ArrayLike | None = None,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
    torque_limit: float | None = None,
) -> ClosedLoopResponse:
    """Input-disturbance step: additive torque ``amplitude`` [N m] from ``step_time``, r = 0.

    Fig. 22 right and Fig. 24 (torque "added to the controller output", sec. 3.8); the other
    options are those of :func:`simulate_closed_loop`.
    """
    dist = _step_sequence(duration, _design_of(controller).dt, step_time, amplitude)
    return simulate_closed_loop(
        plant,
        controller,
        np.zeros_like(dist),
        torque=dist,
        x0=x0,
        measured_output=measured_output,
        input_name=input_name,
        torque_limit=torque_limit,
    )


# ------------------------------------------------------------ linear loop model
@dataclass(frozen=True)
class ClosedLoopSystem:
    """The linear discrete loop (no clamp) in state space, the timing of the module docstring.

    ``X[k+1] = A X[k] + B [r[k]; d[k]]``, ``[y_m; e; u; τ][k] = C X[k] + D [r[k]; d[k]]`` with
    ``X = [plant x; controller x_c (5, or 4 if ki = 0); τ[k−1] (only if Dd of the measured output
    ≠ 0)]``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Shapes (nx, nx), (nx, 2), (4, nx), (4, 2).
    dt : float
        Sample time [s].
    n_plant_states : int
        Plant states in X (after removing hidden modes when built with ``minimal=True``).
    input_names, output_names : tuple of str
        ``("reference", "disturbance")`` and ``("measurement", "error", "controller_output",
        "torque")``.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    dt: float
    n_plant_states: int
    input_names: tuple[str, ...] = ("reference", "disturbance")
    output_names: tuple[str, ...] = ("measurement", "error", "controller_output", "torque")

    def poles(self) -> ComplexArray:
        """Eigenvalues of A, by decreasing modulus."""
        eig = np.linalg.eigvals(self.A)
        return eig[np.argsort(-np.abs(eig), kind="stable")]


def _siso_discrete(
    plant: Plant | DiscretePlant,
    dt: float,
    measured_output: str,
    input_name: str,
    *,
    minimal: bool,
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    cont = _continuous(plant)
    out_idx, in_idx = _indices(cont, measured_output, input_name)
    dp = _discrete(plant, dt)
    ad = dp.Ad
    bd = dp.Bd[:, [in_idx]]
    cd = dp.Cd[[out_idx], :]
    dd = float(dp.Dd[out_idx, in_idx])
    if minimal:
        import control  # python-control: Kalman decomposition by slycot tb01pd

        sys = control.ss(ad, bd, cd, [[dd]], dt).minreal()
        ad, bd, cd = (np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C))
    return ad, bd, cd, dd


def closed_loop_state_space(
    plant: Plant | DiscretePlant,
    design: ControllerDesign,
    *,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
    minimal: bool = False,
) -> ClosedLoopSystem:
    """Build the discrete loop (plant ZOH ⊗ discrete controller) as one state-space system.

    Parameters
    ----------
    plant : Plant or DiscretePlant
        As for :func:`simulate_closed_loop` (only the SISO path input → measured output is used).
    design : ControllerDesign
        The controller, linear part (clamp and drive limit ignored).
    minimal : bool
        Remove the plant's hidden modes first (unobservable from the measured output or
        uncontrollable from the torque, e.g. the angle integrator of a velocity loop) by the
        Kalman decomposition of python-control/slycot (``minreal``).

    Returns
    -------
    ClosedLoopSystem
        Equations (with ``e = r − Cd x − Dd τ⁻``, ``u = Cc xc + Dc e``, ``τ = u + d``)::

            x⁺  = Ad x + Bd τ,   xc⁺ = Ac xc + Bc e,   τ⁻⁺ = τ.
    """
    design = _design_of(design)
    ad, bd, cd, dd = _siso_discrete(
        plant, design.dt, measured_output, input_name, minimal=minimal
    )
    ac, bc, cc, dc = design.discrete_state_space()
    n, nc = ad.shape[0], ac.shape[0]
    delay = dd != 0.0
    nx = n + nc + (1 if delay else 0)
    # Signals as rows over [X; r; d]: e, u, tau.
    e_row = np.zeros(nx + 2)
    e_row[:n] = -cd[0]
    e_row[nx] = 1.0
    if delay:
        e_row[n + nc] = -dd
    u_row = dc[0, 0] * e_row
    u_row[n : n + nc] += cc[0]
    tau_row = u_row.copy()
    tau_row[nx + 1] += 1.0
    ym_row = -e_row
    ym_row[nx] = 0.0
    big = np.zeros((nx, nx + 2))
    big[:n, :n] = ad
    big[:n] += bd[:, :1] * tau_row
    big[n : n + nc, n : n + nc] = ac
    big[n : n + nc] += bc[:, :1] * e_row
    if delay:
        big[n + nc] = tau_row
    out = np.vstack([ym_row, e_row, u_row, tau_row])
    return ClosedLoopSystem(
        A=big[:, :nx],
        B=big[:, nx:],
        C=out[:, :nx],
        D=out[:, nx:],
        dt=design.dt,
        n_plant_states=n,
    )


def closed_loop_poles(
    plant: Plant | DiscretePlant,
    design: ControllerDesign,
    *,
    include_hidden: bool = False,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
) -> ComplexArray:
    """Poles of the discrete loop (z-plane), by decreasing modulus.

    By default the plant's hidden modes (see :func:`closed_loop_state_space`, ``minimal``) are
    left out: the feedback cannot move them, and a velocity loop always keeps the angle
    integrator at z = 1. ``include_hidden=True`` returns every eigenvalue of the full loop.
    """
    return closed_loop_state_space(
        plant,
        design,
        measured_output=measured_output,
        input_name=input_name,
        minimal=not include_hidden,
    ).poles()


def is_stable(
    plant: Plant | DiscretePlant,
    design: ControllerDesign,
    *,
    margin: float = 0.0,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
) -> bool:
    """Return True if every loop pole (hidden modes excluded) has ``|z| < 1 − margin − 1e-12``.

    The fixed 1e-12 (:data:`MARGINAL_TOLERANCE`, a time constant of 1e12 samples) keeps a
    rigid-body pole that rounding places a hair inside the unit circle counted as marginal.
    """
    if not (math.isfinite(margin) and 0.0 <= margin < 1.0):
        msg = f"Stability margin must lie in [0, 1), got {margin!r}."
        raise ControlError(msg)
    poles = closed_loop_poles(
        plant, design, measured_output=measured_output, input_name=input_name
    )
    return bool(poles.size == 0 or np.max(np.abs(poles)) < 1.0 - margin - MARGINAL_TOLERANCE)


# ------------------------------------------------------------------ frequency domain
@dataclass(frozen=True)
class LoopResponse:
    """Open loop and the four closed-loop sensitivity functions (Fig. 7), each shape (k,).

    ``L = C P``, ``S = 1/(1+L)``, ``T = L/(1+L)``, ``PS = P/(1+L)`` (input disturbance → output),
    ``CS = C/(1+L)`` (reference → controller output).
    """

    omega: FloatArray
    plant: ComplexArray
    controller: ComplexArray
    loop: ComplexArray
    S: ComplexArray
    T: ComplexArray
    PS: ComplexArray
    CS: ComplexArray
    discrete: bool


def sensitivity_functions(
    plant: Plant | DiscretePlant,
    design: ControllerDesign,
    omega: ArrayLike,
    *,
    discrete: bool = True,
    measured_output: str = MEASURED_OUTPUT,
    input_name: str = INPUT_NAME,
) -> LoopResponse:
    """Frequency responses of the loop (eqs. 48–49).

    Parameters
    ----------
    plant : Plant or DiscretePlant
        The plant.
    design : ControllerDesign
        The controller.
    omega : array_like
        Angular frequencies [rad/s], shape (k,).
    discrete : bool
        Discrete loop at ``z = e^{jωT}`` (plant ZOH with the lock-step output timing, so
        ``P(z) = Cd (zI − Ad)⁻¹ Bd + Dd z⁻¹``; controller ``C(e^{jωT})``), or the continuous
        design loop ``C(jω) P(jω)``.
    """
    design = _design_of(design)
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if w.ndim != 1 or not np.all(np.isfinite(w)):
        msg = f"Frequencies omega must be a finite 1-D array in rad/s, got shape {w.shape}."
        raise ControlError(msg)
    cont = _continuous(plant)
    out_idx, in_idx = _indices(cont, measured_output, input_name)
    if discrete:
        dp = _discrete(plant, design.dt)
        dd = dp.Dd[out_idx, in_idx]
        pr = dp.frequency_response(w)[out_idx, in_idx]
        if dd != 0.0:
            pr = pr - dd + dd * np.exp(-1j * w * design.dt)
    else:
        pr = cont.frequency_response(w)[out_idx, in_idx]
    cr = design.frequency_response(w, discrete=discrete)
    loop = cr * pr
    sens = 1.0 / (1.0 + loop)
    return LoopResponse(
        omega=w,
        plant=pr,
        controller=cr,
        loop=loop,
        S=sens,
        T=loop * sens,
        PS=pr * sens,
        CS=cr * sens,
        discrete=discrete,
    )
