"""Parametric fit of a rational continuous- or discrete-time model to FRF data.

Implements sec. 2.4.3 of [1]: the rational model (29), in s or in z, is fitted to the FRF by

1. iterated weighted linear least squares, eq. (32) — the Sanathanan-Koerner (SK) iteration —
   carried out in a pole-residue basis with pole relocation (relaxed vector fitting [2], [3]):
   the denominator is represented by the rational function ``sigma(x) = d + sum_n c_n/(x - a_n)``
   on the current poles, the linearised problem ``sigma P ≈ N`` is solved, and the zeros of
   ``sigma`` become the next poles. This basis is well conditioned at any order (monomials are
   not: condition numbers ~1e32 at order 9), and the frequency is scaled by the highest fitted
   frequency in the s-domain;
2. Levenberg-Marquardt refinement (:func:`scipy.optimize.least_squares`) of the weighted cost
   (31) on a modal parameterisation — pole pairs ``(Re a, Im a)``, real poles and residues — with
   the analytic Jacobian, which also gives the parameter covariance and so the uncertainty of
   natural frequencies and damping ratios.

Weights are ``1/sigma_P`` from the FRF variance (28), making the cost a maximum-likelihood
criterion, or relative ``1/|P|`` for noiseless data. Known integrator (rigid-body) poles at
``s = 0`` (``z = 1``) are imposed as fixed basis functions ``1/s^k`` (``1/(z-1)^k``). Several
outputs share one set of poles (one input). The result is a :class:`RationalFit` with the state
space (:class:`~flexarm_ros.model.plant.Plant`, continuous time; a z-domain fit is converted by the
exact inverse of the ZOH) and :class:`ModalParameters`.

References
----------
.. [1] J. Goubej et al., Appl. Sci. 11 (2021) 3689, sec. 2.4.3, eqs. (29)-(32).
.. [2] B. Gustavsen, A. Semlyen, "Rational approximation of frequency domain responses by vector
   fitting", IEEE Trans. Power Delivery 14 (1999) 1052-1061.
.. [3] B. Gustavsen, "Improving the pole relocating properties of vector fitting", IEEE Trans.
   Power Delivery 21 (2006) 1587-1592.
.. [4] R. Pintelon, J. Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed.,
   Wiley-IEEE Press, 2012, ch. 9 (SK iterations, ML estimation, uncertainty).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import IdentificationError
from flexarm_ros.ident.frf import FrfEstimate
from flexarm_ros.io.frf_file import FrfData
from flexarm_ros.model.plant import Plant, evaluate_state_space

__all__ = [
    "DiscreteStateSpace",
    "ModalParameters",
    "OrderScanEntry",
    "RationalFit",
    "fit_frf",
    "fit_rational",
    "scan_orders",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Domain = Literal["s", "z"]
Weighting = Literal["auto", "variance", "relative", "uniform"]

_REAL_TOL = 1e-9  # |Im a| / |a| below which a relocated pole counts as real


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class ModalParameters:
    """Modal parameters of the fitted model, one entry per complex pole pair (sorted by frequency).

    Attributes
    ----------
    natural_frequency : ndarray
        ``omega_n = |s_i|`` [rad/s], shape (k,), from the continuous-time pole ``s_i`` (for a
        z-domain fit ``s_i = ln(z_i) / T``).
    damping : ndarray
        ``zeta = -Re(s_i) / |s_i|``, shape (k,).
    natural_frequency_std, damping_std : ndarray
        One-sigma uncertainties from the Levenberg-Marquardt Jacobian, shape (k,) (NaN without
        refinement).
    residues : ndarray
        Residue of the continuous-time model at ``s_i`` (Im > 0) per output, shape (p, k).
    residue_std : ndarray
        ``sqrt(var Re r + var Im r)``, shape (p, k) (NaN where unavailable, e.g. z-domain fits).
    numerator : ndarray
        ``(b1, b0)`` per output and mode, shape (p, k, 2): the mode contributes
        ``(b1 s + b0) / (s^2 + 2 zeta omega_n s + omega_n^2)``. For a mechanical mode seen in a
        velocity output ``b1`` is the modal gain (product of actuator and sensor mode shapes)
        and ``b0 ≈ 0``; in a displacement output ``b0`` is.
    peak_gain : ndarray
        Magnitude of the mode's contribution at ``j omega_n``, shape (p, k).
    real_poles : ndarray
        Real continuous-time poles other than the imposed integrators [rad/s].
    """

    natural_frequency: FloatArray
    damping: FloatArray
    natural_frequency_std: FloatArray
    damping_std: FloatArray
    residues: ComplexArray
    residue_std: FloatArray
    numerator: FloatArray
    peak_gain: FloatArray
    real_poles: FloatArray


@dataclass(frozen=True, eq=False)
class DiscreteStateSpace:
    """A discrete-time state space ``x[k+1] = A x[k] + B u[k]``, ``y = C x + D u``.

    ``dt`` is the sample time [s].
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    dt: float

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """``C (e^{jwT} I - A)^-1 B + D`` for input 0, shape (p, L)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        return evaluate_state_space(self.A, self.B, self.C, self.D, np.exp(1j * w * self.dt))[
            :, 0, :
        ]


@dataclass(frozen=True, eq=False)
class RationalFit:
    """A rational model fitted to FRF data, eqs. (29)-(32) of [1].

    Attributes
    ----------
    domain : {'s', 'z'}
        Continuous (``x = j omega``) or discrete (``x = e^{j omega T}``) model.
    sample_rate : float or None
        Sample rate [Hz] of a z-domain model.
    order : int
        Number of poles (states), integrators included.
    integrators : int
        Imposed poles at ``s = 0`` (``z = 1``).
    poles : ndarray
        All poles in the model's domain (s: rad/s, z: dimensionless), shape (order,).
    free_poles : ndarray
        The fitted poles (complex pairs as both members, real poles), shape (order - integrators,).
    residues : ndarray
        Residues at ``free_poles`` per output, shape (p, order - integrators).
    integrator_residues : ndarray
        Coefficients of ``1/x^k`` (s) or ``1/(z-1)^k`` (z), k = 1..integrators, shape (p, k).
    feedthrough : ndarray
        Direct term per output, shape (p,).
    plant : Plant or None
        Continuous-time state space (a z-domain fit via the exact inverse ZOH; None when the
        model has a pole on the negative real axis of z, which has no continuous equivalent).
    discrete : DiscreteStateSpace or None
        The state space of a z-domain fit.
    modes : ModalParameters
        Natural frequencies, damping ratios, modal gains and their uncertainties.
    omega : ndarray
        Frequencies of the data [rad/s], shape (L,).
    residuals : ndarray
        Weighted residuals ``(P_model - P_data) / sigma`` (or the relative/uniform weighting),
        shape (p, L); NaN at lines that were not fitted.
    cost : float
        The cost (31) ``1/2 sum |r_l / w_l|^2`` at the solution.
    reduced_chi2 : float
        ``sum |r_l / w_l|^2 / (n_lines - n_parameters / 2)`` = ``4 cost / (2 n_lines -
        n_parameters)`` over the fitted complex lines: about 1 when the model explains the data
        to the noise level and the weights are ``1/sigma_P`` (somewhat above 1 when sigma_P is
        itself estimated from few periods: ``E[1/s^2] = (M-1)/(M-2) / sigma^2``).
    n_parameters : int
        Number of real parameters of the model.
    weighting : str
        Weighting used ('variance', 'relative' or 'uniform').
    iterations : int
        SK / vector-fitting iterations done.
    refined : bool
        Whether the Levenberg-Marquardt refinement was accepted.
    covariance : ndarray or None
        Covariance of the LM parameters (scaled units), or None.
    input_name : str
        Name of the input.
    output_names : tuple of str
        Names of the outputs.
    """

    domain: str
    sample_rate: float | None
    order: int
    integrators: int
    poles: ComplexArray
    free_poles: ComplexArray
    residues: ComplexArray
    integrator_residues: FloatArray
    feedthrough: FloatArray
    plant: Plant | None
    discrete: DiscreteStateSpace | None
    modes: ModalParameters
    omega: FloatArray
    residuals: ComplexArray
    cost: float
    reduced_chi2: float
    n_parameters: int
    weighting: str
    iterations: int
    refined: bool
    covariance: FloatArray | None
    input_name: str
    output_names: tuple[str, ...]

    @property
    def continuous_poles(self) -> ComplexArray:
        """The poles as continuous-time values [rad/s] (``ln(z)/T`` for a z-domain fit)."""
        if self.domain == "s":
            return self.poles.copy()
        assert self.sample_rate is not None
        with np.errstate(divide="ignore"):
            return np.log(self.poles.astype(complex)) * self.sample_rate

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """The model at ``x = j omega`` (s) or ``e^{j omega T}`` (z), shape (p, L)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        x = 1j * w if self.domain == "s" else np.exp(1j * w / self.sample_rate)
        out = np.zeros((self.residues.shape[0], w.size), dtype=complex)
        for a, r in zip(self.free_poles, self.residues.T, strict=True):
            out += r[:, None] / (x[None, :] - a)
        base = x if self.domain == "s" else x - 1.0
        for k in range(self.integrators):
            out += self.integrator_residues[:, k : k + 1] / base[None, :] ** (k + 1)
        return out + self.feedthrough[:, None]


