"""Independent verification of a PI controller against H-infinity constraints (eq. 34, 48, 49).

At a chosen ``(kp, ki)`` every plant's weighted closed-loop norms ``||W S_*||_inf`` are computed
without any part of the region code or its frequency grid:

* for state-space plants with state-space ``F`` and ``W`` and the continuous integrator, the loop
  is assembled with python-control (``series`` / ``feedback``), its closed-loop poles are checked
  and the norm is found by the Hamiltonian-eigenvalue iteration of Bruinsma and Steinbuch [2]
  (:func:`hinf_norm`), cross-checked by a dense sweep;
* otherwise (callable ``F``/``W``, discrete integrator, FRF data) by a dense sweep: a log grid
  plus clusters around the lightly damped closed-loop (or open-loop) poles, and a bounded scalar
  maximisation around every local maximum above half the global one (models only; FRF data are
  used on their own lines). Stability of FRF loops by the Nyquist criterion with indentation.

With ``robust=True`` and FRF confidence radii the norms are the exact worst cases over the discs
``|P - P_hat| <= r`` (the image of a disc under the Moebius maps ``S, T, PS, CS`` of ``P``).

References
----------
.. [1] M. Goubej et al., Appl. Sci. 11 (2021) 3689, eqs. (34), (48), (49).
.. [2] N. A. Bruinsma, M. Steinbuch, "A fast algorithm to compute the H-infinity norm of a
   transfer function matrix", Systems & Control Letters 14 (1990) 287-293.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import control
import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.control.hinf_region import Constraint, FrfPlant, Optimum, RegionProblem
from flexarm_ros.errors import ControlError
from flexarm_ros.model.plant import Plant

__all__ = [
    "MarginCheck",
    "NormCheck",
    "StabilityCheck",
    "VerificationReport",
    "hinf_norm",
    "verify_controller",
    "verify_optimum",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Method = Literal["auto", "sweep"]


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


# --------------------------------------------------------------------------------------------
# Hamiltonian H-infinity norm (Bruinsma-Steinbuch)
# --------------------------------------------------------------------------------------------


def _sigma_max(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, w: float) -> float:
    n = a.shape[0]
    g = c @ np.linalg.solve(1j * w * np.eye(n) - a, b) + d
    return float(np.linalg.svd(g, compute_uv=False)[0])


def hinf_norm(
    a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike, *, rtol: float = 1e-9
) -> tuple[float, float]:
    """H-infinity norm of a stable continuous-time system by the Bruinsma-Steinbuch iteration.

    Parameters
    ----------
    a, b, c, d : array_like
        State-space matrices (n, n), (n, m), (p, n), (p, m); ``a`` must be Hurwitz.
    rtol : float
        Relative accuracy of the norm.

    Returns
    -------
    norm : float
        ``sup_omega sigma_max(G(j omega))`` (lower bound within ``rtol``).
    frequency : float
        Frequency of the peak [rad/s] (``inf`` if attained at infinity by ``d``).

    Raises
    ------
    ControlError
        If ``a`` is not Hurwitz.

    Notes
    -----
    ``gamma`` is a singular value of ``G(j omega)`` iff ``j omega`` is an eigenvalue of

    .. math::

        H(\\gamma) = \\begin{bmatrix} A + B R^{-1} D^T C & B R^{-1} B^T \\\\
                     -C^T (I + D R^{-1} D^T) C & -(A + B R^{-1} D^T C)^T \\end{bmatrix},
        \\quad R = \\gamma^2 I - D^T D.

    The iteration raises the lower bound to the largest ``sigma_max`` at the midpoints of the
    imaginary-axis eigenvalues of ``H((1 + 2 rtol) gamma_lb)`` until there are none [2].
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    d = np.asarray(d, dtype=float)
    n = a.shape[0]
    poles = np.linalg.eigvals(a) if n else np.zeros(0)
    if n and np.max(poles.real) >= 0:
        msg = (
            "hinf_norm needs a stable system; the largest pole real part is "
            f"{np.max(poles.real)!r}."
        )
        raise ControlError(msg)
    sd = float(np.linalg.svd(d, compute_uv=False)[0]) if d.size else 0.0
    if n == 0:
        return sd, math.inf
    # initial lower bound: D, DC gain and the most lightly damped pole's frequency
    cands = [0.0]
    mags = np.abs(poles)
    ratio = np.where(mags > 0, np.abs(poles.imag) / np.maximum(mags, 1e-300), 0.0)
    cands.append(float(mags[int(np.argmax(ratio))]) if np.any(ratio > 0) else float(np.min(mags)))
    gamma_lb, freq = sd, math.inf
    for w in cands:
        s = _sigma_max(a, b, c, d, w)
        if s > gamma_lb:
            gamma_lb, freq = s, w
    eye_p = np.eye(d.shape[0])
    for _ in range(200):
        gamma = (1.0 + 2.0 * rtol) * gamma_lb
        r = gamma**2 * np.eye(d.shape[1]) - d.T @ d
        r_inv = np.linalg.inv(r)
        a11 = a + b @ r_inv @ d.T @ c
        h = np.block(
            [[a11, b @ r_inv @ b.T], [-c.T @ (eye_p + d @ r_inv @ d.T) @ c, -a11.T]]
        )
        eig = np.linalg.eigvals(h)
        scale = np.maximum(np.abs(eig), 1.0)
        on_axis = np.abs(eig.real) <= 1e-7 * scale
        w_axis = np.sort(np.unique(np.round(np.abs(eig[on_axis].imag), 12)))
        if w_axis.size == 0:
            return gamma_lb, freq
        if w_axis.size == 1:
            mids = w_axis
        else:
            mids = 0.5 * (w_axis[:-1] + w_axis[1:])
        improved = False
        for w in mids:
            s = _sigma_max(a, b, c, d, float(w))
            if s > gamma_lb * (1.0 + rtol):
                gamma_lb, freq, improved = s, float(w), True
            elif s > gamma_lb:
                gamma_lb, freq = s, float(w)
        if not improved:
            return gamma_lb, freq
    return gamma_lb, freq


