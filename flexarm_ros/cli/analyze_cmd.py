"""``flexarm analyze`` and ``flexarm calibrate``: the offline analysis of a bag, the model update.

``flexarm analyze BAG --out DIR [--config-dir DIR] [--fit-order N ...] [--ms 1.4] [--no-tuning]``
    From the bag alone (the excitation design travels in it): per identification run the FRF of
    every measured channel with its 95 % band, the parametric fit and the comparison with the
    analytical model and the ROM at the run's load position (Fig. 13/14); the H-infinity region
    and chosen gains for the recorded load positions (Fig. 20/21); per closed-loop step test the
    ROM prediction of the same experiment and the prediction-error indices of eq. (50)
    (Fig. 23-25, Table 3). Writes into DIR::

        analysis.json          the numbers (schema below)
        report.html            one self-contained report (figures embedded) linking the rest
        experiments.csv        one row per experiment
        <id>_frf.npz           FRF file of an identification run (flexarm_ros.io.frf_file)
        <id>_frf.csv           its lines: measured FRF, std, flags, fit, ROM, analytical
        <id>_frf.png           Bode plot (Fig. 13/14 style)
        <id>.csv, <id>.png     closed-loop test: measured, predicted, error (Fig. 23-25 style)
        tuning_region.png, tuning_sensitivity.png   Fig. 20 / Fig. 21 style

    ``analysis.json``: ``format`` (``flexarm_ros.analysis``), ``version`` (1), ``bag``,
    ``created``, ``analysed`` (bool), ``sample_rate`` [Hz], ``experiments`` (list; every entry
    has ``id``, ``type`` = ``identification`` | ``step_reference`` | ``step_disturbance``,
    ``load_position`` [m], ``issues``; identification runs ``frf_file``, ``fit`` {``order``,
    ``reduced_chi2``, ``modes``: [{``natural_frequency`` [rad/s], ``damping``, ``_std``, ROM and
    analytical counterparts}]}, ``channels``; closed-loop tests ``e_rms``, ``e_pk_pk`` [rad/s],
    ``overshoot`` (fraction, null for disturbance steps), ``settling_time`` [s], ``measured``,
    ``predicted``), ``tuning`` {``kp``, ``ki``, ``feasible``, ``ms`` (plant -> max |S|),
    ``plants``, ``recorded``} or null, ``issues`` (every problem: ``kind``, ``message``,
    ``topic``, ``experiment``, ``source``), ``files``, ``config``.

    Exit code 0 when at least one experiment was analysed (problems are reported, not fatal);
    when nothing could be (the report is still written), one ``ERROR: ...`` sentence and 2 (1
    when the bag cannot be read at all); 2 with one ``ERROR: ...`` sentence when a plant file
    named in the configuration cannot be read.

``flexarm calibrate --frf FILE [--frf FILE ...] [--plant ROM.npz | --family] --out DIR
[--modes N] [--scale stiffness|mass] [--config-dir DIR] [--domain z|s]``
    Update the ROM (a plant file, or the configured family at each FRF's load position) so that
    it matches the FRFs in the weighted least-squares sense (sec. 3.3-3.5): the frequencies and
    damping ratios of the lowest N flexible modes, or one stiffness / mass factor of the
    analytical model and the damping ratios. Prints the changes with one-sigma uncertainties and
    writes ``calibration.json``, ``calibration.png``, ``calibrated_plant[_<mm>mm].npz`` and
    ``calibrated_modal[_<mm>mm].npz``.

Both print progress lines ``[analyze] <elapsed> s ...`` / ``[calibrate] ...``.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_ros.errors import FlexarmError, PlantFileError

__all__ = ["add_parser", "analyze_bag", "calibrate_files", "run_analyze", "run_calibrate"]

Progress = Callable[[str], None]


# ============================================================================ analyze
class _Reporter:
    """Progress lines with elapsed time, and the issue list (each printed once)."""

    def __init__(self, tag: str, progress: Progress | None) -> None:
        self.tag = tag
        self.progress = progress or (lambda _m: None)
        self.t0 = time.monotonic()
        self.issues: list[dict[str, Any]] = []
        self._seen: set[tuple[str, str]] = set()

    def say(self, message: str) -> None:
        self.progress(f"[{self.tag}] {time.monotonic() - self.t0:6.1f} s  {message}")

    def issue(self, item: Any) -> None:  # noqa: ANN401 - AnalysisIssue
        entry = item.to_dict() if hasattr(item, "to_dict") else dict(item)
        key = (entry["kind"], entry["message"])
        if key in self._seen:
            return
        self._seen.add(key)
        self.issues.append(entry)
        self.say(f"PROBLEM ({entry['kind']}): {entry['message']}")


def _clean(value: Any) -> Any:  # noqa: ANN401 - JSON content
    """Non-finite floats -> None and NumPy scalars/arrays -> Python, recursively."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_json(path: Path, data: Any) -> Path:  # noqa: ANN401
    path.write_text(json.dumps(_clean(data), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")
    return path


def _frf_csv(path: Path, result: Any) -> Path:  # noqa: ANN401 - IdentificationResult
    est = result.estimate
    cols: dict[str, np.ndarray] = {"omega_rad_s": est.omega,
                                   "frequency_hz": est.omega / (2 * math.pi)}
    for o, name in enumerate(est.output_names):
        cols[f"{name}_re"] = est.frf[o].real
        cols[f"{name}_im"] = est.frf[o].imag
        cols[f"{name}_magnitude"] = np.abs(est.frf[o])
        cols[f"{name}_phase_deg"] = np.degrees(np.angle(est.frf[o]))
        cols[f"{name}_std"] = np.sqrt(est.variance[o])
        cols[f"{name}_flags"] = est.flags[o]
        for label, resp in (("fit", result.fit_response), ("rom", result.rom_response),
                            ("analytical", result.analytical_response)):
            if resp is not None:
                cols[f"{name}_{label}_re"] = resp[o].real
                cols[f"{name}_{label}_im"] = resp[o].imag
    return _csv(path, cols)


def _csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = list(cols)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        for row in zip(*(np.asarray(cols[n]).tolist() for n in names), strict=True):
            writer.writerow(["" if isinstance(v, float) and not math.isfinite(v) else
                             (repr(v) if isinstance(v, float) else v) for v in row])
    return path


def _test_csv(path: Path, result: Any) -> Path:  # noqa: ANN401 - ClosedLoopResult
    test = result.test
    nan = np.full(test.time.size, np.nan)
    cols = {
        "time_s": test.time, "sample": test.index, "reference_rad_s": test.reference,
        "additive_torque_n_m": test.disturbance, "measured_velocity_rad_s": test.measured,
        "predicted_velocity_rad_s": nan if result.predicted is None else result.predicted,
        "error_rad_s": nan if result.error is None else result.error,
        "measured_acceleration_m_s2": (nan if test.measured_acceleration is None
                                       else test.measured_acceleration),
        "predicted_acceleration_m_s2": (nan if result.predicted_acceleration is None
                                        else result.predicted_acceleration),
    }
    return _csv(path, cols)


def _recorded_gains(exps: Any) -> tuple[float, float] | None:  # noqa: ANN401 - Experiments
    state = exps.signals.state
    if state is None or not (state.has("kp") and state.has("ki")):
        return None
    kp = state.values["kp"][np.isfinite(state.values["kp"])]
    ki = state.values["ki"][np.isfinite(state.values["ki"])]
    if not kp.size or not ki.size:
        return None
    return float(kp[-1]), float(ki[-1])


def analyze_bag(
    bag_path: str | Path,
    out_dir: str | Path,
    *,
    config_dir: str | Path | None = None,
    progress: Progress | None = print,
    fit_orders: Sequence[int] | None = None,
    ms_bound: float = 1.4,
    tuning: bool = True,
) -> dict[str, Any]:
    """Analyse a bag and write the figures, numbers and report into ``out_dir``.

    Parameters
    ----------
    bag_path : path
        Bag directory (or a bare ``.mcap``/``.db3``); read without modifying it.
    out_dir : path
        Output directory (created).
    config_dir : path, optional
        Directory with ``arm.yaml``, ``plant_sim.yaml``, ``velocity_controller.yaml`` (the
        package's ``config/`` fills in the rest).
    progress : callable or None
        Receives the progress and problem lines (``print`` by default).
    fit_orders : sequence of int, optional
        Fit orders to try instead of the automatic scan.
    ms_bound : float
        Maximum sensitivity bound of eq. (48).
    tuning : bool
        Compute the H-infinity region and gains.

    Returns
    -------
    dict
        The ``analysis.json`` content (see the module docstring); ``analysed`` tells whether
        anything was analysed, ``error`` holds the reason when nothing was.

    Raises
    ------
    PlantFileError
        If the configuration names a plant file (``model.plant_file``) that cannot be read;
        checked before the bag is read (``flexarm analyze`` exits with code 2).
    """
    from flexarm_ros.analysis import (  # noqa: PLC0415 - keep ``flexarm --help`` fast
        AnalysisIssue,
        analyze_closed_loop,
        analyze_identification,
        analyze_tuning,
        closed_loop_summary,
        identification_summary,
        load_models,
        split_experiments,
        tuning_summary,
    )
    from flexarm_ros.cli import html_report, plots  # noqa: PLC0415
    from flexarm_ros.io import read_bag, save_frf  # noqa: PLC0415

    rep = _Reporter("analyze", progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "format": "flexarm_ros.analysis", "version": 1, "bag": str(bag_path),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "analysed": False, "sample_rate": None, "experiments": [], "tuning": None,
        "issues": rep.issues, "files": [], "config": {},
    }
    files: list[str] = summary["files"]

    def finish(error: str | None = None) -> dict[str, Any]:
        if error:
            summary["error"] = error
        rows = []
        for e in summary["experiments"]:
            modes = (e.get("fit") or {}).get("modes", []) if e["type"] == "identification" else []
            rows.append({
                "id": e["id"], "type": e["type"], "load_position_m": e.get("load_position"),
                "first_resonance_rad_s": modes[0]["natural_frequency"] if modes else None,
                "second_resonance_rad_s": (modes[1]["natural_frequency"] if len(modes) > 1
                                           else None),
                "e_rms_rad_s": e.get("e_rms"), "e_pk_pk_rad_s": e.get("e_pk_pk"),
                "overshoot": e.get("overshoot"), "settling_time_s": e.get("settling_time"),
                "issues": len(e.get("issues", []))})
        if rows:
            _csv(out / "experiments.csv", {k: np.array([r[k] if r[k] is not None else np.nan
                                                        for r in rows], dtype=object)
                                           for k in rows[0]})
            files.append("experiments.csv")
        files.extend(["analysis.json", "report.html"])
        _write_json(out / "analysis.json", summary)
        html_report.write_report(summary, out)
        rep.say(f"wrote {out / 'analysis.json'} and {out / 'report.html'}")
        return summary

    try:  # before the bag: a plant file named in the configuration that is unreadable is an
        models = load_models(config_dir)  # input error (exit 2), not a missing model
        summary["config"] = dict(models.sources)
    except PlantFileError:
        raise
    except FlexarmError as err:
        models = None
        rep.issue(AnalysisIssue("no_model", f"The models could not be built ({err}); the "
                                "FRFs are reported without model comparison, prediction or "
                                "tuning."))
    rep.say(f"reading {bag_path}")
    try:
        bag = read_bag(bag_path, repair=False)
    except FlexarmError as err:
        rep.issue({"kind": "unreadable", "message": f"The bag cannot be read: {err}",
                   "topic": None, "experiment": None, "source": "bag"})
        return finish(f"the bag cannot be read: {err}")
    n_msg = sum(t.count for t in bag.topics.values())
    rep.say(f"read {len(bag.topics)} topics, {n_msg} messages ({bag.storage})")
    try:
        exps = split_experiments(
            bag, default_load_position=None if models is None else models.default_load_position)
    except FlexarmError as err:
        for i in bag.issues:
            rep.issue({"kind": i.kind, "message": i.message, "topic": i.topic,
                       "experiment": None, "source": "bag"})
        rep.issue(AnalysisIssue("no_signals", f"Nothing to analyse: {err}"))
        return finish(f"nothing could be analysed: {err}")
    fs = exps.signals.sample_rate
    summary["sample_rate"] = fs
    for issue in exps.issues:
        rep.issue(issue)
    rep.say(f"found {len(exps.identification)} identification run(s) and "
            f"{len(exps.closed_loop)} closed-loop test(s) at {fs:g} Hz")
    analysed = 0
    for run in exps.identification:
        rep.say(f"{run.id}: estimating the FRF ({len(run.periods_used)} periods of "
                f"{run.design.period_samples} samples, outputs {', '.join(run.output_names)})")
        try:
            result = analyze_identification(run, models, fit_orders=fit_orders,
                                            progress=rep.say)
        except FlexarmError as err:
            rep.issue(AnalysisIssue("run_not_analysed", f"{run.id}: the FRF could not be "
                                    f"estimated ({err}).", None, run.id))
            continue
        for issue in result.issues:
            rep.issue(issue)
        entry = identification_summary(result)
        frf_name = f"{run.id}_frf.npz"
        save_frf(out / frf_name, result.frf)
        _frf_csv(out / f"{run.id}_frf.csv", result)
        plots.plot_frf(result, out / f"{run.id}_frf.png")
        entry.update({"frf_file": frf_name, "csv": f"{run.id}_frf.csv",
                      "figure": f"{run.id}_frf.png"})
        files.extend([frf_name, f"{run.id}_frf.csv", f"{run.id}_frf.png"])
        summary["experiments"].append(entry)
        analysed += 1
        modes = ", ".join(f"{m.natural_frequency:.2f} rad/s (zeta {m.damping:.4f})"
                          for m in result.modes[:3])
        rep.say(f"{run.id}: fit order {result.fit.order if result.fit else '-'}; "
                f"resonances {modes or 'none'}")
    for test in exps.closed_loop:
        rep.say(f"{test.id}: {test.kind} at t = {test.step_time:.4g} s, simulating the ROM loop")
        result = analyze_closed_loop(test, models, sample_rate=fs)
        for issue in result.issues:
            rep.issue(issue)
        entry = closed_loop_summary(result)
        _test_csv(out / f"{test.id}.csv", result)
        plots.plot_closed_loop(result, out / f"{test.id}.png")
        entry.update({"csv": f"{test.id}.csv", "figure": f"{test.id}.png"})
        files.extend([f"{test.id}.csv", f"{test.id}.png"])
        summary["experiments"].append(entry)
        analysed += 1
        if result.indices is not None:
            rep.say(f"{test.id}: e_rms = {result.indices.rms:.4g} rad/s, e_pk-pk = "
                    f"{result.indices.peak_to_peak:.4g} rad/s")
    summary["experiments"].sort(key=lambda e: (e.get("t_start") or e.get("step_time") or 0.0))
    if tuning and models is not None:
        positions = exps.load_positions
        if models.family is not None:
            lo, hi = models.family.range
            outside = [p for p in positions if not lo - 1e-12 <= p <= hi + 1e-12]
            if outside:
                rep.issue(AnalysisIssue(
                    "load_position_outside", f"Load position(s) {outside!r} m lie outside the "
                    f"ROM family's range [{lo:g}, {hi:g}] m; the H-infinity region is computed "
                    "for the others."))
                positions = tuple(p for p in positions if p not in outside)
        if not positions:
            rep.issue(AnalysisIssue("no_load_position", "No load position is recorded; the "
                                    "H-infinity region was not computed."))
        else:
            gains = _recorded_gains(exps)
            where = ", ".join(f"{p:g}" for p in positions)
            rep.say(f"H-infinity region for load positions {where} m (Ms < {ms_bound:g})")
            try:
                tun = analyze_tuning(positions, models, ms_bound=ms_bound, recorded_gains=gains,
                                     sample_rate=fs)
            except FlexarmError as err:
                rep.issue(AnalysisIssue("no_tuning", f"The H-infinity region could not be "
                                        f"computed ({err})."))
            else:
                entry = tuning_summary(tun)
                plots.plot_region(tun, out / "tuning_region.png")
                plots.plot_sensitivity(tun, out / "tuning_sensitivity.png")
                entry["figures"] = ["tuning_region.png", "tuning_sensitivity.png"]
                files.extend(entry["figures"])
                summary["tuning"] = entry
                rep.say(f"tuning: kp = {tun.result.kp:.5g}, ki = {tun.result.ki:.5g}, "
                        f"feasible {entry['feasible']}, max |S| "
                        + ", ".join(f"{k} {v:.4f}" for k, v in tun.ms().items()))
                if not tun.result.applicable and tun.result.reason:
                    rep.issue(AnalysisIssue("tuning_not_applicable", "The tuned gains are not "
                                            f"applicable: {tun.result.reason}"))
    summary["analysed"] = analysed > 0
    if not analysed:
        reasons = [i["message"] for i in rep.issues
                   if i["kind"] in ("missing_topic", "no_design", "run_not_analysed",
                                    "no_experiment", "unreadable", "no_signals")]
        because = "; ".join(r.rstrip(".") for r in reasons)
        return finish("nothing could be analysed: no identification run or closed-loop test "
                      "was found" + (f" ({because})" if because else "") + ".")
    return finish()


def run_analyze(args: argparse.Namespace) -> int:
    """Run ``flexarm analyze``; returns 0 when something was analysed.

    Otherwise one ``ERROR: ...`` sentence on stderr and 1 when the bag cannot be read (a
    missing path or unreadable files), 2 when it was read but holds nothing to analyse.
    """
    summary = analyze_bag(args.bag, args.out, config_dir=args.config_dir,
                          fit_orders=args.fit_order, ms_bound=args.ms, tuning=not args.no_tuning)
    n = len(summary["issues"])
    if not summary["analysed"]:
        error = str(summary.get("error", "nothing could be analysed")).rstrip(".")
        print(f"ERROR: {error}; see {Path(args.out) / 'report.html'}.", file=sys.stderr)
        unreadable = any(i["kind"] == "unreadable" for i in summary["issues"])
        return 1 if unreadable else 2
    print(f"[analyze] {len(summary['experiments'])} experiment(s) analysed, {n} problem(s) "
          f"reported; open {Path(args.out) / 'report.html'}")
    return 0


# ============================================================================ calibrate
def calibrate_files(
    frf_paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    plant: str | Path | None = None,
    config_dir: str | Path | None = None,
    modes: int | None = None,
    scale: str | None = None,
    domain: str = "z",
    progress: Progress | None = print,
) -> dict[str, Any]:
    """Calibrate a ROM against FRF files and write the updated ROM (``flexarm calibrate``).

    Parameters
    ----------
    frf_paths : sequence of path
        FRF files (:func:`~flexarm_ros.io.load_frf`).
    out_dir : path
        Output directory.
    plant : path, optional
        ROM plant file to update; the configured family otherwise.
    config_dir : path, optional
        Configuration directory (family, arm parameters).
    modes : int, optional
        Number of lowest flexible modes to calibrate (default: those in the measured band).
    scale : {'stiffness', 'mass'}, optional
        Calibrate an analytical-model factor instead of per-mode frequencies.
    domain : {'z', 's'}
        Sampled-data or continuous comparison.
    progress : callable or None
        Receives progress lines.

    Returns
    -------
    dict
        The ``calibration.json`` content: the result summary and the files written.
    """
    from flexarm_ros.analysis import calibrate, load_models, rom_from_plant  # noqa: PLC0415
    from flexarm_ros.cli import plots  # noqa: PLC0415
    from flexarm_ros.io import load_frf  # noqa: PLC0415
    from flexarm_ros.model import load_plant, save_modal_data, save_plant  # noqa: PLC0415

    rep = _Reporter("calibrate", progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frfs = [load_frf(p) for p in frf_paths]
    rep.say(f"read {len(frfs)} FRF file(s): " + ", ".join(
        f"{Path(p).name} ({f.omega.size} lines, load position "
        f"{'unknown' if f.load_position is None else f'{f.load_position:g} m'})"
        for p, f in zip(frf_paths, frfs, strict=True)))
    rom = family = arm = None
    if plant is not None:
        rom = rom_from_plant(load_plant(plant))
        source = str(plant)
    else:
        models = load_models(config_dir)
        if models.family is None:
            msg = ("The configuration uses a plant file, not a ROM family; pass --plant "
                   f"{models.sources.get('plant_file')!r} instead of --family.")
            raise FlexarmError(msg)
        family, arm = models.family, models.arm
        source = f"family ({models.sources['plant_sim']})"
    rep.say(f"model: {source}; calibrating "
            + (f"the {scale} scale and damping" if scale else "mode frequencies and damping"))
    result = calibrate(frfs, rom=rom, family=family, arm=arm, modes=modes, scale=scale,
                       domain=domain)  # type: ignore[arg-type]
    rep.say(f"done: reduced chi-square {result.initial_reduced_chi2:.4g} -> "
            f"{result.reduced_chi2:.4g} ({result.nfev} model evaluations, {result.message})")
    written = []
    for position, new in zip(result.positions, result.roms, strict=True):
        suffix = "" if len(result.roms) == 1 or position is None else (
            f"_{1000 * position:.4g}mm")
        new.plant.metadata["calibration"] = {
            "source": source, "frf_files": [str(p) for p in frf_paths],
            "parameters": [p.to_dict() for p in result.parameters
                           if p.position is None or p.position == position],
            "reduced_chi2": result.reduced_chi2}
        plant_name = f"calibrated_plant{suffix}.npz"
        modal_name = f"calibrated_modal{suffix}.npz"
        save_plant(out / plant_name, new.plant)
        save_modal_data(out / modal_name, new.modal)
        written += [plant_name, modal_name]
    plots.plot_calibration(result, out / "calibration.png")
    written.append("calibration.png")
    for p in result.parameters:
        where = "" if p.position is None else f" at {1000 * p.position:.4g} mm"
        unit = "" if p.unit == "1" else f" {p.unit}"
        rep.say(f"{p.name}{where}: {p.initial:.6g} -> {p.value:.6g} ± {p.std:.2g}{unit} "
                f"({100 * p.relative_change:+.3f} %)")
    summary = {"format": "flexarm_ros.calibration", "version": 1, "model": source,
               "frf_files": [str(p) for p in frf_paths], **result.to_dict(),
               "files": written + ["calibration.json"]}
    _write_json(out / "calibration.json", summary)
    rep.say(f"wrote {', '.join(written)} and calibration.json to {out}")
    return summary


def run_calibrate(args: argparse.Namespace) -> int:
    """Run ``flexarm calibrate``; returns the exit code (0, or 2 on an error)."""
    try:
        calibrate_files(args.frf, args.out, plant=args.plant, config_dir=args.config_dir,
                        modes=args.modes, scale=args.scale, domain=args.domain)
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    return 0


# ============================================================================ parsers
def add_parser(subparsers: Any) -> None:  # noqa: ANN401 - private argparse type
    """Register ``flexarm analyze`` and ``flexarm calibrate`` on an argparse ``subparsers``."""
    analyze = subparsers.add_parser(
        "analyze", help="analyse a recorded bag: FRFs, fits, models, H-infinity gains, "
                        "closed-loop predictions; PNG/JSON/CSV + one HTML report",
        description="Analyse a recorded bag (Fig. 13/14, 20/21, 23-25 and Table 3 of the "
                    "paper). Writes analysis.json, report.html, PNG, CSV and FRF files.",
    )
    analyze.add_argument("bag", type=Path, metavar="BAG", help="bag directory or .mcap file")
    analyze.add_argument("--out", type=Path, required=True, metavar="DIR",
                         help="output directory")
    analyze.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                         help="directory with arm.yaml, plant_sim.yaml, velocity_controller.yaml")
    analyze.add_argument("--fit-order", type=int, nargs="+", default=None, metavar="N",
                         help="fit orders to try (default: automatic scan)")
    analyze.add_argument("--ms", type=float, default=1.4,
                         help="maximum sensitivity bound of eq. (48) (default 1.4)")
    analyze.add_argument("--no-tuning", action="store_true", help="skip the H-infinity region")
    analyze.set_defaults(func=run_analyze)
    cal = subparsers.add_parser(
        "calibrate", help="update the ROM's modal frequencies and damping from measured FRFs",
        description="Weighted least-squares model update of the ROM against FRF files "
                    "(sec. 3.3-3.5): mode frequencies and damping, or a stiffness / mass scale.",
    )
    cal.add_argument("--frf", type=Path, action="append", required=True, metavar="FILE",
                     help="FRF file (repeat for several)")
    source = cal.add_mutually_exclusive_group()
    source.add_argument("--plant", type=Path, default=None, metavar="ROM.npz",
                        help="ROM plant file to update")
    source.add_argument("--family", action="store_true",
                        help="update the configured ROM family (default)")
    cal.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    cal.add_argument("--modes", type=int, default=None, metavar="N",
                     help="number of lowest flexible modes to calibrate (default: in band)")
    cal.add_argument("--scale", choices=("stiffness", "mass"), default=None,
                     help="calibrate a stiffness or mass factor of the analytical model")
    cal.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                     help="configuration directory")
    cal.add_argument("--domain", choices=("z", "s"), default="z",
                     help="compare sampled-data (z, default) or continuous (s) responses")
    cal.set_defaults(func=run_calibrate)