@dataclass(frozen=True, eq=False)
class OrderScanEntry:
    """One model order tried by :func:`scan_orders`."""

    order: int
    cost: float
    reduced_chi2: float
    max_abs_residual: float
    n_parameters: int
    stable: bool
    fit: RationalFit


# --------------------------------------------------------------------------- model container
@dataclass
class _Model:
    """Pole-residue model in scaled variables: pairs (Im > 0), real poles, residues."""

    pairs: ComplexArray  # (nc,)
    reals: FloatArray  # (nr,)
    res_pairs: ComplexArray  # (p, nc)
    res_reals: FloatArray  # (p, nr)
    res_int: FloatArray  # (p, k)
    direct: FloatArray  # (p,)

    def evaluate(self, x: ComplexArray, base: ComplexArray) -> ComplexArray:
        g = 1.0 / (x[:, None] - self.pairs[None, :])
        h = 1.0 / (x[:, None] - np.conj(self.pairs)[None, :])
        out = self.res_pairs @ g.T + np.conj(self.res_pairs) @ h.T
        if self.reals.size:
            out = out + self.res_reals @ (1.0 / (x[:, None] - self.reals[None, :])).T
        for k in range(self.res_int.shape[1]):
            out = out + self.res_int[:, k : k + 1] / base[None, :] ** (k + 1)
        return out + self.direct[:, None]

    def n_parameters(self, feedthrough: bool) -> int:
        p = self.res_pairs.shape[0]
        nc, nr, k = self.pairs.size, self.reals.size, self.res_int.shape[1]
        return 2 * nc + nr + p * (2 * nc + nr + k + (1 if feedthrough else 0))


def _split_poles(poles: ComplexArray) -> tuple[ComplexArray, FloatArray]:
    """Pairs (one member, Im > 0) and real poles of a conjugation-closed set."""
    poles = np.asarray(poles, dtype=complex)
    is_real = np.abs(poles.imag) <= _REAL_TOL * np.maximum(np.abs(poles), 1e-300)
    reals = np.sort(poles[is_real].real)
    pairs = poles[~is_real & (poles.imag > 0)]
    pairs = pairs[np.argsort(pairs.imag)]
    # A relocation that returns a complex pole without its conjugate partner would be a bug
    # of eig; real arithmetic guarantees pairs, so the counts must match.
    if 2 * pairs.size + reals.size != poles.size:
        msg = "Relocated poles are not closed under conjugation; the fit is ill-posed."
        raise IdentificationError(msg)
    return pairs, reals


