"""Computations of the bag analysis: FRFs, fits, model comparison, H-infinity gains, predictions.

Pure functions (no files, no plots) on the experiments of :mod:`flexarm_ros.analysis.experiments`:

* :func:`analyze_identification` — per identification run the non-parametric FRF of every
  measured channel with its variance, eqs. (21)-(28) (:func:`~flexarm_ros.ident.estimate_frf`,
  closed loop with the recorded excitation as reference), the parametric z-domain fit,
  eqs. (29)-(32) (:func:`~flexarm_ros.ident.fit_frf`, order chosen by the reduced chi-square),
  and the comparison of the measurement with the analytical beam model (sec. 2.2) and the ROM
  (sec. 2.3.2) at the run's load position, like Fig. 13/14 of the paper;
* :func:`analyze_closed_loop` — the ROM closed-loop prediction of a recorded step test
  (:func:`~flexarm_ros.control.simulate_closed_loop` with the recorded reference, additive
  torque and gains), the prediction-error indices of eq. (50) and the step figures
  (Fig. 23-25, Table 3);
* :func:`analyze_tuning` — the H-infinity admissible (kp, ki) region of the ROMs at the recorded
  load positions for ``Ms < 1.4`` (eq. 48), the largest-ki optimum (eq. 35) and the check of the
  chosen and of the recorded gains (Fig. 20/21).

Model responses are compared with the measurement in the measurement's own terms: the loop is
sampled, the input held over each sample (ZOH) and the output read at the sample instants, so a
model ``(A, B, C, D)`` is compared through ``Cd (z I - Ad)^-1 Bd + Dd z^-1`` at
``z = e^{j omega T}`` (``y[k] = Cd x[k] + Dd u[k-1]``, the timing of plant_sim).

References
----------
.. [1] J. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design - Flexible Manipulator Case Study", Appl. Sci. 11 (2021) 3689.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexarm_ros.analysis.experiments import AnalysisIssue, ClosedLoopTest, IdentificationRun
from flexarm_ros.control import (
    ControllerDesign,
    PredictionErrorIndices,
    VerificationReport,
    disturbance_response_metrics,
    prediction_error_indices,
    simulate_closed_loop,
    step_response_metrics,
    verify_controller,
)
from flexarm_ros.control import tuning as control_tuning
from flexarm_ros.control.tuning import controller_design_from_parameters
from flexarm_ros.errors import ConfigError, ControlError, FlexarmError, ModelError
from flexarm_ros.ident import FrfData, FrfEstimate, RationalFit, estimate_frf, fit_frf
from flexarm_ros.model import (
    ActuatorModel,
    ArmParameters,
    Plant,
    RomFamily,
    assemble_beam,
    beam_state_space,
    build_family,
    load_arm_parameters,
    load_plant,
    read_ros_parameters,
)
from flexarm_ros.sim.discrete import DiscretePlant

__all__ = [
    "ClosedLoopResult",
    "IdentificationResult",
    "ModeComparison",
    "Models",
    "TuningResult",
    "analyze_closed_loop",
    "analyze_identification",
    "analyze_tuning",
    "closed_loop_summary",
    "discrete_response",
    "identification_summary",
    "load_models",
    "loop_curves",
    "resonances",
    "select_fit",
    "tuning_summary",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Progress = Callable[[str], None]

#: Poles with a damping ratio below this count as resonances (the actuator's 0.7 does not).
RESONANCE_DAMPING = 0.3
#: Reduced chi-square within this factor of the best order's counts as converged.
ORDER_TOLERANCE = 1.10
#: Maximum sensitivity bound of eq. (48).
MS_BOUND = 1.4
#: ROM output names and units (the plant file's conventions).
_UNITS = {"motor_velocity": "rad/s", "arm_acceleration": "m/s^2", "torque": "N m"}


def _quiet(_: str) -> None:
    return None


# ============================================================================ models
@dataclass(frozen=True, eq=False)
class Models:
    """The models and controller configuration the analysis compares against.

    Attributes
    ----------
    arm : ArmParameters
        Arm parameters (``config/arm.yaml``).
    family : RomFamily or None
        ROM family over the load position (plant_sim's ``model.*`` parameters), None when a
        plant file is configured.
    plant_file : Plant or None
        The configured plant file (``model.plant_file`` of plant_sim), used at every position.
    default_load_position : float
        plant_sim's ``load_position`` [m].
    torque_limit : float or None
        Drive torque limit [N m] (plant_sim ``realism.torque_limit``; None = none).
    controller : dict
        ``velocity_controller`` parameters (nested, as in the YAML).
    sample_rate : float
        The controller's ``sample_rate`` [Hz].
    sources : dict of str to str
        Files read.
    """

    arm: ArmParameters
    family: RomFamily | None
    plant_file: Plant | None
    default_load_position: float
    torque_limit: float | None
    controller: Mapping[str, Any]
    sample_rate: float
    sources: Mapping[str, str]

    def rom_at(self, position: float | None) -> Plant:
        """The ROM plant at load ``position`` [m] (the plant file when one is configured)."""
        if self.plant_file is not None:
            return self.plant_file
        assert self.family is not None
        pos = self.default_load_position if position is None else float(position)
        return self.family.at(pos).plant

    def analytical_at(self, position: float | None) -> Plant:
        """The analytical beam model (eq. 44, undamped, ideal actuator) at ``position`` [m]."""
        pos = self.default_load_position if position is None else float(position)
        return beam_state_space(assemble_beam(self.arm.replace(payload_position=pos)))

    def design(self, kp: float | None = None, ki: float | None = None,
               *, sample_rate: float | None = None,
               overrides: Mapping[str, Any] | None = None) -> ControllerDesign:
        """The configured controller (eq. 47) with gains ``kp``, ``ki`` (configured if None).

        Built by :func:`flexarm_ros.control.tuning.controller_design_from_parameters` from the
        ``velocity_controller`` parameters, with ``overrides`` (flat parameter names such as
        ``notch.frequency``, e.g. recorded in the bag) applied over them; ``sample_rate`` [Hz]
        replaces the configured rate.

        Raises
        ------
        ConfigError
            If the parameters do not make a valid design.
        """
        params: Mapping[str, Any] = self.controller
        if overrides:
            flat = _flatten(self.controller)
            flat.update(overrides)
            params = flat
        design = controller_design_from_parameters(params)
        changes: dict[str, float] = {}
        if kp is not None:
            changes["kp"] = float(kp)
        if ki is not None:
            changes["ki"] = float(ki)
        if sample_rate is not None and abs(1.0 / sample_rate - design.dt) > 1e-12 * design.dt:
            changes["dt"] = 1.0 / float(sample_rate)
        try:
            return dataclasses.replace(design, **changes) if changes else design
        except ControlError as err:
            msg = f"The velocity_controller configuration does not make a valid design: {err}"
            raise ConfigError(msg) from err


def _flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested ROS parameters -> flat ``a.b`` names."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _config_file(config_dir: Path | None, name: str) -> Path:
    from flexarm_ros.cli.paths import default_config_path  # noqa: PLC0415 - no ROS import

    if config_dir is not None and (Path(config_dir) / name).is_file():
        return Path(config_dir) / name
    return default_config_path(name)


def load_models(config_dir: str | Path | None = None) -> Models:
    """Read ``arm.yaml``, ``plant_sim.yaml`` and ``velocity_controller.yaml``.

    Parameters
    ----------
    config_dir : path, optional
        Directory holding (some of) the files; the package's ``config/`` supplies the others.

    Returns
    -------
    Models

    Raises
    ------
    ConfigError, ModelError
        If a file is unreadable or the models cannot be built.
    """
    cdir = None if config_dir is None else Path(config_dir)
    sim_path = _config_file(cdir, "plant_sim.yaml")
    sim = read_ros_parameters(sim_path, "plant_sim")
    model = sim.get("model", {}) or {}
    arm_path = Path(model["arm_file"]) if model.get("arm_file") else _config_file(cdir, "arm.yaml")
    arm = load_arm_parameters(arm_path)
    sources = {"plant_sim": str(sim_path), "arm": str(arm_path)}
    family = plant = None
    if model.get("plant_file"):
        plant = load_plant(model["plant_file"])
        sources["plant_file"] = str(model["plant_file"])
    else:
        family = build_family(
            arm,
            tuple(float(p) for p in model.get("positions", (0.18, 0.185, 0.19, 0.195, 0.2))),
            n_modes=int(model.get("n_modes", 11)),
            cutoff=float(model.get("cutoff", math.inf)),
            damping=float(model.get("damping", 0.015)),
            actuator=ActuatorModel(
                bandwidth=float(model.get("actuator_bandwidth", 2 * math.pi * 800.0)),
                damping=float(model.get("actuator_damping", 0.7)),
            ),
        )
    ctrl_path = _config_file(cdir, "velocity_controller.yaml")
    controller = read_ros_parameters(ctrl_path, "velocity_controller")
    sources["velocity_controller"] = str(ctrl_path)
    limit = float((sim.get("realism", {}) or {}).get("torque_limit", math.inf))
    return Models(
        arm=arm,
        family=family,
        plant_file=plant,
        default_load_position=float(sim.get("load_position", arm.payload_position)),
        torque_limit=limit if math.isfinite(limit) and limit > 0 else None,
        controller=controller,
        sample_rate=float(controller.get("sample_rate", 5000.0)),
        sources=sources,
    )


# ============================================================================ responses
def discrete_response(plant: Plant, omega: FloatArray, sample_rate: float, *,
                      outputs: Sequence[str], input_name: str = "torque") -> ComplexArray:
    """Sampled-data response ``Cd (zI - Ad)^-1 Bd + Dd z^-1`` at ``z = e^{j omega T}``.

    Parameters
    ----------
    plant : Plant
        Continuous model.
    omega : ndarray
        Frequencies [rad/s], shape (L,), below the Nyquist frequency.
    sample_rate : float
        Sample rate [Hz] (ZOH at the input, outputs at the sample instants).
    outputs : sequence of str
        Output names (p).
    input_name : str
        Input name.

    Returns
    -------
    ndarray of complex, shape (p, L)
    """
    rows = [plant.output_index(o) for o in outputs]
    col = plant.input_index(input_name)
    sub = Plant(plant.A, plant.B[:, [col]], plant.C[rows], plant.D[np.ix_(rows, [col])])
    dp = DiscretePlant(sub, 1.0 / sample_rate)
    w = np.asarray(omega, dtype=float)
    h = dp.frequency_response(w)[:, 0, :]  # Cd (zI - Ad)^-1 Bd + Dd
    dd = dp.Dd[:, :1]
    return h - dd + dd * np.exp(-1j * w / sample_rate)[None, :]  # lock-step timing: Dd z^-1


def resonances(plant: Plant, *, max_damping: float = RESONANCE_DAMPING
               ) -> tuple[FloatArray, FloatArray]:
    """Natural frequencies [rad/s] and damping ratios of the lightly damped poles, ascending."""
    poles = plant.poles()
    up = poles[poles.imag > 1e-9 * np.maximum(1.0, np.abs(poles))]
    wn = np.abs(up)
    zeta = -up.real / wn
    keep = zeta < max_damping
    order = np.argsort(wn[keep])
    return wn[keep][order], zeta[keep][order]


# ============================================================================ identification
@dataclass(frozen=True)
class ModeComparison:
    """One fitted resonance against the nearest resonance of each model.

    Attributes
    ----------
    natural_frequency, damping : float
        Fitted [rad/s] and ratio.
    natural_frequency_std, damping_std : float
        One-sigma uncertainties of the fit (NaN if unavailable).
    rom_frequency, rom_damping : float
        Nearest ROM resonance (NaN when no ROM).
    analytical_frequency : float
        Nearest resonance of the analytical model (NaN when none).
    """

    natural_frequency: float
    damping: float
    natural_frequency_std: float
    damping_std: float
    rom_frequency: float = math.nan
    rom_damping: float = math.nan
    analytical_frequency: float = math.nan

    @property
    def rom_error(self) -> float:
        """``(omega_rom - omega_fit) / omega_fit``."""
        return (self.rom_frequency - self.natural_frequency) / self.natural_frequency

    @property
    def analytical_error(self) -> float:
        """``(omega_analytical - omega_fit) / omega_fit``."""
        return (self.analytical_frequency - self.natural_frequency) / self.natural_frequency


@dataclass(frozen=True, eq=False)
class IdentificationResult:
    """FRF, fit and model comparison of one identification run.

    Attributes
    ----------
    run : IdentificationRun
        The run.
    estimate : FrfEstimate
        Non-parametric FRF, eqs. (21)-(28).
    frf : FrfData
        The same as an FRF file record (load position, units, provenance).
    fit : RationalFit or None
        Parametric z-domain fit of the chosen order, eqs. (29)-(32).
    fit_scan : tuple of (int, float)
        Orders tried and their reduced chi-square.
    rom, analytical : Plant or None
        Models at the run's load position.
    rom_response, analytical_response, fit_response : ndarray or None
        Responses at the FRF lines, shape (p, L) (sampled-data, see the module docstring).
    curve_omega : ndarray
        Dense frequency grid for plotting [rad/s], shape (G,).
    curves : dict of str to ndarray
        ``'fit'``, ``'rom'``, ``'analytical'`` responses on ``curve_omega``, shape (p, G).
    modes : tuple of ModeComparison
        The fitted resonances with the nearest model resonances.
    rom_modes, analytical_modes : ndarray
        Model resonance frequencies in the measured band [rad/s].
    channel_errors : dict
        Per output: median relative deviation of ROM, analytical model and fit from the data.
    issues : tuple of AnalysisIssue
        What limited this run (the run's own issues first).
    """

    run: IdentificationRun
    estimate: FrfEstimate
    frf: FrfData
    fit: RationalFit | None
    fit_scan: tuple[tuple[int, float], ...]
    rom: Plant | None
    analytical: Plant | None
    rom_response: ComplexArray | None
    analytical_response: ComplexArray | None
    fit_response: ComplexArray | None
    curve_omega: FloatArray
    curves: Mapping[str, ComplexArray]
    modes: tuple[ModeComparison, ...]
    rom_modes: FloatArray
    analytical_modes: FloatArray
    channel_errors: Mapping[str, Mapping[str, float]]
    issues: tuple[AnalysisIssue, ...]


def select_fit(data: FrfEstimate | FrfData, *, orders: Sequence[int] | None = None,
               max_order: int = 31, progress: Progress = _quiet
               ) -> tuple[RationalFit | None, tuple[tuple[int, float], ...]]:
    """Fit z-domain models (one integrator) of increasing order and pick one.

    The orders ``3, 5, 7, ...`` (integrator plus pole pairs) are fitted until the reduced
    chi-square has improved by less than 10 % twice in a row; the lowest order within
    :data:`ORDER_TOLERANCE` of the best is chosen (the model explains the data to the noise
    level once the chi-square stops falling, sec. 2.4.3).

    Parameters
    ----------
    data : FrfEstimate or FrfData
        The FRF (all outputs share the poles).
    orders : sequence of int, optional
        Orders to try instead.
    max_order : int
        Highest order of the automatic scan.
    progress : callable
        Receives a line per order tried.

    Returns
    -------
    (RationalFit or None, tuple of (order, reduced chi-square))
        None when no order could be fitted.
    """
    n_lines = int(np.count_nonzero(np.all(data.valid, axis=0)))
    limit = min(max_order, max(3, n_lines - 2))
    candidates = list(orders) if orders else list(range(3, limit + 1, 2))
    fits: list[tuple[int, RationalFit]] = []
    scan: list[tuple[int, float]] = []
    stalls = 0
    for order in candidates:
        try:
            fit = fit_frf(data, order=order, domain="z", integrators=1)
        except FlexarmError as err:
            progress(f"order {order}: not fitted ({err})")
            continue
        chi2 = float(fit.reduced_chi2)
        progress(f"order {order}: reduced chi-square {chi2:.4g}")
        if fits and not orders:
            best = min(f.reduced_chi2 for _, f in fits)
            stalls = stalls + 1 if chi2 > best / ORDER_TOLERANCE else 0
        fits.append((order, fit))
        scan.append((order, chi2))
        if not orders and stalls >= 2:
            break
    finite = [(o, f) for o, f in fits if math.isfinite(f.reduced_chi2)]
    if not finite:
        return None, tuple(scan)
    best = min(f.reduced_chi2 for _, f in finite)
    chosen = next(f for o, f in finite if f.reduced_chi2 <= ORDER_TOLERANCE * best)
    return chosen, tuple(scan)


def _curve_grid(omega: FloatArray, sample_rate: float) -> FloatArray:
    lo = 0.7 * float(omega[0])
    hi = min(1.4 * float(omega[-1]), 0.98 * math.pi * sample_rate)
    return np.geomspace(lo, hi, 1500)


def _nearest(values: FloatArray, target: float) -> int | None:
    if values.size == 0:
        return None
    return int(np.argmin(np.abs(np.log(values / target))))


def analyze_identification(
    run: IdentificationRun,
    models: Models | None,
    *,
    fit_orders: Sequence[int] | None = None,
    progress: Progress = _quiet,
) -> IdentificationResult:
    """FRF with variance, parametric fit and model comparison of one run (Fig. 13/14).

    Parameters
    ----------
    run : IdentificationRun
        From :func:`~flexarm_ros.analysis.split_experiments`.
    models : Models or None
        Models to compare with (None: FRF and fit only).
    fit_orders : sequence of int, optional
        Fit orders to try (default: the automatic scan of :func:`select_fit`).
    progress : callable
        Receives progress lines.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationError
        If the FRF cannot be estimated from the run's data (e.g. a non-periodic reference).
    """
    issues = list(run.issues)
    design = run.design
    fs = design.sample_rate
    est = estimate_frf(
        run.u, run.y, design=design, reference=run.reference,
        transient_periods=run.transient_in_data, output_names=run.output_names,
        input_name="torque", sample_index=run.sample_index if run.contiguous else None,
    )
    frf = est.to_frf_data(
        load_position=run.load_position, input_unit="N m", output_units=run.output_units,
        metadata={
            "source": "flexarm analyze",
            "experiment": run.id,
            "run": run.run,
            "start_index": run.start_index,
            "injection": run.injection,
            "design_transient_periods": run.transient_periods,
            "periods_used": list(run.periods_used),
            "input_source": run.input_source,
            "load_position_source": run.load_position_source,
            "excitation": design.to_dict(),
        },
    )
    for o, name in enumerate(est.output_names):
        flagged = int(np.count_nonzero(est.flags[o]))
        if flagged > 0.5 * est.omega.size:
            issues.append(AnalysisIssue(
                "flagged_lines", f"{run.id}: {flagged} of {est.omega.size} lines of {name} are "
                "flagged (TRANSIENT / LOW_INPUT_SNR); the FRF and its fit were still computed "
                "from them.", None, run.id))
    progress(f"{run.id}: FRF of {', '.join(est.output_names)} at {est.omega.size} lines from "
             f"{est.periods} periods")
    fit, scan = select_fit(est, orders=fit_orders, progress=lambda m: progress(f"{run.id}: {m}"))
    if fit is None:
        issues.append(AnalysisIssue(
            "no_fit", f"{run.id}: no parametric model could be fitted; the FRF is reported "
            "without fit.", None, run.id))
    grid = _curve_grid(est.omega, fs)
    curves: dict[str, ComplexArray] = {}
    rom = analytical = None
    rom_resp = ana_resp = None
    if models is not None:
        try:
            rom = models.rom_at(run.load_position)
            rom_resp = discrete_response(rom, est.omega, fs, outputs=est.output_names)
            curves["rom"] = discrete_response(rom, grid, fs, outputs=est.output_names)
        except (ModelError, ValueError) as err:
            issues.append(AnalysisIssue(
                "no_model", f"{run.id}: no ROM at load position {run.load_position!r} m ({err}); "
                "the ROM comparison is left out.", None, run.id))
            rom = None
        try:
            analytical = models.analytical_at(run.load_position)
            ana_resp = discrete_response(analytical, est.omega, fs, outputs=est.output_names)
            curves["analytical"] = discrete_response(analytical, grid, fs,
                                                     outputs=est.output_names)
        except (ModelError, ValueError) as err:
            issues.append(AnalysisIssue(
                "no_model", f"{run.id}: no analytical model at load position "
                f"{run.load_position!r} m ({err}).", None, run.id))
            analytical = None
    fit_resp = None
    if fit is not None:
        fit_resp = fit.frequency_response(est.omega)
        curves["fit"] = fit.frequency_response(grid)
    band = (float(est.omega[0]), float(est.omega[-1]))

    def in_band(values: FloatArray) -> FloatArray:
        return values[(values >= band[0]) & (values <= band[1])]

    rom_w = resonances(rom)[0] if rom is not None else np.zeros(0)
    rom_z = resonances(rom)[1] if rom is not None else np.zeros(0)
    ana_w = resonances(analytical)[0] if analytical is not None else np.zeros(0)
    modes: list[ModeComparison] = []
    if fit is not None:
        m = fit.modes
        for i in np.argsort(m.natural_frequency):
            w, z = float(m.natural_frequency[i]), float(m.damping[i])
            if z >= RESONANCE_DAMPING or not band[0] <= w <= band[1] * 1.05:
                continue
            j = _nearest(rom_w, w)
            a = _nearest(ana_w, w)
            modes.append(ModeComparison(
                natural_frequency=w, damping=z,
                natural_frequency_std=float(m.natural_frequency_std[i]),
                damping_std=float(m.damping_std[i]),
                rom_frequency=float(rom_w[j]) if j is not None else math.nan,
                rom_damping=float(rom_z[j]) if j is not None else math.nan,
                analytical_frequency=float(ana_w[a]) if a is not None else math.nan,
            ))
    errors: dict[str, dict[str, float]] = {}
    for o, name in enumerate(est.output_names):
        ok = est.valid[o] & np.isfinite(est.frf[o])
        meas = est.frf[o, ok]
        row: dict[str, float] = {}
        for label, resp in (("rom", rom_resp), ("analytical", ana_resp), ("fit", fit_resp)):
            if resp is not None:
                rel = np.abs(resp[o, ok] - meas) / np.abs(meas)
                row[f"{label}_median_relative_error"] = float(np.median(rel))
        sigma = np.sqrt(est.variance[o, ok])
        row["median_relative_std"] = float(np.median(sigma / np.abs(meas)))
        errors[name] = row
    return IdentificationResult(
        run=run, estimate=est, frf=frf, fit=fit, fit_scan=scan, rom=rom, analytical=analytical,
        rom_response=rom_resp, analytical_response=ana_resp, fit_response=fit_resp,
        curve_omega=grid, curves=curves, modes=tuple(modes), rom_modes=in_band(rom_w),
        analytical_modes=in_band(ana_w), channel_errors=errors, issues=tuple(issues),
    )


# ============================================================================ closed loop
@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """ROM prediction of one closed-loop test and its prediction errors (eq. 50).

    Attributes
    ----------
    test : ClosedLoopTest
        The recorded test.
    design : ControllerDesign
        Controller used for the prediction (recorded gains, configured filters).
    rom : Plant or None
        ROM at the test's load position.
    predicted : ndarray or None
        Predicted motor velocity on the test window [rad/s], shape (n,).
    predicted_acceleration : ndarray or None
        Predicted arm acceleration [m/s^2], shape (n,).
    error : ndarray or None
        ``measured - predicted`` (NaN where the measurement is missing), shape (n,).
    indices : PredictionErrorIndices or None
        ``e_rms``, ``e_pk-pk`` of eq. (50).
    measured_metrics, predicted_metrics : dict
        Step figures (reference steps: overshoot, rise and settling time; disturbance steps:
        peak deviation, settling time, integral error), NaN where undefined.
    issues : tuple of AnalysisIssue
        What limited this test.
    """

    test: ClosedLoopTest
    design: ControllerDesign | None
    rom: Plant | None
    predicted: FloatArray | None
    predicted_acceleration: FloatArray | None
    error: FloatArray | None
    indices: PredictionErrorIndices | None
    measured_metrics: Mapping[str, float]
    predicted_metrics: Mapping[str, float]
    issues: tuple[AnalysisIssue, ...]


def _metrics(test: ClosedLoopTest, y: FloatArray, band: float | None) -> dict[str, float]:
    ok = np.isfinite(y)
    t, v = test.time[ok], y[ok]
    nan = math.nan
    try:
        if test.kind == "step_reference":
            m = step_response_metrics(t, v, step_time=test.step_time,
                                      initial_value=test.level_before,
                                      final_value=test.level_after)
            return {"overshoot": m.overshoot, "settling_time": m.settling_time,
                    "rise_time": m.rise_time, "peak_value": m.peak_value,
                    "peak_time": m.peak_time, "undershoot": m.undershoot}
        after = v[t >= test.step_time]
        peak = float(np.max(np.abs(after - test.reference_level))) if after.size else nan
        b = band if band is not None else 0.02 * peak
        if not (math.isfinite(b) and b > 0):
            return {"overshoot": nan, "settling_time": nan, "peak_deviation": peak}
        d = disturbance_response_metrics(t, v, band=b, step_time=test.step_time,
                                         setpoint=test.reference_level)
        return {"overshoot": nan, "settling_time": d.settling_time,
                "peak_deviation": d.peak_deviation, "peak_time": d.peak_time,
                "integral_error": d.integral_error,
                "integral_absolute_error": d.integral_absolute_error, "band": b}
    except ControlError:
        return {"overshoot": nan, "settling_time": nan}


def analyze_closed_loop(test: ClosedLoopTest, models: Models | None, *,
                        sample_rate: float) -> ClosedLoopResult:
    """Predict a recorded step test with the ROM closed loop and compare (Fig. 23-25, Table 3).

    The loop is :func:`~flexarm_ros.control.simulate_closed_loop` with the recorded reference and
    additive torque, the recorded gains and the configured filters, clamps and anti-windup, and
    the drive torque limit. With ``initial_state='equilibrium'`` it runs in deviations from the
    levels before the step (the clamps shifted by the equilibrium output ``-d0``) and the
    reference level is added back to the predicted velocity.

    Parameters
    ----------
    test : ClosedLoopTest
        From :func:`~flexarm_ros.analysis.split_experiments`.
    models : Models or None
        ROM and controller configuration (None: measured figures only).
    sample_rate : float
        Loop rate [Hz].

    Returns
    -------
    ClosedLoopResult
    """
    issues = list(test.issues)
    measured_metrics = _metrics(test, test.measured, None)
    band = measured_metrics.get("band")
    empty = ClosedLoopResult(test, None, None, None, None, None, None, measured_metrics, {},
                             tuple(issues))
    if models is None:
        return empty
    try:
        design = models.design(test.kp, test.ki, sample_rate=sample_rate,
                               overrides=test.controller_parameters)
        rom = models.rom_at(test.load_position)
    except (ConfigError, ModelError, ValueError) as err:
        issues.append(AnalysisIssue(
            "no_prediction", f"{test.id}: no ROM prediction ({err}).", None, test.id))
        return ClosedLoopResult(test, None, None, None, None, None, None, measured_metrics, {},
                                tuple(issues))
    sim_design = design
    if test.initial_state == "equilibrium" and test.disturbance_level != 0.0:
        u0 = -test.disturbance_level
        sim_design = ControllerDesign(**{
            **{f: getattr(design, f) for f in design.__dataclass_fields__},
            "u_clamp_min": design.u_clamp_min - u0, "u_clamp_max": design.u_clamp_max - u0})
    limit = models.torque_limit
    try:
        resp = simulate_closed_loop(rom, sim_design, test.sim_reference,
                                    torque=test.sim_disturbance, torque_limit=limit)
    except ControlError as err:
        issues.append(AnalysisIssue(
            "no_prediction", f"{test.id}: the ROM closed loop could not be simulated ({err}).",
            None, test.id))
        return ClosedLoopResult(test, design, rom, None, None, None, None, measured_metrics, {},
                                tuple(issues))
    n = test.time.size
    offset = test.reference_level if test.initial_state == "equilibrium" else 0.0
    predicted = resp.measurement[-n:] + offset
    accel = resp.output("arm_acceleration")[-n:] if "arm_acceleration" in rom.output_names else (
        None)
    ok = np.isfinite(test.measured)
    error = np.where(ok, test.measured - predicted, np.nan)
    indices = None
    if np.count_nonzero(ok):
        indices = prediction_error_indices(test.measured[ok], predicted[ok])  # eq. (50)
    predicted_metrics = _metrics(test, predicted, band)
    return ClosedLoopResult(test, design, rom, predicted, accel, error, indices,
                            measured_metrics, predicted_metrics, tuple(issues))


# ============================================================================ tuning
@dataclass(frozen=True, eq=False)
class TuningResult:
    """H-infinity region, chosen gains and checks for the recorded load positions (Fig. 20/21).

    Attributes
    ----------
    positions : tuple of float
        Load positions [m] of the plants.
    plant_names : tuple of str
        Labels (``190 mm``).
    plants : tuple of Plant
        ROMs at the positions.
    design : ControllerDesign
        The controller with the chosen gains (the recorded filters).
    ms_bound : float
        The bound of eq. (48).
    result : flexarm_ros.control.tuning.TuningResult
        The tuner's result (:func:`flexarm_ros.control.tuning.tune`, discrete loop): optimum,
        verification, region, discrete checks.
    recorded : VerificationReport or None
        The verification of the recorded gains on the same problem.
    recorded_gains : tuple of (float, float) or None
        ``(kp, ki)`` in force in the bag (the last recorded).
    elapsed : float
        Computation time [s].
    """

    positions: tuple[float, ...]
    plant_names: tuple[str, ...]
    plants: tuple[Plant, ...]
    design: ControllerDesign
    ms_bound: float
    result: control_tuning.TuningResult
    recorded: VerificationReport | None
    recorded_gains: tuple[float, float] | None
    elapsed: float = 0.0

    @property
    def optimum(self) -> Any:  # noqa: ANN401 - flexarm_ros.control.Optimum
        """The optimum (eq. 35), frequencies physical."""
        return self.result.optimum

    @property
    def region(self) -> Any:  # noqa: ANN401 - RegionResult or None
        """The admissible region on a kp grid (Fig. 20), or None."""
        return self.result.region

    def ms(self, report: VerificationReport | None = None) -> dict[str, float]:
        """``max |S|`` per plant of a verification report (the optimum's by default)."""
        rep = self.result.verification if report is None else report
        if rep is None:
            return {}
        return {n.plant: float(n.norm) for n in rep.norms if n.kind == "S"}


def analyze_tuning(
    positions: Sequence[float],
    models: Models,
    *,
    ms_bound: float = MS_BOUND,
    recorded_gains: tuple[float, float] | None = None,
    sample_rate: float | None = None,
    region: bool = True,
) -> TuningResult:
    """H-infinity admissible region and largest-ki gains for the ROMs at ``positions``.

    Implements the design problem (48) of [1] with the controller (47) through
    :func:`flexarm_ros.control.tuning.tune` (discrete loop at the loop rate, the configured
    notch and low-pass as the fixed part, the ROM ``torque -> motor_velocity`` at each recorded
    load position as the plant set of eq. (46)); the recorded gains are verified on the same
    problem.

    Parameters
    ----------
    positions : sequence of float
        Load positions [m] (at least one).
    models : Models
        ROM family and controller configuration.
    ms_bound : float
        ``Ms`` bound of eq. (48).
    recorded_gains : (float, float), optional
        Gains in force in the bag, checked as well.
    sample_rate : float, optional
        Loop rate [Hz]; the configured one by default.
    region : bool
        Also compute the region on a kp grid (for Fig. 20).

    Returns
    -------
    TuningResult

    Raises
    ------
    ControlError, ModelError
        If the problem cannot be posed (e.g. a position outside the family).
    """
    began = time.monotonic()
    pos = tuple(sorted({round(float(p), 9) for p in positions}))
    if not pos:
        msg = "analyze_tuning needs at least one load position, got none."
        raise ControlError(msg)
    base = models.design(sample_rate=sample_rate)
    plants = tuple(models.rom_at(p) for p in pos)
    names = tuple(f"{1000 * p:.4g} mm" for p in pos)
    result = control_tuning.tune(plants, (f"S:{ms_bound:g}",), design=base, plant_names=names,
                                 region=region, n_kp=121)
    recorded = None
    if recorded_gains is not None:
        prob = result.problem
        recorded = verify_controller(
            prob.plants, prob.constraints, recorded_gains[0], recorded_gains[1],
            fixed=prob.fixed, integrator_response=prob.integrator_response,
            plant_names=prob.plant_names, output_name=prob.output_name,
            input_name=prob.input_name)
    design = base.with_gains(max(result.kp, 0.0), max(result.ki, 0.0))
    return TuningResult(pos, result.plant_names, plants, design, float(ms_bound), result,
                        recorded, recorded_gains, time.monotonic() - began)


def loop_curves(tuning: TuningResult, *, kp: float | None = None, ki: float | None = None
                ) -> dict[str, tuple[FloatArray, ComplexArray, ComplexArray]]:
    """Open loop ``L = C P`` and sensitivity ``S = 1/(1 + L)`` per plant (Fig. 21).

    The discrete loop of :func:`flexarm_ros.control.tuning.loop_curves` at physical
    frequencies up to the Nyquist frequency.

    Returns
    -------
    dict of str to (ndarray, ndarray, ndarray)
        Plant name -> (omega [rad/s], L, S).
    """
    curves = control_tuning.loop_curves(tuning.result, kp=kp, ki=ki)
    return {c.name: (c.omega, c.loop, c.sensitivity) for c in curves}


# ============================================================================ JSON summaries
def _f(value: Any) -> float | None:  # noqa: ANN401 - numbers of any numpy type
    """A finite float, or None (JSON has no NaN)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def identification_summary(result: IdentificationResult) -> dict[str, Any]:
    """The ``experiments[]`` entry of an identification run (``analysis.json`` schema).

    Keys: ``id``, ``type`` (``identification``), ``load_position`` [m],
    ``load_position_source``, ``t_start``/``t_end`` [s], ``run``, ``injection``,
    ``sample_rate`` [Hz], ``period_samples``, ``lines``, ``band`` [rad/s], ``periods_used``,
    ``transient_periods``, ``channels`` (name, unit, flagged lines, median relative std and
    model errors), ``fit`` (``order``, ``domain``, ``reduced_chi2``, ``orders_tried``,
    ``modes``: ``natural_frequency`` [rad/s], ``natural_frequency_hz``, ``damping`` and their
    ``_std``, the nearest ``rom_frequency``/``analytical_frequency`` and relative errors),
    ``rom_modes``/``analytical_modes`` [rad/s] in the band, ``issues``.
    """
    run, est, fit = result.run, result.estimate, result.fit
    channels = []
    for o, name in enumerate(est.output_names):
        entry = {"name": name, "unit": run.output_units[o],
                 "flagged_lines": int(np.count_nonzero(est.flags[o]))}
        entry.update({k: _f(v) for k, v in result.channel_errors.get(name, {}).items()})
        channels.append(entry)
    fit_entry: dict[str, Any] | None = None
    if fit is not None:
        fit_entry = {
            "order": int(fit.order),
            "domain": fit.domain,
            "integrators": int(fit.integrators),
            "reduced_chi2": _f(fit.reduced_chi2),
            "refined": bool(fit.refined),
            "orders_tried": [{"order": o, "reduced_chi2": _f(c)} for o, c in result.fit_scan],
            "modes": [{
                "natural_frequency": _f(m.natural_frequency),
                "natural_frequency_hz": _f(m.natural_frequency / (2 * math.pi)),
                "natural_frequency_std": _f(m.natural_frequency_std),
                "damping": _f(m.damping),
                "damping_std": _f(m.damping_std),
                "rom_frequency": _f(m.rom_frequency),
                "rom_damping": _f(m.rom_damping),
                "rom_relative_error": _f(m.rom_error),
                "analytical_frequency": _f(m.analytical_frequency),
                "analytical_relative_error": _f(m.analytical_error),
            } for m in result.modes],
            "all_poles": [{"natural_frequency": _f(w), "damping": _f(z)} for w, z in zip(
                fit.modes.natural_frequency, fit.modes.damping, strict=True)],
        }
    return {
        "id": run.id,
        "type": "identification",
        "load_position": _f(run.load_position),
        "load_position_source": run.load_position_source,
        "t_start": _f(run.t_start),
        "t_end": _f(run.t_end),
        "run": run.run,
        "injection": run.injection,
        "sample_rate": _f(est.sample_rate),
        "period_samples": int(est.period_samples),
        "lines": int(est.omega.size),
        "band": [_f(est.omega[0]), _f(est.omega[-1])],
        "periods_used": list(run.periods_used),
        "periods_averaged": int(est.periods),
        "transient_periods": int(run.transient_periods),
        "input_source": run.input_source,
        "channels": channels,
        "fit": fit_entry,
        "rom_modes": [_f(w) for w in result.rom_modes],
        "analytical_modes": [_f(w) for w in result.analytical_modes],
        "issues": [i.to_dict() for i in result.issues],
    }


def closed_loop_summary(result: ClosedLoopResult) -> dict[str, Any]:
    """The ``experiments[]`` entry of a closed-loop test (``analysis.json`` schema).

    Keys: ``id``, ``type`` (``step_reference`` | ``step_disturbance``), ``load_position``,
    ``step_time`` [s], ``amplitude`` [rad/s or N m], ``level_before``, ``kp``, ``ki``,
    ``initial_state``, ``duration`` [s], ``e_rms``, ``e_pk_pk`` (eq. 50, measured - predicted,
    rad/s; null without prediction), ``overshoot`` (fraction; null for disturbance steps),
    ``settling_time`` [s] (null if not settled in the window), ``measured``/``predicted`` (all
    step figures), ``issues``.
    """
    test = result.test
    idx = result.indices
    m = result.measured_metrics
    return {
        "id": test.id,
        "type": test.kind,
        "load_position": _f(test.load_position),
        "load_position_source": test.load_position_source,
        "step_time": _f(test.step_time),
        "amplitude": _f(test.amplitude),
        "level_before": _f(test.level_before),
        "reference_level": _f(test.reference_level),
        "kp": _f(test.kp),
        "ki": _f(test.ki),
        "initial_state": test.initial_state,
        "duration": _f(test.time[-1] - test.step_time),
        "samples": int(test.time.size),
        "measured_source": test.measured_source,
        "e_rms": None if idx is None else _f(idx.rms),
        "e_pk_pk": None if idx is None else _f(idx.peak_to_peak),
        "overshoot": _f(m.get("overshoot")),
        "settling_time": _f(m.get("settling_time")),
        "measured": {k: _f(v) for k, v in m.items()},
        "predicted": {k: _f(v) for k, v in result.predicted_metrics.items()},
        "issues": [i.to_dict() for i in result.issues],
    }


def tuning_summary(tuning: TuningResult) -> dict[str, Any]:
    """The ``tuning`` entry (``analysis.json`` schema).

    Keys: ``kp``, ``ki`` (largest-ki optimum, eq. 35), ``feasible`` (region non-empty and the
    optimum verified), ``applicable`` (also the discrete checks passed), ``reason``,
    ``ms_bound``, ``ms`` (plant name -> max |S| at the optimum), ``plants`` (name,
    load_position, ms, ms_recorded), ``recorded`` (kp, ki, feasible, ms) or null,
    ``binding_plant``, ``binding_frequency`` [rad/s], ``fixed`` (the filters of eq. 47),
    ``method``, ``elapsed`` [s], ``tuner`` (the full :meth:`TuningResult.to_dict` of
    :mod:`flexarm_ros.control.tuning`).
    """
    res = tuning.result
    opt = res.optimum
    ms = tuning.ms()
    rec = tuning.ms(tuning.recorded) if tuning.recorded is not None else {}
    return {
        "method": "H-infinity region of the ROMs at the recorded load positions, discrete "
                  "loop (flexarm_ros.control.tuning.tune, eq. 47-48), largest ki (eq. 35)",
        "ms_bound": tuning.ms_bound,
        "kp": _f(res.kp),
        "ki": _f(res.ki),
        "feasible": bool(res.feasible and res.verified),
        "applicable": bool(res.applicable),
        "reason": res.reason,
        "ms": {k: _f(v) for k, v in ms.items()},
        "plants": [{"name": n, "load_position": _f(p), "ms": _f(ms.get(n)),
                    "ms_recorded": _f(rec.get(n))}
                   for n, p in zip(tuning.plant_names, tuning.positions, strict=True)],
        "binding_plant": opt.binding_plant,
        "binding_frequency": _f(opt.binding_frequency),
        "recorded": None if tuning.recorded_gains is None else {
            "kp": _f(tuning.recorded_gains[0]), "ki": _f(tuning.recorded_gains[1]),
            "feasible": None if tuning.recorded is None else bool(tuning.recorded.feasible),
            "ms": {k: _f(v) for k, v in rec.items()}},
        "fixed": res.fixed,
        "region_empty": None if res.region is None else bool(res.region.is_empty),
        "elapsed": _f(tuning.elapsed),
        "tuner": res.to_dict(),
    }
