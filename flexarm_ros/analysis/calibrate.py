"""Model update of the ROM against measured FRFs: the digital-twin loop of sec. 3.3-3.5.

The paper closes the model-measurement loop (Fig. 15) by correcting the stiffness of the model
(sec. 3.4, Fig. 17) and setting the modal damping of the ROM from the measured response
(sec. 3.5, Fig. 13). :func:`calibrate` does both as one weighted least-squares problem:

.. math::

    \\min_\\theta \\sum_{f, o, l} \\frac{2 |P_o(\\omega_l; \\theta) - \\hat P_{f,o}(\\omega_l)|^2}
    {\\sigma^2_{f,o}(\\omega_l)},

over the lines ``l`` of every FRF file ``f`` and output ``o`` (``motor_velocity``,
``arm_acceleration``), with the FRF variance (28) as weight: each real and imaginary part of
``(P - P_hat) sqrt(2) / sigma`` has unit variance, so the cost is a chi-square and the
Gauss-Newton covariance ``(J^T J)^-1`` of the solution is the parameter covariance (multiplied by
the reduced chi-square when that exceeds 1, i.e. when the model does not explain the data to the
noise level). The parameters are

* per calibrated mode ``i``: ``ln(omega_i / omega_i0)`` (its natural frequency) and
  ``ln zeta_i`` (its modal damping ratio), mode shapes unchanged; or
* with ``scale='stiffness'`` / ``'mass'``: one factor ``ln kappa`` of the analytical model
  (``EI`` and the coupling stiffness, or the arm's mass per length and the payload mass) whose
  modal data are recomputed at each evaluation (frequencies *and* mode shapes), plus the damping
  ratios.

The model response is the sampled-data one of the measurement (ZOH input, outputs at the sample
instants, :func:`~flexarm_ros.analysis.report.discrete_response`; ``domain='s'`` compares with
``P(j omega)`` instead). Lightly damped resonances make the cost multi-modal in the frequencies
(a 3 % shift is larger than the half-power width ``2 zeta`` of a mode with ``zeta = 0.015``), so
each frequency (or the scale) is first located by a 1-D scan of the cost, then all parameters are
refined with :func:`scipy.optimize.least_squares` (trust-region reflective, bounded).

References
----------
.. [1] J. Goubej et al., Appl. Sci. 11 (2021) 3689, sec. 3.3-3.5, eqs. (28), (31).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from flexarm_ros.analysis.report import discrete_response
from flexarm_ros.errors import IdentificationError, ModelError, PlantFileError
from flexarm_ros.ident import FrfData
from flexarm_ros.model import (
    ActuatorModel,
    ArmParameters,
    ModalData,
    Plant,
    Rom,
    RomFamily,
    analytical_modal_data,
    build_rom,
)
from flexarm_ros.model.modal import ARM_DISPLACEMENT, MOTOR_ANGLE

__all__ = [
    "CalibratedParameter",
    "CalibrationResult",
    "calibrate",
    "rom_from_plant",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Scale = Literal["stiffness", "mass"]

_FREQ_BOUNDS = (math.log(0.7), math.log(1.4))
_DAMP_BOUNDS = (math.log(1e-5), math.log(0.9))
_SCALE_BOUNDS = (math.log(0.2), math.log(5.0))
_SCAN = 81  # points of the 1-D frequency scans


# ============================================================================ ROM from a plant
def rom_from_plant(plant: Plant) -> Rom:
    """Recover the modal data, damping and actuator of a ROM plant (:func:`build_rom` layout).

    The plant file of a ROM carries ``modal_omega``, ``modal_damping``, ``actuator_states``,
    ``actuator_bandwidth`` and ``actuator_damping`` in its metadata; the mode shapes are read
    back from ``B``/``A`` (actuator), the ``motor_angle`` row and the ``arm_acceleration`` row of
    ``C`` (``-phi_s omega^2``; the rigid mode's value from the feedthrough of the actuator torque).
    The result is rebuilt and compared with the plant.

    Parameters
    ----------
    plant : Plant
        A ROM plant (e.g. from :func:`~flexarm_ros.model.load_plant`).

    Returns
    -------
    Rom

    Raises
    ------
    PlantFileError
        If the plant is not a ROM of that layout (the message says what does not match).
    """
    meta = plant.metadata
    need = ("modal_omega", "modal_damping", "actuator_states")
    missing = [k for k in need if k not in meta]
    if missing:
        msg = (f"The plant is not a ROM plant: its metadata lacks {missing!r} (written by "
               "flexarm_ros.model.build_rom).")
        raise PlantFileError(msg)
    omega = np.asarray(meta["modal_omega"], dtype=float)
    zeta = np.asarray(meta["modal_damping"], dtype=float)
    na = int(meta["actuator_states"])
    k = omega.size
    if plant.n_states != na + 2 * k or zeta.size != k:
        msg = (f"The plant has {plant.n_states} states, not {na} + 2 x {k} of its modal "
               "metadata; it is not a ROM plant.")
        raise PlantFileError(msg)
    try:
        im = plant.output_index("motor_angle")
        ia = plant.output_index("arm_acceleration")
        iu = plant.input_index("torque")
    except ModelError as err:
        raise PlantFileError(f"The plant is not a ROM plant: {err}") from err
    vel = [na + 2 * i + 1 for i in range(k)]
    pos = [na + 2 * i for i in range(k)]
    phi_a = plant.A[vel, 0] if na else plant.B[vel, iu]
    phi_m = plant.C[im, pos]
    phi_s = np.zeros(k)
    flex = omega > 0
    phi_s[flex] = -plant.C[ia, pos][flex] / omega[flex] ** 2
    rigid = np.flatnonzero(~flex)
    feed = plant.C[ia, 0] if na else plant.D[ia, iu]
    if rigid.size == 1 and phi_a[rigid[0]] != 0.0:
        phi_s[rigid[0]] = (feed - float(np.dot(phi_s[flex], phi_a[flex]))) / phi_a[rigid[0]]
    elif rigid.size > 1:
        msg = f"The ROM has {rigid.size} rigid-body modes; their sensor shapes are ambiguous."
        raise PlantFileError(msg)
    bandwidth = meta.get("actuator_bandwidth")
    actuator = ActuatorModel(bandwidth=math.inf if not na or bandwidth is None else
                             float(bandwidth), damping=float(meta.get("actuator_damping", 0.7)))
    modal_meta = {key: v for key, v in meta.items() if key not in (
        "modal_omega", "modal_damping", "modal_actuator", "actuator_states",
        "actuator_bandwidth", "actuator_damping", "kept_modes")}
    try:
        modal = ModalData(omega, phi_a, np.vstack([phi_m, phi_s]), (MOTOR_ANGLE, ARM_DISPLACEMENT),
                          ("rad", "m"), modal_meta)
        rom = build_rom(modal, damping=zeta, actuator=actuator, kept=tuple(range(k)))
    except ModelError as err:
        raise PlantFileError(f"The plant's modal metadata are inconsistent: {err}") from err
    for name in ("A", "B", "C", "D"):
        a = getattr(rom.plant, name)
        b = getattr(plant, name)
        if a.shape != b.shape or not np.allclose(a, b, rtol=1e-9,
                                                 atol=1e-12 * max(1.0, np.abs(b).max())):
            msg = (f"Matrix {name} of the plant differs from the ROM rebuilt from its modal "
                   "metadata; it is not a plant of the build_rom layout.")
            raise PlantFileError(msg)
    return Rom(plant=plant, modal=modal, damping=zeta, actuator=actuator,
               metadata=dict(meta))


# ============================================================================ results
@dataclass(frozen=True)
class CalibratedParameter:
    """One calibrated quantity with its one-sigma uncertainty.

    Attributes
    ----------
    name : str
        ``mode<i>.natural_frequency``, ``mode<i>.damping`` or ``stiffness_scale`` /
        ``mass_scale`` (``i`` = index in the ROM's modal data, 0 = rigid body).
    mode : int or None
        Mode index.
    unit : str
        ``rad/s`` or ``1``.
    initial, value, std : float
        Start value, calibrated value and its standard deviation.
    position : float or None
        Load position [m] of the reported value (frequencies of a family differ per position).
    """

    name: str
    mode: int | None
    unit: str
    initial: float
    value: float
    std: float
    position: float | None = None

    @property
    def relative_change(self) -> float:
        """``value / initial - 1``."""
        return self.value / self.initial - 1.0 if self.initial else math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (NaN as None)."""
        def f(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None
        return {"name": self.name, "mode": self.mode, "unit": self.unit,
                "initial": f(self.initial),
                "value": f(self.value), "std": f(self.std),
                "relative_change": f(self.relative_change), "position": self.position}


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Outcome of :func:`calibrate`.

    Attributes
    ----------
    parameters : tuple of CalibratedParameter
        Calibrated frequencies (per load position), damping ratios and scale, with uncertainties.
    positions : tuple of float or None
        Load position of each model (one per distinct position of the FRFs).
    initial_roms, roms : tuple of Rom
        Models before and after, one per position.
    frf : tuple of FrfData
        The FRFs used.
    model_of : tuple of int
        Index into ``roms`` of the model compared with each FRF.
    outputs : tuple of tuple of str
        Outputs compared per FRF.
    modes : tuple of int
        Calibrated mode indices.
    scale : str or None
        ``stiffness``, ``mass`` or None.
    theta, covariance : ndarray
        Log-parameters and their covariance, shapes (q,), (q, q).
    cost, reduced_chi2, initial_reduced_chi2 : float
        ``sum r^2 / 2`` at the solution, and ``sum r^2 / (m - q)`` after and before.
    n_residuals : int
        Number m of real residuals.
    weighting : str
        ``variance`` (all FRFs) or ``relative`` (some FRF had no positive variance).
    domain : str
        ``z`` (sampled data) or ``s``.
    success : bool
        ``least_squares`` converged.
    message : str
        Its message.
    nfev : int
        Model evaluations (scans included).
    """

    parameters: tuple[CalibratedParameter, ...]
    positions: tuple[float | None, ...]
    initial_roms: tuple[Rom, ...]
    roms: tuple[Rom, ...]
    frf: tuple[FrfData, ...]
    model_of: tuple[int, ...]
    outputs: tuple[tuple[str, ...], ...]
    modes: tuple[int, ...]
    scale: str | None
    theta: FloatArray
    covariance: FloatArray
    cost: float
    reduced_chi2: float
    initial_reduced_chi2: float
    n_residuals: int
    weighting: str
    domain: str
    success: bool
    message: str
    nfev: int

    def parameter(self, name: str, position: float | None = None) -> CalibratedParameter:
        """The parameter called ``name`` (at ``position`` for per-position frequencies)."""
        for p in self.parameters:
            if p.name == name and (position is None or p.position is None
                                   or abs(p.position - position) < 1e-12):
                return p
        msg = f"No calibrated parameter {name!r}; have {[p.name for p in self.parameters]!r}."
        raise KeyError(msg)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary."""
        return {
            "parameters": [p.to_dict() for p in self.parameters],
            "positions": list(self.positions),
            "modes": list(self.modes),
            "scale": self.scale,
            "cost": self.cost,
            "reduced_chi2": self.reduced_chi2,
            "initial_reduced_chi2": self.initial_reduced_chi2,
            "n_residuals": self.n_residuals,
            "n_parameters": int(self.theta.size),
            "weighting": self.weighting,
            "domain": self.domain,
            "success": self.success,
            "message": self.message,
            "nfev": self.nfev,
        }


# ============================================================================ the problem
@dataclass(frozen=True, eq=False)
class _Base:
    position: float | None
    modal: ModalData
    damping: FloatArray
    actuator: ActuatorModel


class _Problem:
    """Residuals of all FRFs as a function of the log-parameters."""

    def __init__(self, bases: Sequence[_Base], frfs: Sequence[FrfData], model_of: Sequence[int],
                 outputs: Sequence[tuple[str, ...]], modes: Sequence[int], scale: Scale | None,
                 arm: ArmParameters | None, kept: Sequence[int] | None, domain: str) -> None:
        self.bases = list(bases)
        self.frfs = list(frfs)
        self.model_of = list(model_of)
        self.outputs = list(outputs)
        self.modes = list(modes)
        self.scale = scale
        self.arm = arm
        self.kept = None if kept is None else tuple(kept)
        self.domain = domain
        self.nfev = 0
        self.weighting = "variance"
        self.data: list[tuple[FloatArray, ComplexArray, FloatArray, NDArray[np.bool_]]] = []
        for frf, outs in zip(self.frfs, self.outputs, strict=True):
            rows = [frf.output_index(o) for o in outs]
            p = frf.frf[rows]
            var = frf.variance[rows]
            ok = frf.valid[rows] & np.isfinite(p) & np.isfinite(var)
            if np.any(var[ok] <= 0):
                self.weighting = "relative"
                sigma = np.abs(p) * 1e-3  # relative weights (noise-free data)
            else:
                sigma = np.sqrt(np.where(ok, var, 1.0))
            self.data.append((frf.omega, p, sigma, ok))
        n_f = 0 if scale else len(self.modes)
        self.n_freq = n_f
        self.theta0 = np.zeros(n_f + (1 if scale else 0) + len(self.modes))
        ref = self.bases[0]
        for j, m in enumerate(self.modes):
            self.theta0[n_f + (1 if scale else 0) + j] = math.log(max(ref.damping[m], 1e-5))
        lo = ([_FREQ_BOUNDS[0]] * n_f + ([_SCALE_BOUNDS[0]] if scale else [])
              + [_DAMP_BOUNDS[0]] * len(self.modes))
        hi = ([_FREQ_BOUNDS[1]] * n_f + ([_SCALE_BOUNDS[1]] if scale else [])
              + [_DAMP_BOUNDS[1]] * len(self.modes))
        self.bounds = (np.array(lo), np.array(hi))

    # ------------------------------------------------------------------ models
    def _scaled_modal(self, base: _Base, factor: float) -> ModalData:
        assert self.arm is not None and self.kept is not None and base.position is not None
        arm = self.arm
        if self.scale == "stiffness":
            arm = arm.replace(flexural_rigidity=arm.flexural_rigidity * factor,
                              coupling_stiffness=arm.coupling_stiffness * factor)
        else:
            arm = arm.replace(mass_per_length=arm.mass_per_length * factor,
                              payload_mass=arm.payload_mass * factor)
        return analytical_modal_data(arm, base.position).subset(self.kept)

    def roms(self, theta: FloatArray) -> list[Rom]:
        n_f = self.n_freq
        off = n_f + (1 if self.scale else 0)
        out = []
        for base in self.bases:
            modal = base.modal
            if self.scale:
                modal = self._scaled_modal(base, math.exp(theta[n_f]))
            omega = modal.omega.copy()
            zeta = base.damping.copy()
            for j, m in enumerate(self.modes):
                if not self.scale:
                    omega[m] = base.modal.omega[m] * math.exp(theta[j])
                zeta[m] = math.exp(theta[off + j])
            order = np.argsort(omega, kind="stable")
            modal = ModalData(omega[order], modal.actuator[order], modal.sensors[:, order],
                              modal.sensor_names, modal.sensor_units, dict(modal.metadata))
            rom = build_rom(modal, damping=zeta[order], actuator=base.actuator,
                            kept=tuple(range(modal.n_modes)))
            if base.position is not None:
                rom.plant.metadata["load_position"] = float(base.position)
            out.append(rom)
        return out

    def response(self, plant: Plant, f: int) -> ComplexArray:
        frf = self.frfs[f]
        omega = self.data[f][0]
        if self.domain == "s":
            sub = plant.select(outputs=list(self.outputs[f]), inputs=["torque"])
            return sub.frequency_response(omega)[:, 0, :]
        return discrete_response(plant, omega, frf.sample_rate, outputs=self.outputs[f])

    def residuals(self, theta: FloatArray) -> FloatArray:
        self.nfev += 1
        roms = self.roms(theta)
        parts = []
        for f, (_, p, sigma, ok) in enumerate(self.data):
            model = self.response(roms[self.model_of[f]].plant, f)
            r = (model - p)[ok] * (math.sqrt(2.0) / sigma[ok])
            parts.append(r.real)
            parts.append(r.imag)
        return np.concatenate(parts)

    def chi2(self, theta: FloatArray) -> float:
        r = self.residuals(theta)
        return float(r @ r)


def _scan(problem: _Problem, theta: FloatArray, j: int, values: FloatArray) -> FloatArray:
    best, best_cost = theta, problem.chi2(theta)
    for v in values:
        trial = theta.copy()
        trial[j] = v
        cost = problem.chi2(trial)
        if cost < best_cost:
            best, best_cost = trial, cost
    return best


def calibrate(
    frfs: Sequence[FrfData],
    *,
    rom: Rom | None = None,
    family: RomFamily | None = None,
    arm: ArmParameters | None = None,
    modes: int | Sequence[int] | None = None,
    scale: Scale | None = None,
    domain: Literal["z", "s"] = "z",
    outputs: Sequence[str] | None = None,
    search: bool = True,
    max_nfev: int | None = None,
) -> CalibrationResult:
    """Update the ROM so that it matches measured FRFs (weighted least squares, sec. 3.3-3.5).

    Parameters
    ----------
    frfs : sequence of FrfData
        Measured FRFs (torque input); their load positions select family members.
    rom : Rom, optional
        The model to update (one for all FRFs). Give this or ``family``.
    family : RomFamily, optional
        ROM family: each FRF is compared with the member at its ``load_position``; the
        frequency corrections (factors) and damping ratios are shared by all positions.
    arm : ArmParameters, optional
        Analytical model parameters; needed for ``scale`` (with ``family``).
    modes : int or sequence of int, optional
        Number of lowest flexible modes to calibrate, or their indices in the modal data;
        default: the flexible modes below 1.1 times the highest measured frequency.
    scale : {'stiffness', 'mass'}, optional
        Calibrate one stiffness or mass factor of the analytical model (and the damping
        ratios) instead of per-mode frequencies.
    domain : {'z', 's'}
        Compare with the sampled-data response (default) or with ``P(j omega)``.
    outputs : sequence of str, optional
        Outputs to compare (default: those of each FRF that the model has).
    search : bool
        Locate each frequency (or the scale) by a 1-D scan before the refinement.
    max_nfev : int, optional
        Evaluation limit of the refinement.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    IdentificationError
        For no FRF, a missing model or load position, no common output, an invalid mode
        selection or option.
    """
    frfs = tuple(frfs)
    if not frfs or not all(isinstance(f, FrfData) for f in frfs):
        msg = f"calibrate needs at least one FrfData, got {frfs!r}."
        raise IdentificationError(msg)
    if (rom is None) == (family is None):
        msg = "Give exactly one of rom and family to calibrate."
        raise IdentificationError(msg)
    if scale not in (None, "stiffness", "mass"):
        msg = f"scale must be 'stiffness', 'mass' or None, got {scale!r}."
        raise IdentificationError(msg)
    if scale is not None and (family is None or arm is None):
        msg = (f"scale={scale!r} recomputes the analytical model: it needs family= and arm= "
               "(a ROM read from a plant file has no analytical model behind it).")
        raise IdentificationError(msg)
    if domain not in ("z", "s"):
        msg = f"domain must be 'z' or 's', got {domain!r}."
        raise IdentificationError(msg)
    bases: list[_Base] = []
    model_of: list[int] = []
    if rom is not None:
        bases.append(_Base(rom.plant.metadata.get("load_position"), rom.modal,
                           np.asarray(rom.damping, float), rom.actuator))
        model_of = [0] * len(frfs)
    else:
        assert family is not None
        keys: list[float] = []
        for f in frfs:
            if f.load_position is None:
                msg = ("An FRF without load_position cannot be matched to a family member; "
                       "calibrate it against a plant (rom=) instead.")
                raise IdentificationError(msg)
            key = round(float(f.load_position), 9)
            if key not in keys:
                keys.append(key)
                try:
                    modal = (family.modal_at(key) if scale is None else
                             analytical_modal_data(arm, key).subset(family.kept))
                except ModelError as err:
                    raise IdentificationError(str(err)) from err
                bases.append(_Base(key, modal, np.asarray(family.damping, float),
                                   family.actuator))
            model_of.append(keys.index(key))
    ref = bases[0]
    flexible = [i for i in range(ref.modal.n_modes) if ref.modal.omega[i] > 0]
    w_max = max(float(f.omega[-1]) for f in frfs)
    if modes is None:
        sel = [i for i in flexible if ref.modal.omega[i] <= 1.1 * w_max] or flexible[:1]
    elif isinstance(modes, (int, np.integer)) and not isinstance(modes, bool):
        if not 1 <= modes <= len(flexible):
            msg = f"modes must be 1..{len(flexible)} (flexible modes of the ROM), got {modes!r}."
            raise IdentificationError(msg)
        sel = flexible[: int(modes)]
    else:
        sel = sorted({int(m) for m in modes})
        bad = [m for m in sel if m not in flexible]
        if bad or not sel:
            msg = f"modes {bad or sel!r} are not flexible modes of the ROM (flexible: {flexible})."
            raise IdentificationError(msg)
    outs: list[tuple[str, ...]] = []
    have = set(build_rom(ref.modal, damping=ref.damping, actuator=ref.actuator,
                         kept=tuple(range(ref.modal.n_modes))).plant.output_names)
    for f in frfs:
        names = tuple(o for o in (outputs or f.output_names) if o in have and o in f.output_names)
        if not names:
            msg = (f"The FRF outputs {f.output_names!r} share no output with the model "
                   f"({sorted(have)!r}).")
            raise IdentificationError(msg)
        outs.append(names)
    problem = _Problem(bases, frfs, model_of, outs, sel, scale, arm,
                       None if family is None else family.kept, domain)
    theta = problem.theta0.copy()
    initial_chi2 = problem.chi2(theta)
    if search:
        if scale:
            theta = _scan(problem, theta, 0, np.linspace(math.log(0.5), math.log(2.0), 61))
        else:
            for j in np.argsort([ref.modal.omega[m] for m in sel]):
                theta = _scan(problem, theta, int(j),
                              np.linspace(math.log(0.85), math.log(1.18), _SCAN))
    result = scipy.optimize.least_squares(
        problem.residuals, theta, bounds=problem.bounds, method="trf", x_scale=1.0,
        jac="3-point", max_nfev=max_nfev, xtol=1e-12, ftol=1e-12, gtol=1e-12,
    )
    theta = result.x
    r = result.fun
    m, q = r.size, theta.size
    reduced = float(r @ r) / max(m - q, 1)
    jac = result.jac
    try:
        cov = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = np.full((q, q), np.nan)
    cov = cov * max(1.0, reduced)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    roms = problem.roms(theta)
    initial = problem.roms(problem.theta0)
    params: list[CalibratedParameter] = []
    n_f = problem.n_freq
    if scale:
        params.append(CalibratedParameter(f"{scale}_scale", None, "1", 1.0,
                                          math.exp(theta[n_f]), math.exp(theta[n_f]) * std[n_f]))
    for j, mode in enumerate(sel):
        for b, base in enumerate(bases):
            if scale:
                w_new = float(roms[b].modal.omega[mode])
                # std of a frequency through the scale: d ln(omega) / d ln(kappa) numerically
                w_std = _scale_frequency_std(problem, theta, b, mode, std[n_f])
            else:
                w_new = float(base.modal.omega[mode] * math.exp(theta[j]))
                w_std = w_new * float(std[j])
            params.append(CalibratedParameter(
                f"mode{mode}.natural_frequency", mode, "rad/s",
                float(initial[b].modal.omega[mode]), w_new, w_std, base.position))
        k = n_f + (1 if scale else 0) + j
        z = math.exp(theta[k])
        params.append(CalibratedParameter(f"mode{mode}.damping", mode, "1",
                                          float(ref.damping[mode]), z, z * float(std[k])))
    return CalibrationResult(
        parameters=tuple(params), positions=tuple(b.position for b in bases),
        initial_roms=tuple(initial), roms=tuple(roms), frf=frfs, model_of=tuple(model_of),
        outputs=tuple(outs), modes=tuple(sel), scale=scale, theta=theta, covariance=cov,
        cost=float(result.cost), reduced_chi2=reduced,
        initial_reduced_chi2=initial_chi2 / max(m - q, 1), n_residuals=int(m),
        weighting=problem.weighting, domain=domain, success=bool(result.success),
        message=str(result.message), nfev=problem.nfev,
    )


def _scale_frequency_std(problem: _Problem, theta: FloatArray, base: int, mode: int,
                         std_log_scale: float) -> float:
    """One-sigma uncertainty of a mode frequency propagated from the scale factor."""
    h = 1e-4
    b = problem.bases[base]
    n_f = problem.n_freq
    up = problem._scaled_modal(b, math.exp(theta[n_f] + h)).omega[mode]  # noqa: SLF001
    dn = problem._scaled_modal(b, math.exp(theta[n_f] - h)).omega[mode]  # noqa: SLF001
    return float(abs(up - dn) / (2 * h) * std_log_scale)