def _stabilise(pairs: ComplexArray, reals: FloatArray, domain: Domain) -> tuple[
    ComplexArray, FloatArray
]:
    if domain == "s":
        pairs = -np.abs(pairs.real) + 1j * pairs.imag
        reals = -np.abs(reals)
    else:
        mag = np.abs(pairs)
        pairs = np.where(mag > 1.0, 1.0 / np.conj(pairs), pairs)
        reals = np.where(np.abs(reals) > 1.0, 1.0 / reals, reals)
    return pairs, reals


def _pole_basis(x: ComplexArray, pairs: ComplexArray, reals: FloatArray) -> ComplexArray:
    """Basis with real coefficients: per pair ``g + h`` and ``j (g - h)``, per real pole ``g``."""
    g = 1.0 / (x[:, None] - pairs[None, :])
    h = 1.0 / (x[:, None] - np.conj(pairs)[None, :])
    cols = np.empty((x.size, 2 * pairs.size + reals.size), dtype=complex)
    cols[:, 0 : 2 * pairs.size : 2] = g + h
    cols[:, 1 : 2 * pairs.size : 2] = 1j * (g - h)
    if reals.size:
        cols[:, 2 * pairs.size :] = 1.0 / (x[:, None] - reals[None, :])
    return cols


def _fixed_basis(base: ComplexArray, integrators: int, feedthrough: bool) -> ComplexArray:
    cols = [1.0 / base ** (k + 1) for k in range(integrators)]
    if feedthrough:
        cols.append(np.ones_like(base))
    return np.stack(cols, axis=1) if cols else np.zeros((base.size, 0), dtype=complex)


def _ri(mat: ComplexArray) -> FloatArray:
    """Stack real and imaginary parts of rows: (L, n) complex -> (2L, n) real."""
    return np.concatenate([mat.real, mat.imag], axis=0)


def _lstsq(a: FloatArray, b: FloatArray) -> FloatArray:
    """Least squares with column equilibration."""
    norms = np.linalg.norm(a, axis=0)
    norms[norms == 0] = 1.0
    sol = scipy.linalg.lstsq(a / norms, b, lapack_driver="gelsy")[0]
    return (sol.T / norms).T


def _identify_residues(
    x: ComplexArray, base: ComplexArray, f: ComplexArray, w: FloatArray,
    pairs: ComplexArray, reals: FloatArray, integrators: int, feedthrough: bool,
) -> _Model:
    """Linear LS for residues, integrator coefficients and direct terms with fixed poles."""
    phi = np.hstack([_pole_basis(x, pairs, reals), _fixed_basis(base, integrators, feedthrough)])
    p = f.shape[0]
    nc, nr = pairs.size, reals.size
    res_pairs = np.zeros((p, nc), dtype=complex)
    res_reals = np.zeros((p, nr))
    res_int = np.zeros((p, integrators))
    direct = np.zeros(p)
    for i in range(p):
        coef = _lstsq(_ri(w[i][:, None] * phi), _ri((w[i] * f[i])[:, None])[:, 0])
        res_pairs[i] = coef[0 : 2 * nc : 2] + 1j * coef[1 : 2 * nc : 2]
        res_reals[i] = coef[2 * nc : 2 * nc + nr]
        res_int[i] = coef[2 * nc + nr : 2 * nc + nr + integrators]
        if feedthrough:
            direct[i] = coef[-1]
    return _Model(pairs, reals, res_pairs, res_reals, res_int, direct)


def _relocate(
    x: ComplexArray, base: ComplexArray, f: ComplexArray, w: FloatArray,
    pairs: ComplexArray, reals: FloatArray, integrators: int, feedthrough: bool,
) -> tuple[ComplexArray, FloatArray]:
    """One relaxed vector-fitting (SK) step: solve ``sigma P ≈ N`` and return zeros of sigma.

    Implements the linearised subproblem (32) of [1] in the pole-residue basis [2], [3]; the
    local unknowns (residues of N per output) are eliminated by a QR factorisation per output.
    """
    phi = _pole_basis(x, pairs, reals)  # (L, n)
    n = phi.shape[1]
    local = np.hstack([phi, _fixed_basis(base, integrators, feedthrough)])
    n_loc = local.shape[1]
    p = f.shape[0]
    blocks = []
    for i in range(p):
        wf = w[i] * f[i]
        a = _ri(np.hstack([w[i][:, None] * local, -wf[:, None] * phi, -wf[:, None]]))
        norms = np.linalg.norm(a, axis=0)
        norms[norms == 0] = 1.0
        r = scipy.linalg.qr(a / norms, mode="r")[0]
        blocks.append(r[n_loc : n_loc + n + 1, n_loc:] * norms[n_loc:])
    reduced = np.vstack(blocks)  # rows acting on [c_sigma (n), d_sigma]
    scale = math.sqrt(float(np.sum(np.abs(w * f) ** 2))) / x.size
    # Relaxation: Re sum_l sigma(x_l) = L, so that sigma = 0 is excluded [3].
    constraint = np.concatenate([np.sum(phi, axis=0).real, [float(x.size)]]) * scale
    lhs = np.vstack([reduced, constraint[None, :]])
    rhs = np.zeros(lhs.shape[0])
    rhs[-1] = x.size * scale
    sol = _lstsq(lhs, rhs)
    c_sigma, d_sigma = sol[:n], sol[n]
    if abs(d_sigma) < 1e-8:
        # Non-relaxed fallback with d = 1.
        d_sigma = 1.0
        c_sigma = _lstsq(reduced[:, :n], -reduced[:, n])
    # Zeros of sigma: eig(Lambda - b c^T / d) in the real block form.
    nc = pairs.size
    lam = np.zeros((n, n))
    bvec = np.zeros(n)
    for j, a in enumerate(pairs):
        k = 2 * j
        lam[k : k + 2, k : k + 2] = [[a.real, a.imag], [-a.imag, a.real]]
        bvec[k] = 2.0
    for j, a in enumerate(reals):
        lam[2 * nc + j, 2 * nc + j] = a
        bvec[2 * nc + j] = 1.0
    zeros = scipy.linalg.eigvals(lam - np.outer(bvec, c_sigma) / d_sigma)
    return _split_poles(zeros)