# --------------------------------------------------------------------------------------------
# Report objects
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NormCheck:
    """``||W S_*||_inf`` of one plant and constraint at the verified point.

    Attributes
    ----------
    plant, constraint : str
        Labels.
    kind : str
        ``'S'``, ``'T'``, ``'PS'`` or ``'CS'``.
    gamma : float
        Bound of the constraint.
    norm : float
        Verified norm (Hamiltonian when available, else the refined sweep).
    frequency : float
        Frequency of the peak [rad/s].
    ratio : float
        ``norm / gamma``.
    satisfied : bool
        ``norm <= gamma (1 + rtol)``.
    method : str
        ``'hamiltonian'`` or ``'sweep'``.
    sweep_norm : float
        Norm of the refined dense sweep.
    hamiltonian_norm : float or None
        Norm of the Hamiltonian iteration (state-space loops only).
    """

    plant: str
    constraint: str
    kind: str
    gamma: float
    norm: float
    frequency: float
    ratio: float
    satisfied: bool
    method: str
    sweep_norm: float
    hamiltonian_norm: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "plant": self.plant,
            "constraint": self.constraint,
            "kind": self.kind,
            "gamma": self.gamma,
            "norm": _finite_or_none(self.norm),
            "frequency": _finite_or_none(self.frequency),
            "ratio": _finite_or_none(self.ratio),
            "satisfied": self.satisfied,
            "method": self.method,
            "sweep_norm": _finite_or_none(self.sweep_norm),
            "hamiltonian_norm": (
                None if self.hamiltonian_norm is None else _finite_or_none(self.hamiltonian_norm)
            ),
        }