def _initial_poles(
    omega: FloatArray, n_free: int, domain: Domain, scale: float, dt: float
) -> tuple[ComplexArray, FloatArray]:
    """Lightly damped starting pairs at quantiles of the data frequencies (Gustavsen's rule)."""
    nc, nr = n_free // 2, n_free % 2
    beta = np.quantile(omega, (np.arange(nc) + 0.5) / max(nc, 1)) if nc else np.zeros(0)
    s_pairs = (-0.01 + 1j) * beta
    s_reals = -np.full(nr, float(np.mean(omega)))
    if domain == "s":
        return s_pairs / scale, s_reals / scale
    return np.exp(s_pairs * dt), np.exp(s_reals * dt)


def _weights(
    frf: ComplexArray, variance: FloatArray | None, valid: NDArray[np.bool_], weighting: str
) -> tuple[FloatArray, str]:
    if weighting == "auto":
        ok = variance is not None and bool(np.all(np.isfinite(variance[valid]))) \
            and bool(np.all(variance[valid] > 0))
        weighting = "variance" if ok else "relative"
    w = np.zeros(frf.shape)
    if weighting == "variance":
        if variance is None:
            msg = "weighting='variance' needs the FRF variance."
            raise IdentificationError(msg)
        v = variance[valid]
        if not (np.all(np.isfinite(v)) and np.all(v > 0)):
            msg = "weighting='variance' needs a positive finite variance at every fitted line."
            raise IdentificationError(msg)
        w[valid] = 1.0 / np.sqrt(v)
    elif weighting == "relative":
        mag = np.abs(frf[valid])
        if np.any(mag == 0):
            msg = "weighting='relative' needs a non-zero FRF at every fitted line."
            raise IdentificationError(msg)
        w[valid] = 1.0 / mag
    elif weighting == "uniform":
        w[valid] = 1.0
    else:
        msg = (
            "weighting must be 'auto', 'variance', 'relative' or 'uniform', "
            f"got {weighting!r}."
        )
        raise IdentificationError(msg)
    return w, weighting


# --------------------------------------------------------------------------- LM refinement
def _pack(model: _Model, feedthrough: bool) -> FloatArray:
    parts = [model.pairs.real, model.pairs.imag, model.reals,
             model.res_pairs.real.ravel(), model.res_pairs.imag.ravel(),
             model.res_reals.ravel(), model.res_int.ravel()]
    if feedthrough:
        parts.append(model.direct)
    return np.concatenate(parts)


def _unpack(theta: FloatArray, template: _Model, feedthrough: bool) -> _Model:
    p = template.res_pairs.shape[0]
    nc, nr, k = template.pairs.size, template.reals.size, template.res_int.shape[1]
    i = 0

    def take(count: int) -> FloatArray:
        nonlocal i
        out = theta[i : i + count]
        i += count
        return out

    pairs = take(nc) + 1j * take(nc)
    reals = take(nr).copy()
    res_pairs = (take(p * nc) + 1j * take(p * nc)).reshape(p, nc)
    res_reals = take(p * nr).reshape(p, nr)
    res_int = take(p * k).reshape(p, k)
    direct = take(p).copy() if feedthrough else np.zeros(p)
    return _Model(pairs, reals, res_pairs, res_reals, res_int, direct)


def _jacobian(
    model: _Model, x: ComplexArray, base: ComplexArray, w: FloatArray, feedthrough: bool,
    rows: NDArray[np.bool_],
) -> FloatArray:
    """Analytic Jacobian of the weighted residual vector (real and imaginary parts stacked)."""
    p, big_l = w.shape
    nc, nr, k = model.pairs.size, model.reals.size, model.res_int.shape[1]
    g = 1.0 / (x[:, None] - model.pairs[None, :])  # (L, nc)
    h = 1.0 / (x[:, None] - np.conj(model.pairs)[None, :])
    gr = 1.0 / (x[:, None] - model.reals[None, :])  # (L, nr)
    n_par = model.n_parameters(feedthrough)
    jac = np.zeros((p, big_l, n_par), dtype=complex)
    # Poles (shared by all outputs).
    rp = model.res_pairs  # (p, nc)
    jac[:, :, 0:nc] = rp[:, None, :] * g[None] ** 2 + np.conj(rp)[:, None, :] * h[None] ** 2
    jac[:, :, nc : 2 * nc] = 1j * (rp[:, None, :] * g[None] ** 2
                                   - np.conj(rp)[:, None, :] * h[None] ** 2)
    jac[:, :, 2 * nc : 2 * nc + nr] = model.res_reals[:, None, :] * gr[None] ** 2
    off = 2 * nc + nr
    # Residues (per output).
    for i in range(p):
        jac[i, :, off + i * nc : off + (i + 1) * nc] = g + h
        jac[i, :, off + p * nc + i * nc : off + p * nc + (i + 1) * nc] = 1j * (g - h)
        o2 = off + 2 * p * nc
        jac[i, :, o2 + i * nr : o2 + (i + 1) * nr] = gr
        o3 = o2 + p * nr
        for kk in range(k):
            jac[i, :, o3 + i * k + kk] = 1.0 / base ** (kk + 1)
        if feedthrough:
            jac[i, :, o3 + p * k + i] = 1.0
    jac *= w[:, :, None]
    flat = jac[rows]  # (n_rows, n_par)
    return np.concatenate([flat.real, flat.imag], axis=0)


def _residual_vector(
    model: _Model, x: ComplexArray, base: ComplexArray, f: ComplexArray, w: FloatArray,
    rows: NDArray[np.bool_],
) -> FloatArray:
    e = (w * (model.evaluate(x, base) - f))[rows]
    return np.concatenate([e.real, e.imag])


# --------------------------------------------------------------------------- state space
def _realise(model: _Model, integrators: int, domain: Domain) -> tuple[
    FloatArray, FloatArray, FloatArray, FloatArray
]:
    """Real modal realisation: blocks [[a', a''], [-a'', a']] with B = [2, 0], C = [r', r'']."""
    nc, nr = model.pairs.size, model.reals.size
    p = model.res_pairs.shape[0]
    n = 2 * nc + nr + integrators
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((p, n))
    # Integrator chain: x_1 = u / base, x_{k+1} = x_k / base.
    for k in range(integrators):
        if domain == "z":
            a[k, k] = 1.0
        if k == 0:
            b[0, 0] = 1.0
        else:
            a[k, k - 1] = 1.0
        c[:, k] = model.res_int[:, k]
    off = integrators
    for j, pole in enumerate(model.pairs):
        i = off + 2 * j
        a[i : i + 2, i : i + 2] = [[pole.real, pole.imag], [-pole.imag, pole.real]]
        b[i, 0] = 2.0
        c[:, i] = model.res_pairs[:, j].real
        c[:, i + 1] = model.res_pairs[:, j].imag
    for j, pole in enumerate(model.reals):
        i = off + 2 * nc + j
        a[i, i] = pole
        b[i, 0] = 1.0
        c[:, i] = model.res_reals[:, j]
    return a, b, c, model.direct[:, None].copy()


def _inverse_zoh(
    ad: FloatArray, bd: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray] | None:
    """Continuous ``(A, B)`` whose exact ZOH at ``dt`` is ``(Ad, Bd)``; None if none is real."""
    n, m = bd.shape
    eig = scipy.linalg.eigvals(ad)
    if np.any((np.abs(eig.imag) <= 1e-12 * np.maximum(np.abs(eig), 1e-300)) & (eig.real <= 0)):
        return None
    aug = np.eye(n + m)
    aug[:n, :n] = ad
    aug[:n, n:] = bd
    log = scipy.linalg.logm(aug)
    if np.iscomplexobj(log):
        if np.max(np.abs(log.imag)) > 1e-8 * max(1.0, float(np.max(np.abs(log.real)))):
            return None
        log = log.real
    log = log / dt
    return log[:n, :n], log[:n, n:]