@dataclass(frozen=True)
class StabilityCheck:
    """Internal stability of one plant's loop.

    Attributes
    ----------
    plant : str
        Label.
    stable : bool
        True if the closed loop is internally stable.
    method : str
        ``'poles'`` or ``'nyquist'``.
    max_real_part : float
        Largest closed-loop pole real part [1/s] (NaN for the Nyquist test).
    poles : tuple of complex
        Closed-loop poles [rad/s] (empty for the Nyquist test).
    unstable_count : int
        Number of closed-loop poles in the right half plane (Nyquist count or pole count).
    """

    plant: str
    stable: bool
    method: str
    max_real_part: float
    poles: tuple[complex, ...]
    unstable_count: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (poles as ``[re, im]`` pairs)."""
        return {
            "plant": self.plant,
            "stable": self.stable,
            "method": self.method,
            "max_real_part": _finite_or_none(self.max_real_part),
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "unstable_count": self.unstable_count,
        }


@dataclass(frozen=True)
class MarginCheck:
    """Classical margins of one plant's loop (eq. 49), from the sweep.

    Attributes
    ----------
    plant : str
        Label.
    gain_margin : float
        Upward gain margin (factor; ``inf`` if the Nyquist curve never crosses (-1, 0)).
    phase_margin_deg : float
        Smallest angular distance of ``arg L`` from -180 deg over the gain crossovers [deg]
        (``inf`` if there is none).
    stability_margin : float
        ``s_m = min |1 + L| = 1 / Ms`` (eq. 49).
    """

    plant: str
    gain_margin: float
    phase_margin_deg: float
    stability_margin: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "plant": self.plant,
            "gain_margin": _finite_or_none(self.gain_margin),
            "phase_margin_deg": _finite_or_none(self.phase_margin_deg),
            "stability_margin": self.stability_margin,
        }


@dataclass(frozen=True)
class VerificationReport:
    """Verification of one controller against a plant set and constraints.

    Attributes
    ----------
    kp, ki : float
        Verified gains.
    feasible : bool
        Every loop stable and every constraint satisfied.
    norms : tuple of NormCheck
        One per plant and constraint.
    stability : tuple of StabilityCheck
        One per plant.
    margins : tuple of MarginCheck
        One per plant.
    binding_plant, binding_constraint : str
        Pair with the largest ``norm / gamma``.
    binding_frequency : float
        Its peak frequency [rad/s].
    max_ratio : float
        Largest ``norm / gamma``.
    """

    kp: float
    ki: float
    feasible: bool
    norms: tuple[NormCheck, ...]
    stability: tuple[StabilityCheck, ...]
    margins: tuple[MarginCheck, ...]
    binding_plant: str
    binding_constraint: str
    binding_frequency: float
    max_ratio: float

    def norm(self, plant: str, constraint: str) -> NormCheck:
        """The :class:`NormCheck` of a plant/constraint pair."""
        for item in self.norms:
            if item.plant == plant and item.constraint == constraint:
                return item
        msg = f"No norm check for plant {plant!r} and constraint {constraint!r}."
        raise ControlError(msg)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "kp": self.kp,
            "ki": self.ki,
            "feasible": self.feasible,
            "norms": [n.to_dict() for n in self.norms],
            "stability": [s.to_dict() for s in self.stability],
            "margins": [m.to_dict() for m in self.margins],
            "binding_plant": self.binding_plant,
            "binding_constraint": self.binding_constraint,
            "binding_frequency": _finite_or_none(self.binding_frequency),
            "max_ratio": _finite_or_none(self.max_ratio),
        }


# --------------------------------------------------------------------------------------------
# Responses
# --------------------------------------------------------------------------------------------


def _response(source: Plant | Callable | ArrayLike | None, omega: FloatArray) -> ComplexArray:
    if source is None:
        return np.ones(omega.size, dtype=complex)
    if isinstance(source, Plant):
        return source.frequency_response(omega)[0, 0]
    if callable(source):
        values = np.asarray(source(omega), dtype=complex)
        return np.broadcast_to(values, omega.shape).astype(complex)
    return np.asarray(source, dtype=complex).reshape(-1)


def _worst_abs(
    kind: str,
    c_resp: ComplexArray,
    p: ComplexArray,
    radius: FloatArray,
) -> FloatArray:
    """``max |S_*|`` over ``|P - p| <= radius`` at each frequency (radius 0: nominal)."""
    c0 = 1.0 + c_resp * p
    rho = np.abs(c_resp) * radius
    m0 = np.abs(c0)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = m0**2 - rho**2
        bad = den <= 0
        s_max = 1.0 / (m0 - rho)
        if kind == "S":
            out = s_max
        elif kind == "CS":
            out = np.abs(c_resp) * s_max
        else:
            centre = 1.0 - np.conj(c0) / den
            t_max = np.abs(centre) + rho / den
            out = t_max if kind == "T" else t_max / np.abs(c_resp)
    out = np.where(bad, np.inf, out)
    return np.where(np.isfinite(out), out, np.inf)


@dataclass
class _Loop:
    """Everything needed to evaluate one plant's loop at arbitrary frequencies."""

    name: str
    plant: Plant | FrfPlant
    kp: float
    ki: float
    fixed: Plant | Callable | ArrayLike | None
    integrator: Callable | None
    robust: bool

    @property
    def is_model(self) -> bool:
        return isinstance(self.plant, Plant)

    def parts(self, omega: FloatArray) -> tuple[ComplexArray, ComplexArray, FloatArray]:
        """``(C, P, radius)`` at ``omega`` (FRF plants: ``omega`` must be the data grid)."""
        if isinstance(self.plant, FrfPlant):
            p = self.plant.response
            radius = self.plant.radius if (self.robust and self.plant.radius is not None) else None
        else:
            p = self.plant.frequency_response(omega)[0, 0]
            radius = None
        if self.integrator is None:
            integ = 1.0 / (1j * omega)
        else:
            integ = _response(self.integrator, omega)
        c_resp = (self.kp + self.ki * integ) * _response(self.fixed, omega)
        return c_resp, p, np.zeros(omega.size) if radius is None else radius