def _modal_parameters(
    model_unscaled: _Model, plant: Plant | None, domain: Domain, dt: float | None,
    pair_cov: list[FloatArray | None], res_std: FloatArray | None,
) -> ModalParameters:
    """Natural frequencies, damping, numerators and uncertainties per pole pair."""
    pairs = model_unscaled.pairs
    p = model_unscaled.res_pairs.shape[0]
    if domain == "s":
        s_pairs = pairs
        s_reals = model_unscaled.reals
        residues = model_unscaled.res_pairs
    else:
        assert dt is not None
        s_pairs = np.log(pairs) / dt
        with np.errstate(invalid="ignore", divide="ignore"):
            s_reals = np.where(model_unscaled.reals > 0, np.log(np.abs(model_unscaled.reals)),
                               np.nan) / dt
        residues = np.full((p, pairs.size), np.nan + 0j)
        if plant is not None and pairs.size:
            lam, vl, vr = scipy.linalg.eig(plant.A, left=True, right=True)
            for j, sp in enumerate(s_pairs):
                i = int(np.argmin(np.abs(lam - sp)))
                v, u = vr[:, i], vl[:, i]
                residues[:, j] = (plant.C @ v) * (np.conj(u) @ plant.B[:, 0]) / (np.conj(u) @ v)
    wn = np.abs(s_pairs)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = -s_pairs.real / wn
    wn_std = np.full(pairs.size, np.nan)
    zeta_std = np.full(pairs.size, np.nan)
    for j, cov in enumerate(pair_cov):
        if cov is None:
            continue
        # Gradient of (omega_n, zeta) with respect to (Re s, Im s).
        u, v = s_pairs[j].real, s_pairs[j].imag
        w3 = wn[j] ** 3
        grad = np.array([[u / wn[j], v / wn[j]], [-(v * v) / w3, u * v / w3]])
        if domain == "z":
            # ds/dz = 1 / (z T): real 2x2 form of multiplication by that complex number.
            q = 1.0 / (pairs[j] * dt)
            grad = grad @ np.array([[q.real, -q.imag], [q.imag, q.real]])
        c2 = grad @ cov @ grad.T
        wn_std[j] = math.sqrt(max(c2[0, 0], 0.0))
        zeta_std[j] = math.sqrt(max(c2[1, 1], 0.0))
    b1 = 2.0 * residues.real
    b0 = -2.0 * np.real(residues * np.conj(s_pairs)[None, :])
    numerator = np.stack([b1, b0], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        peak = np.abs(b1 * 1j * wn[None, :] + b0) / (2.0 * zeta[None, :] * wn[None, :] ** 2)
    order = np.argsort(wn)
    real_poles = np.sort(np.asarray(s_reals, dtype=float))
    return ModalParameters(
        natural_frequency=wn[order],
        damping=zeta[order],
        natural_frequency_std=wn_std[order],
        damping_std=zeta_std[order],
        residues=residues[:, order],
        residue_std=(res_std[:, order] if res_std is not None
                     else np.full((p, pairs.size), np.nan)),
        numerator=numerator[:, order],
        peak_gain=peak[:, order],
        real_poles=real_poles,
    )


# --------------------------------------------------------------------------- validation
def _as_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < minimum:
        msg = f"{name} must be an integer >= {minimum}, got {value!r}."
        raise IdentificationError(msg)
    return int(value)


def _validate(
    omega: ArrayLike, frf: ArrayLike, variance: ArrayLike | None, valid: ArrayLike | None
) -> tuple[FloatArray, ComplexArray, FloatArray | None, NDArray[np.bool_]]:
    w = np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size < 2:
        msg = f"omega must be a 1-D array of at least 2 frequencies [rad/s], found {w.shape}."
        raise IdentificationError(msg)
    if not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(np.diff(w) <= 0):
        msg = "omega must hold positive, finite, strictly increasing frequencies [rad/s]."
        raise IdentificationError(msg)
    f = np.asarray(frf, dtype=complex)
    if f.ndim == 1:
        f = f[None, :]
    if f.ndim != 2 or f.shape[1] != w.size:
        msg = f"frf expected shape (p, {w.size}) but found {np.shape(frf)}."
        raise IdentificationError(msg)
    var = None
    if variance is not None:
        var = np.asarray(variance, dtype=float)
        if var.ndim == 1:
            var = var[None, :]
        if var.shape != f.shape:
            msg = f"variance expected shape {f.shape} but found {np.shape(variance)}."
            raise IdentificationError(msg)
    mask = np.ones(f.shape, dtype=bool)
    if valid is not None:
        mask = np.asarray(valid, dtype=bool)
        if mask.ndim == 1:
            mask = np.broadcast_to(mask, f.shape).copy()
        if mask.shape != f.shape:
            msg = f"valid expected shape {f.shape} but found {np.shape(valid)}."
            raise IdentificationError(msg)
    bad = mask & ~np.isfinite(f)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        msg = (
            f"frf has a non-finite value at output {int(i)}, omega={w[j]!r} rad/s; "
            "mark such lines invalid (the FRF estimate flags them NO_EXCITATION)."
        )
        raise IdentificationError(msg)
    if not np.any(mask):
        msg = "No valid FRF line to fit."
        raise IdentificationError(msg)
    return w, f, var, mask


# --------------------------------------------------------------------------- public API
def fit_rational(
    omega: ArrayLike,
    frf: ArrayLike,
    *,
    order: int,
    variance: ArrayLike | None = None,
    valid: ArrayLike | None = None,
    domain: Domain = "s",
    sample_rate: float | None = None,
    integrators: int = 0,
    feedthrough: bool = False,
    weighting: Weighting = "auto",
    iterations: int = 30,
    tolerance: float = 1e-12,
    refine: bool = True,
    lm_method: Literal["lm", "trf"] = "lm",
    max_nfev: int | None = None,
    input_name: str = "torque",
    output_names: tuple[str, ...] | list[str] | None = None,
    input_unit: str = "",
    output_units: tuple[str, ...] | list[str] | None = None,
) -> RationalFit:
    """Fit a rational model (29) with common poles to the FRF of p outputs.

    Parameters
    ----------
    omega : array_like
        Frequencies [rad/s], shape (L,), strictly increasing.
    frf : array_like
        Complex FRF, shape (p, L) (or (L,)).
    order : int
        Model order n_a (number of poles = states), integrators included.
    variance : array_like, optional
        FRF variance (28), shape like ``frf``; gives the maximum-likelihood weights.
    valid : array_like of bool, optional
        Lines to fit, shape (L,) or (p, L) (e.g. ``FrfEstimate.valid``).
    domain : {'s', 'z'}
        Continuous ``P(s)`` or discrete ``P(z)`` model of eq. (29). A z-domain model of a
        ZOH-sampled plant is exact; an s-domain model of sampled data ignores the ZOH.
    sample_rate : float, optional
        Sample rate [Hz]; required for ``domain='z'``.
    integrators : int
        Known poles at ``s = 0`` (``z = 1``), e.g. 1 for a torque-to-velocity plant.
    feedthrough : bool
        Whether the model has a direct term (False: strictly proper).
    weighting : {'auto', 'variance', 'relative', 'uniform'}
        ``1/sigma_P`` (ML, 'auto' when a positive variance is given), ``1/|P|`` ('auto'
        otherwise) or 1.
    iterations : int
        Maximum number of SK / vector-fitting iterations.
    tolerance : float
        Relative pole change that ends the iterations.
    refine : bool
        Run the Levenberg-Marquardt refinement of the cost (31).
    lm_method : {'lm', 'trf'}
        Method of :func:`scipy.optimize.least_squares`.
    max_nfev : int, optional
        Evaluation limit of the refinement.
    input_name, output_names, input_unit, output_units :
        Signal names and units for the state-space result.

    Returns
    -------
    RationalFit

    Raises
    ------
    IdentificationError
        For inconsistent shapes, non-finite data at fitted lines, too few data for the number
        of parameters, invalid options, or a z-domain fit without a sample rate or with
        frequencies at/above Nyquist.
    """
    w_data, f, var, mask = _validate(omega, frf, variance, valid)
    order = _as_int("order", order, 1)
    integrators = _as_int("integrators", integrators, 0)
    iterations = _as_int("iterations", iterations, 0)
    if integrators > order:
        msg = f"integrators={integrators!r} exceeds order={order!r}."
        raise IdentificationError(msg)
    if domain not in ("s", "z"):
        msg = f"domain must be 's' or 'z', got {domain!r}."
        raise IdentificationError(msg)
    dt = None
    if domain == "z":
        if sample_rate is None or not (math.isfinite(float(sample_rate)) and sample_rate > 0):
            msg = f"A z-domain fit needs a positive sample_rate [Hz], got {sample_rate!r}."
            raise IdentificationError(msg)
        dt = 1.0 / float(sample_rate)
        if w_data[-1] >= math.pi * float(sample_rate):
            msg = (
                f"omega reaches {w_data[-1]!r} rad/s, at or above the Nyquist frequency "
                f"{math.pi * float(sample_rate)!r} rad/s of sample_rate={sample_rate!r} Hz."
            )
            raise IdentificationError(msg)
    p = f.shape[0]
    names = tuple(output_names) if output_names is not None else tuple(f"y{i}" for i in range(p))
    if len(names) != p:
        msg = f"output_names needs {p} names, got {names!r}."
        raise IdentificationError(msg)
    n_free = order - integrators
    weights, used_weighting = _weights(f, var, mask, weighting)
    f_clean = np.where(mask, f, 0.0)

    scale = float(np.max(w_data[np.any(mask, axis=0)])) if domain == "s" else 1.0
    x = 1j * w_data / scale if domain == "s" else np.exp(1j * w_data * dt)
    base = x if domain == "s" else x - 1.0
    template_pairs, template_reals = _initial_poles(
        w_data[np.any(mask, axis=0)], n_free, domain, scale, dt or 0.0
    )
    n_data = 2 * int(np.sum(mask))
    probe = _Model(template_pairs, template_reals,
                   np.zeros((p, template_pairs.size), complex),
                   np.zeros((p, template_reals.size)), np.zeros((p, integrators)), np.zeros(p))
    n_par = probe.n_parameters(feedthrough)
    if n_data <= n_par:
        msg = (
            f"{n_data // 2} valid complex data points cannot determine {n_par} real "
            f"parameters of an order-{order} model; lower the order or add lines."
        )
        raise IdentificationError(msg)

    # 1. SK iterations in the pole-residue basis, eq. (32).
    pairs, reals = template_pairs, template_reals
    best: tuple[float, _Model] | None = None
    done = 0
    previous_cost = math.inf
    for it in range(iterations):
        if n_free == 0:
            break
        new_pairs, new_reals = _relocate(x, base, f_clean, weights, pairs, reals, integrators,
                                         feedthrough)
        new_pairs, new_reals = _stabilise(new_pairs, new_reals, domain)
        done = it + 1
        change = math.inf
        if new_pairs.size == pairs.size and new_reals.size == reals.size:
            old = np.concatenate([pairs, reals])
            new = np.concatenate([new_pairs, new_reals])
            change = float(np.max(np.abs(new - old) / np.maximum(np.abs(old), 1e-300)))
        pairs, reals = new_pairs, new_reals
        model = _identify_residues(x, base, f_clean, weights, pairs, reals, integrators,
                                   feedthrough)
        cost = 0.5 * float(np.sum(_residual_vector(model, x, base, f_clean, weights, mask) ** 2))
        if best is None or cost < best[0]:
            best = (cost, model)
        # Converged: poles settled (exact data) or the cost stagnates at the noise level.
        if change < tolerance or abs(previous_cost - cost) <= 1e-7 * cost:
            break
        previous_cost = cost
    if best is None:
        model = _identify_residues(x, base, f_clean, weights, pairs, reals, integrators,
                                   feedthrough)
        best = (0.5 * float(np.sum(_residual_vector(model, x, base, f_clean, weights, mask) ** 2)),
                model)
    cost, model = best

    # 2. Levenberg-Marquardt refinement of eq. (31) on the modal parameters.
    refined = False
    covariance = None
    if refine and n_par > 0:
        theta0 = _pack(model, feedthrough)

        def fun(theta: FloatArray) -> FloatArray:
            return _residual_vector(_unpack(theta, model, feedthrough), x, base, f_clean,
                                    weights, mask)

        def jac(theta: FloatArray) -> FloatArray:
            return _jacobian(_unpack(theta, model, feedthrough), x, base, weights, feedthrough,
                             mask)

        try:
            sol = scipy.optimize.least_squares(
                fun, theta0, jac=jac, method=lm_method, x_scale="jac",
                ftol=1e-9, xtol=1e-9, gtol=1e-10,
                max_nfev=max_nfev or 20 * (n_par + 1),
            )
        except (ValueError, np.linalg.LinAlgError):
            sol = None
        if sol is not None and np.all(np.isfinite(sol.x)):
            cand = _unpack(sol.x, model, feedthrough)
            stable = (np.all(cand.pairs.real < 0) and np.all(cand.reals < 0)) if domain == "s" \
                else (np.all(np.abs(cand.pairs) < 1) and np.all(np.abs(cand.reals) < 1))
            distinct = np.all(cand.pairs.imag > 0)
            new_cost = 0.5 * float(np.sum(sol.fun**2))
            if stable and distinct and new_cost <= cost * (1 + 1e-9):
                model, cost, refined = cand, new_cost, True
        jmat = _jacobian(model, x, base, weights, feedthrough, mask)
        try:
            u_, s_, vt = np.linalg.svd(jmat, full_matrices=False)
            keep = s_ > s_[0] * 1e-13
            covariance = (vt[keep].T / s_[keep] ** 2) @ vt[keep]
            # With weights 1/sigma_P each real residual (Re, Im) has variance 1/2; otherwise the
            # residual variance is estimated from the cost.
            dof = max(n_data - n_par, 1)
            covariance = covariance * (0.5 if used_weighting == "variance" else 2.0 * cost / dof)
        except np.linalg.LinAlgError:
            covariance = None

    # Unscale the model (s-domain): a = a~ w_s, r = r~ w_s, integrator r_k = r~_k w_s^k.
    if domain == "s":
        unscaled = _Model(
            model.pairs * scale, model.reals * scale, model.res_pairs * scale,
            model.res_reals * scale,
            model.res_int * scale ** np.arange(1, integrators + 1)[None, :],
            model.direct.copy(),
        )
    else:
        unscaled = model
    a_mat, b_mat, c_mat, d_mat = _realise(unscaled, integrators, domain)
    plant = None
    discrete = None
    out_units = tuple(output_units) if output_units is not None else ("",) * p
    meta = {
        "source": "flexarm_ros.ident.fit",
        "domain": domain,
        "order": order,
        "integrators": integrators,
        "cost": cost,
        "weighting": used_weighting,
    }
    if domain == "s":
        plant = Plant(a_mat, b_mat, c_mat, d_mat, input_names=(input_name,), output_names=names,
                      input_units=(input_unit,), output_units=out_units, metadata=meta)
    else:
        assert dt is not None
        discrete = DiscreteStateSpace(a_mat, b_mat, c_mat, d_mat, dt)
        cont = _inverse_zoh(a_mat, b_mat, dt)
        if cont is not None:
            meta["sample_rate"] = float(sample_rate)  # type: ignore[arg-type]
            plant = Plant(cont[0], cont[1], c_mat, d_mat, input_names=(input_name,),
                          output_names=names, input_units=(input_unit,),
                          output_units=out_units, metadata=meta)

    # Uncertainties of pole pairs and residues (unscaled).
    nc = model.pairs.size
    pair_cov: list[FloatArray | None] = [None] * nc
    res_std = None
    if covariance is not None:
        factor = scale if domain == "s" else 1.0
        for j in range(nc):
            idx = [j, nc + j]
            pair_cov[j] = covariance[np.ix_(idx, idx)] * factor**2
        if domain == "s":
            off = 2 * nc + model.reals.size
            diag = np.diag(covariance)
            var_re = diag[off : off + p * nc].reshape(p, nc)
            var_im = diag[off + p * nc : off + 2 * p * nc].reshape(p, nc)
            res_std = np.sqrt(np.maximum(var_re + var_im, 0.0)) * scale
    modes = _modal_parameters(unscaled, plant, domain, dt, pair_cov, res_std)

    free = np.concatenate([unscaled.pairs, np.conj(unscaled.pairs), unscaled.reals])
    res_free = np.hstack([unscaled.res_pairs, np.conj(unscaled.res_pairs),
                          unscaled.res_reals.astype(complex)])
    integ = np.zeros(integrators) if domain == "s" else np.ones(integrators)
    all_poles = np.concatenate([integ.astype(complex), free])
    resid = np.full(f.shape, np.nan + 0j)
    full = weights * (model.evaluate(x, base) - f_clean)
    resid[mask] = full[mask]
    dof = max(n_data - n_par, 1)
    return RationalFit(
        domain=domain,
        sample_rate=float(sample_rate) if sample_rate is not None else None,
        order=order,
        integrators=integrators,
        poles=all_poles,
        free_poles=free,
        residues=res_free,
        integrator_residues=unscaled.res_int.copy(),
        feedthrough=unscaled.direct.copy(),
        plant=plant,
        discrete=discrete,
        modes=modes,
        omega=w_data.copy(),
        residuals=resid,
        cost=cost,
        reduced_chi2=4.0 * cost / dof,
        n_parameters=n_par,
        weighting=used_weighting,
        iterations=done,
        refined=refined,
        covariance=covariance,
        input_name=input_name,
        output_names=names,
    )


def fit_frf(
    data: FrfData | FrfEstimate,
    *,
    order: int,
    outputs: list[str] | None = None,
    domain: Domain = "s",
    integrators: int = 0,
    feedthrough: bool = False,
    weighting: Weighting = "auto",
    iterations: int = 30,
    refine: bool = True,
    lm_method: Literal["lm", "trf"] = "lm",
) -> RationalFit:
    """Fit :func:`fit_rational` to an FRF file's data or an FRF estimate.

    Parameters
    ----------
    data : FrfData or FrfEstimate
        The FRF (``omega``, ``frf``, ``variance``, ``valid``, ``sample_rate``,
        ``output_names``, ``input_name``).
    order, domain, integrators, feedthrough, weighting, iterations, refine, lm_method :
        As for :func:`fit_rational`.
    outputs : list of str, optional
        Names of the outputs to fit (all when omitted).

    Returns
    -------
    RationalFit
    """
    if not isinstance(data, (FrfData, FrfEstimate)):
        msg = f"fit_frf needs FrfData or FrfEstimate, got {type(data).__name__!r}."
        raise IdentificationError(msg)
    rows = list(range(len(data.output_names)))
    if outputs is not None:
        rows = [data.output_index(o) for o in outputs]
    units = getattr(data, "output_units", None)
    return fit_rational(
        data.omega, data.frf[rows], order=order, variance=data.variance[rows],
        valid=data.valid[rows], domain=domain, sample_rate=data.sample_rate,
        integrators=integrators, feedthrough=feedthrough, weighting=weighting,
        iterations=iterations, refine=refine, lm_method=lm_method,
        input_name=data.input_name, output_names=tuple(data.output_names[r] for r in rows),
        input_unit=getattr(data, "input_unit", ""),
        output_units=tuple(units[r] for r in rows) if units else None,
    )


def scan_orders(
    omega: ArrayLike,
    frf: ArrayLike,
    *,
    orders: list[int] | tuple[int, ...],
    variance: ArrayLike | None = None,
    valid: ArrayLike | None = None,
    domain: Domain = "s",
    sample_rate: float | None = None,
    integrators: int = 0,
    feedthrough: bool = False,
    weighting: Weighting = "auto",
    iterations: int = 30,
    refine: bool = True,
) -> tuple[OrderScanEntry, ...]:
    """Fit several orders and report residual statistics to aid the order selection.

    Parameters
    ----------
    omega, frf, variance, valid :
        As for :func:`fit_rational`.
    orders : sequence of int
        Orders to try.
    domain, sample_rate, integrators, feedthrough, weighting, iterations, refine :
        As for :func:`fit_rational`, the same for every order.

    Returns
    -------
    tuple of OrderScanEntry
        One entry per order: the cost (31), the reduced chi-square (about 1 once the model
        explains the data to the noise level, with variance weights), the largest weighted
        residual, the number of parameters and stability. Choose the lowest order whose reduced
        chi-square no longer drops markedly.
    """
    if not orders:
        msg = "orders must list at least one model order."
        raise IdentificationError(msg)
    entries = []
    for order in orders:
        fit = fit_rational(
            omega, frf, order=order, variance=variance, valid=valid, domain=domain,
            sample_rate=sample_rate, integrators=integrators, feedthrough=feedthrough,
            weighting=weighting, iterations=iterations, refine=refine,
        )
        cont = fit.continuous_poles
        free = cont[fit.integrators :]
        stable = bool(np.all(free.real < 0))
        entries.append(OrderScanEntry(
            order=int(order), cost=fit.cost, reduced_chi2=fit.reduced_chi2,
            max_abs_residual=float(np.nanmax(np.abs(fit.residuals))),
            n_parameters=fit.n_parameters, stable=stable, fit=fit,
        ))
    return tuple(entries)