def _visible(plant: Plant) -> control.StateSpace:
    """Minimal realisation of the plant (hidden modes such as an unobservable motor angle
    cannot be moved by feedback and are not part of S, T, PS, CS)."""
    full = control.ss(plant.A, plant.B, plant.C, plant.D)
    reduced = control.minreal(full, verbose=False)
    if reduced.nstates == full.nstates:
        return full
    probe = np.abs(np.linalg.eigvals(plant.A))
    probe = np.concatenate([probe[probe > 0] * 1.02, [1e-2, 1.0, 1e3]])
    a = plant.frequency_response(probe)[0, 0]
    b = np.asarray(reduced(1j * probe)).reshape(-1)
    if np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300)) > 1e-6:
        return full
    return reduced


def _state_space_loop(
    plant: Plant, fixed: Plant | None, kp: float, ki: float
) -> tuple[control.StateSpace, control.StateSpace, control.StateSpace]:
    """python-control models ``P`` (minimal), ``C`` and ``L = C P``."""
    p_ss = _visible(plant)
    if ki == 0.0:  # plain P control: no integrator state
        pi_ss = control.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[kp]])
    else:
        pi_ss = control.ss([[0.0]], [[1.0]], [[ki]], [[kp]])
    c_ss = pi_ss if fixed is None else control.series(
        pi_ss, control.ss(fixed.A, fixed.B, fixed.C, fixed.D)
    )
    return p_ss, c_ss, control.series(c_ss, p_ss)


def _closed_loop(kind: str, p_ss: Any, c_ss: Any, l_ss: Any) -> Any:
    one = control.ss([], [], [], [[1.0]])
    if kind == "S":
        return control.feedback(one, l_ss)
    if kind == "T":
        return control.feedback(l_ss, one)
    if kind == "PS":
        return control.feedback(p_ss, c_ss)
    return control.feedback(c_ss, p_ss)


def _sweep_grid(poles: ComplexArray, points_per_decade: int) -> FloatArray:
    mags = np.abs(poles)
    nonzero = mags[mags > 1e-9]
    lo = float(np.min(nonzero)) / 1000.0 if nonzero.size else 1e-3
    hi = float(np.max(nonzero)) * 100.0 if nonzero.size else 1e5
    n = int(math.ceil(points_per_decade * math.log10(hi / lo)))
    parts = [np.geomspace(lo, hi, n)]
    for lam in poles:
        w = abs(lam)
        if w > 1e-9 and abs(lam.imag) > 0.5 * w:
            z = max(-lam.real / w, 1e-5)
            parts.append(w * (1.0 + z * np.linspace(-5.0, 5.0, 51)))
            parts.append(np.array([abs(lam.imag)]))
    grid = np.unique(np.concatenate(parts))
    return grid[(grid > 0) & np.isfinite(grid)]


def _refined_peak(
    fun: Callable[[FloatArray], FloatArray], omega: FloatArray, values: FloatArray, refine: bool
) -> tuple[float, float]:
    i_max = int(np.argmax(values))
    best, best_w = float(values[i_max]), float(omega[i_max])
    if not refine or not math.isfinite(best):
        return best, best_w
    left = np.concatenate([[-np.inf], values[:-1]])
    right = np.concatenate([values[1:], [-np.inf]])
    peaks = np.flatnonzero((values >= left) & (values >= right) & (values >= 0.5 * best))
    peaks = peaks[np.argsort(-values[peaks])][:12]
    for i in peaks:
        a = omega[max(i - 1, 0)]
        b = omega[min(i + 1, omega.size - 1)]
        if b <= a:
            continue
        res = scipy.optimize.minimize_scalar(
            lambda w: -float(fun(np.array([w]))[0]),
            bounds=(a, b),
            method="bounded",
            options={"xatol": 1e-12 * b},
        )
        if -res.fun > best:
            best, best_w = float(-res.fun), float(res.x)
    return best, best_w


def _nyquist_unstable(
    loop_values: ComplexArray, n_integrators: int, n_unstable: int, discrete: bool
) -> tuple[int, bool]:
    """Closed-loop RHP pole count from ``L`` on a grid from ~0 to infinity (or pi/T)."""
    one = 1.0 + loop_values
    phase = np.unwrap(np.angle(one))
    base = -n_integrators * math.pi / 2
    start = base + round((phase[0] - base) / math.pi) * math.pi
    if discrete:
        end = round(phase[-1] / math.pi) * math.pi
        reliable = True
    else:
        end = round(phase[-1] / (2 * math.pi)) * 2 * math.pi
        reliable = bool(abs(loop_values[-1]) < 1.0)
    z = n_unstable - (end - start) / math.pi + n_integrators / 2
    return int(round(z)), reliable


def _margins(name: str, omega: FloatArray, loop: ComplexArray) -> MarginCheck:
    gm = math.inf
    im = loop.imag
    for i in np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0):
        t = im[i] / (im[i] - im[i + 1])
        x = loop[i].real + t * (loop[i + 1].real - loop[i].real)
        if -1.0 < x < 0.0:
            gm = min(gm, -1.0 / x)
    pm = math.inf
    mag = np.abs(loop)
    for i in np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) < 0):
        t = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        ph = np.angle(loop[i]) + t * np.angle(loop[i + 1] / loop[i])
        # angular distance of arg L from -180 deg, in [0, 180]
        margin = abs(math.degrees((ph % (2 * math.pi)) - math.pi))
        pm = min(pm, margin)
    return MarginCheck(name, float(gm), float(pm), float(np.min(np.abs(1.0 + loop))))


def verify_controller(
    plants: Sequence[Plant | FrfPlant],
    constraints: Sequence[Constraint],
    kp: float,
    ki: float,
    *,
    fixed: Plant | Callable | ArrayLike | None = None,
    integrator_response: Callable | None = None,
    plant_names: Sequence[str] = (),
    robust: bool = False,
    method: Method = "auto",
    points_per_decade: int = 400,
    rtol: float = 1e-6,
    output_name: str = "motor_velocity",
    input_name: str = "torque",
) -> VerificationReport:
    """Verify ``C = (kp + ki I) F`` for every plant and constraint, independently of the region.

    Parameters
    ----------
    plants : sequence of Plant or FrfPlant
        Plant set; multi-signal plants are reduced to ``input_name -> output_name``.
    constraints : sequence of Constraint
        Constraints ``||W S_*||_inf < gamma`` (eq. 34).
    kp, ki : float
        PI gains (eq. 33).
    fixed : Plant or callable or array_like or None
        Fixed controller part F (eq. 47).
    integrator_response : callable, optional
        Replacement of ``1/(j omega)`` (discrete integrator).
    plant_names : sequence of str, optional
        Labels; default ``FrfPlant.name`` / ``metadata['name']`` / ``plant<k>``.
    robust : bool
        Worst case over the FRF confidence discs.
    method : {'auto', 'sweep'}
        ``'auto'`` uses the Hamiltonian iteration wherever a state-space loop exists.
    points_per_decade : int
        Density of the sweep's log grid.
    rtol : float
        Tolerance of ``satisfied``.
    output_name, input_name : str
        Signals of multi-signal plants.

    Returns
    -------
    VerificationReport
    """
    if method not in ("auto", "sweep"):
        msg = f"method must be 'auto' or 'sweep', found {method!r}."
        raise ControlError(msg)
    if not plants or not constraints:
        msg = "verify_controller needs at least one plant and one constraint."
        raise ControlError(msg)
    kp, ki = float(kp), float(ki)
    if not (math.isfinite(kp) and math.isfinite(ki)):
        msg = f"kp and ki must be finite, found {kp!r} and {ki!r}."
        raise ControlError(msg)
    names = list(plant_names)
    norms: list[NormCheck] = []
    stability: list[StabilityCheck] = []
    margins: list[MarginCheck] = []
    for k, plant in enumerate(plants):
        if isinstance(plant, Plant) and (plant.n_inputs != 1 or plant.n_outputs != 1):
            plant = plant.select(outputs=[output_name], inputs=[input_name])
        if names:
            name = names[k]
        elif isinstance(plant, FrfPlant) and plant.name:
            name = plant.name
        elif isinstance(plant, Plant) and plant.metadata.get("name"):
            name = str(plant.metadata["name"])
        else:
            name = f"plant{k}"
        loop = _Loop(name, plant, kp, ki, fixed, integrator_response, robust)
        state_space = (
            isinstance(plant, Plant)
            and (fixed is None or isinstance(fixed, Plant))
            and integrator_response is None
        )
        if state_space:
            assert isinstance(plant, Plant)
            p_ss, c_ss, l_ss = _state_space_loop(plant, fixed, kp, ki)  # type: ignore[arg-type]
            s_ss = _closed_loop("S", p_ss, c_ss, l_ss)
            poles = np.asarray(s_ss.poles(), dtype=complex)
            max_re = float(np.max(poles.real))
            stable = max_re < 0
            stability.append(
                StabilityCheck(
                    name, stable, "poles", max_re, tuple(complex(p) for p in poles),
                    int(np.sum(poles.real >= 0)),
                )
            )
            omega = _sweep_grid(poles, points_per_decade)
        elif isinstance(plant, Plant):
            poles = np.asarray(_visible(plant).poles(), dtype=complex)
            omega = _sweep_grid(poles, points_per_decade)
            ext = np.concatenate([np.geomspace(omega[0] * 1e-3, omega[0], 60)[:-1], omega])
            c_resp, p_resp, _ = loop.parts(ext)
            scale = max(1.0, float(np.max(np.abs(poles))))
            n_int = int(np.sum(np.abs(poles) < 1e-9 * scale)) + (1 if ki != 0 else 0)
            n_unst = int(np.sum(poles.real > 1e-9 * scale))
            if isinstance(fixed, Plant):
                n_unst += int(np.sum(np.linalg.eigvals(fixed.A).real > 0))
            count, reliable = _nyquist_unstable(c_resp * p_resp, n_int, n_unst, False)
            stable = count == 0 and reliable
            stability.append(StabilityCheck(name, stable, "nyquist", math.nan, (), count))
        else:
            omega = plant.omega
            c_resp, p_resp, _ = loop.parts(omega)
            n_int = plant.integrators + (1 if ki != 0 else 0)
            count, reliable = _nyquist_unstable(
                c_resp * p_resp, n_int, plant.unstable_poles, plant.sample_time is not None
            )
            stable = count == 0 and reliable
            stability.append(StabilityCheck(name, stable, "nyquist", math.nan, (), count))
        c_resp, p_resp, radius = loop.parts(omega)
        margins.append(_margins(name, omega, c_resp * p_resp))
        for con in constraints:

            def fun(w: FloatArray, con: Constraint = con, loop: _Loop = loop) -> FloatArray:
                cr, pr, rr = loop.parts(w)
                return np.abs(con.weight_response(w)) * _worst_abs(con.kind, cr, pr, rr)

            values = np.abs(con.weight_response(omega)) * _worst_abs(
                con.kind, c_resp, p_resp, radius
            )
            if not stable:
                values = np.full(omega.size, np.inf)
            sweep_norm, sweep_w = _refined_peak(fun, omega, values, loop.is_model and stable)
            ham = None
            norm, freq, used = sweep_norm, sweep_w, "sweep"
            weight_ok = con.weight is None or isinstance(con.weight, Plant)
            if state_space and stable and method == "auto" and weight_ok:
                sys = _closed_loop(con.kind, p_ss, c_ss, l_ss)
                if isinstance(con.weight, Plant):
                    w = con.weight
                    sys = control.series(sys, control.ss(w.A, w.B, w.C, w.D))
                try:
                    ham, ham_w = hinf_norm(sys.A, sys.B, sys.C, sys.D)
                except ControlError:
                    ham = None
                if ham is not None:
                    used = "hamiltonian"
                    if ham >= sweep_norm:
                        norm, freq = ham, ham_w
            ratio = norm / con.gamma
            norms.append(
                NormCheck(
                    plant=name,
                    constraint=con.name,
                    kind=con.kind,
                    gamma=con.gamma,
                    norm=float(norm),
                    frequency=float(freq),
                    ratio=float(ratio),
                    satisfied=bool(stable and norm <= con.gamma * (1.0 + rtol)),
                    method=used,
                    sweep_norm=float(sweep_norm),
                    hamiltonian_norm=None if ham is None else float(ham),
                )
            )
    worst = max(norms, key=lambda n: n.ratio)
    feasible = all(s.stable for s in stability) and all(n.satisfied for n in norms)
    return VerificationReport(
        kp=kp,
        ki=ki,
        feasible=feasible,
        norms=tuple(norms),
        stability=tuple(stability),
        margins=tuple(margins),
        binding_plant=worst.plant,
        binding_constraint=worst.constraint,
        binding_frequency=worst.frequency,
        max_ratio=worst.ratio,
    )


def verify_optimum(
    problem: RegionProblem,
    optimum: Optimum,
    *,
    method: Method = "auto",
    points_per_decade: int = 400,
    rtol: float = 1e-6,
) -> VerificationReport:
    """:func:`verify_controller` at an :class:`Optimum` of a :class:`RegionProblem`."""
    return verify_controller(
        problem.plants,
        problem.constraints,
        optimum.kp,
        optimum.ki,
        fixed=problem.fixed,
        integrator_response=problem.integrator_response,
        plant_names=problem.plant_names,
        robust=problem.robust,
        method=method,
        points_per_decade=points_per_decade,
        rtol=rtol,
        output_name=problem.output_name,
        input_name=problem.input_name,
    )
