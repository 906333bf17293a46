"""PNG figures of the analysis (matplotlib, Agg backend): Fig. 13/14, 20/21 and 23-25 styles.

One style for all figures: angular frequency in rad/s on the primary (bottom) log axis
(REP 103), the same axis in Hz on top; magnitudes in dB; measured data black with a grey 95 %
confidence band, the parametric fit orange, the ROM blue and the analytical model red (the
colours of Fig. 14 of the paper); predictions dashed blue over the measured response.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib as mpl

mpl.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

if TYPE_CHECKING:
    from flexarm_ros.analysis import (
        CalibrationResult,
        ClosedLoopResult,
        IdentificationResult,
        TuningResult,
    )

__all__ = [
    "COLORS",
    "frf_panel_phases",
    "plot_calibration",
    "plot_closed_loop",
    "plot_frf",
    "plot_region",
    "plot_sensitivity",
]

#: Colours by role.
COLORS = {
    "measured": "#111111",
    "band": "#9a9a9a",
    "fit": "#e07b00",
    "rom": "#1f5fbf",
    "analytical": "#c62828",
    "initial": "#8e44ad",
    "reference": "#7f7f7f",
    "error": "#2e7d32",
    "optimum": "#d62728",
    "recorded": "#111111",
}
_PLANT_COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
_RC = {
    "figure.dpi": 110,
    "savefig.dpi": 130,
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.titleweight": "bold",
    "axes.labelsize": 9.0,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8.0,
    "legend.framealpha": 0.85,
    "lines.linewidth": 1.3,
    "figure.titlesize": 12.0,
    "figure.titleweight": "bold",
}
_TWO_PI = 2.0 * math.pi
_LABELS = {
    "motor_velocity": ("Motor velocity / torque", "dB re 1 (rad/s)/(N m)"),
    "arm_acceleration": ("Arm acceleration / torque", "dB re 1 (m/s²)/(N m)"),
}


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def _plain_log(axis: Any) -> None:  # noqa: ANN401 - matplotlib Axis
    """Plain numbers (``10``, ``100``, ``1000``) on a logarithmic axis instead of powers."""
    axis.set_major_formatter(mpl.ticker.FuncFormatter(lambda v, _pos: f"{v:g}"))


def _hz_axis(ax: Any) -> None:  # noqa: ANN401 - matplotlib Axes
    """Add the frequency in Hz as a secondary axis on top of a rad/s axis."""
    top = ax.secondary_xaxis("top", functions=(lambda w: w / _TWO_PI, lambda f: f * _TWO_PI))
    top.set_xlabel("frequency [Hz]", fontsize=8)
    top.tick_params(labelsize=7.5)
    _plain_log(top.xaxis)
    _plain_log(ax.xaxis)


def _phase(values: np.ndarray, reference: float | None = None) -> np.ndarray:
    """Unwrapped phase in degrees, shifted by whole turns to start near ``reference``."""
    ph = np.degrees(np.unwrap(np.angle(values)))
    if reference is not None and ph.size:
        ph = ph - 360.0 * np.round((ph[0] - reference) / 360.0)
    return ph


def _save(fig: Any, path: Path) -> Path:  # noqa: ANN401 - matplotlib Figure
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def frf_panel_phases(
    omega: np.ndarray, measured: np.ndarray, curve_omega: np.ndarray,
    curves: dict[str, np.ndarray],
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Phases [deg] of the curves of one phase panel of :func:`plot_frf`, from one anchor.

    Unwrapping each curve on its own grid does not give comparable curves: across a lightly
    damped zero or pole pair the phase turns by almost 180 deg between two measured lines, and
    ``np.unwrap`` of the coarse, noisy measured lines picks +180 or -180 by chance, while a
    model on a dense grid turns the right way, so the curves end up whole turns apart. Here the
    anchor is the first model of ``curves`` (the ROM or the fit), unwrapped on the dense grid
    and shifted by whole turns to start at the measured principal value; the measured phase at
    every line and every other model at every grid point take the branch (whole turns) nearest
    to the anchor there (log-frequency interpolation of the anchor at the lines). So at every
    frequency a curve differs from the anchor by less than 180 deg, by the phase of their
    ratio; each plotted value is the phase of its complex value plus whole turns. Without a
    model the measured phase is unwrapped along the lines.

    Parameters
    ----------
    omega : ndarray, shape (L,)
        Measured lines [rad/s], ascending.
    measured : ndarray, shape (L,)
        Measured FRF at ``omega`` (complex).
    curve_omega : ndarray, shape (G,)
        Dense grid of the model curves [rad/s], ascending.
    curves : dict of str to ndarray, shape (G,)
        Model responses on ``curve_omega`` (complex), e.g. ``'rom'``, ``'fit'``; the first one
        is the anchor.

    Returns
    -------
    measured_deg : ndarray, shape (L,)
    curves_deg : dict of str to ndarray, shape (G,)
    """
    principal = np.degrees(np.angle(measured))
    if not curves or principal.size == 0:
        return _phase(measured), {}

    def nearest(values: np.ndarray, anchor: np.ndarray) -> np.ndarray:
        raw = np.degrees(np.angle(values))
        return raw - 360.0 * np.round((raw - anchor) / 360.0)

    first = next(iter(curves.values()))
    unwrapped = np.degrees(np.unwrap(np.angle(first)))
    logw = np.log(curve_omega)
    start = float(np.interp(np.log(omega[0]), logw, unwrapped))
    anchor = unwrapped - 360.0 * np.round((start - principal[0]) / 360.0)
    out = {name: nearest(values, anchor) for name, values in curves.items()}
    return nearest(measured, np.interp(np.log(omega), logw, anchor)), out


# ============================================================================ FRF (Fig. 13/14)
def plot_frf(result: IdentificationResult, path: str | Path) -> Path:
    """Bode plot of the measured FRF with its 95 % band against fit, ROM and analytical model.

    One column per measured channel: magnitude [dB] on top, phase [deg] below; rad/s at the
    bottom, Hz on top; the fitted resonances are marked.
    """
    est = result.estimate
    run = result.run
    p = est.n_outputs
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(2, p, figsize=(6.2 * p, 6.4), sharex="col",
                                 gridspec_kw={"height_ratios": [2.0, 1.0], "hspace": 0.08},
                                 squeeze=False)
        lo_b, hi_b = est.magnitude_bounds(0.95)
        w = est.omega
        for o, name in enumerate(est.output_names):
            ax, axp = axes[0, o], axes[1, o]
            title, unit = _LABELS.get(name, (f"{name} / torque", "dB"))
            mag = _db(est.frf[o])
            ok = est.valid[o] & np.isfinite(mag)
            lo = np.maximum(lo_b[o], np.abs(est.frf[o]) * 1e-3)
            ax.fill_between(w[ok], _db(lo[ok]), _db(hi_b[o][ok]), color=COLORS["band"],
                            alpha=0.45, lw=0, label="95 % confidence band", zorder=1)
            curves = result.curves
            gw = result.curve_omega
            if "analytical" in curves:
                ax.plot(gw, _db(curves["analytical"][o]), color=COLORS["analytical"], lw=1.0,
                        alpha=0.9, label="analytical model (undamped)", zorder=2)
            if "rom" in curves:
                ax.plot(gw, _db(curves["rom"][o]), color=COLORS["rom"], lw=1.4,
                        label="ROM", zorder=3)
            if "fit" in curves and result.fit is not None:
                ax.plot(gw, _db(curves["fit"][o]), color=COLORS["fit"], lw=1.3, ls="--",
                        label=f"fit (order {result.fit.order})", zorder=4)
            ax.plot(w[ok], mag[ok], color=COLORS["measured"], lw=0.9, marker="o", ms=2.2,
                    label=f"measured ({est.periods} periods)", zorder=5)
            flagged = ok & (est.flags[o] != 0)
            if np.any(flagged) and np.count_nonzero(flagged) < ok.sum():
                ax.plot(w[flagged], mag[flagged], ls="none", marker="o", ms=4.5, mfc="none",
                        mec="#ff8f00", mew=0.8, label="flagged line", zorder=6)
            # y range from the data, so that undamped model peaks do not squash it
            finite = mag[ok]
            if finite.size:
                span = float(finite.max() - finite.min())
                ax.set_ylim(finite.min() - max(10.0, 0.25 * span),
                            finite.max() + max(10.0, 0.25 * span))
            for mode in result.modes:
                ax.axvline(mode.natural_frequency, color=COLORS["fit"], lw=0.7, ls=":",
                           alpha=0.8, zorder=0)
            ax.set_title(title, pad=26)
            ax.set_ylabel(f"magnitude [{unit}]")
            ax.set_xscale("log")
            _hz_axis(ax)
            ph, model_ph = (frf_panel_phases(w[ok], est.frf[o, ok], gw, {
                name: curves[name][o] for name in ("rom", "fit") if name in curves})
                if np.any(ok) else (np.zeros(0), {}))
            if "rom" in model_ph:
                axp.plot(gw, model_ph["rom"], color=COLORS["rom"], lw=1.2)
            if "fit" in model_ph:
                axp.plot(gw, model_ph["fit"], color=COLORS["fit"], lw=1.2, ls="--")
            axp.plot(w[ok], ph, color=COLORS["measured"], lw=0.9, marker="o", ms=2.0)
            axp.set_xscale("log")
            axp.set_xlabel("angular frequency ω [rad/s]")
            axp.set_ylabel("phase [deg]")
            if ph.size:
                axp.set_ylim(ph.min() - 45.0, ph.max() + 45.0)
            axp.set_xlim(gw[0], gw[-1])
            _plain_log(axp.xaxis)
        handles, labels = [], []
        for ax in axes[0]:
            for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        fig.legend(handles, labels, loc="lower center", ncol=len(labels),
                   bbox_to_anchor=(0.5, -0.035), frameon=False)
        where = (f"load position {1000 * run.load_position:.4g} mm"
                 if run.load_position is not None else "load position unknown")
        fig.suptitle(f"{run.id}: measured FRF vs models — {where}, "
                     f"{est.sample_rate:g} Hz, {est.omega.size} lines, "
                     f"{est.periods} periods averaged", y=1.045)
        return _save(fig, Path(path))


# ============================================================================ region (Fig. 20)
def plot_region(tuning: TuningResult, path: str | Path) -> Path:
    """The H-infinity regions per plant and their intersection in the (kp, ki) plane."""
    region = tuning.region
    opt = tuning.optimum
    with plt.rc_context(_RC):
        fig, ax = plt.subplots(figsize=(7.0, 5.2))
        if region is not None:
            for j, name in enumerate(tuning.plant_names):
                kp, lo, hi = region.envelope(j)
                color = _PLANT_COLORS[j % len(_PLANT_COLORS)]
                ax.plot(kp, hi, color=color, lw=1.2, label=f"region {name}")
                ax.plot(kp, lo, color=color, lw=0.8, alpha=0.6)
            kp, lo, hi = region.envelope(None)
            ok = np.isfinite(lo) & np.isfinite(hi)
            ax.fill_between(kp, np.where(ok, lo, np.nan), np.where(ok, hi, np.nan),
                            color="#f6c343", alpha=0.45, lw=0,
                            label="admissible set (intersection)")
        if opt.feasible:
            ax.plot(opt.kp, opt.ki, "o", color=COLORS["optimum"], ms=8, zorder=5,
                    label=f"max ki: kp = {opt.kp:.4g}, ki = {opt.ki:.4g}")
        if tuning.recorded_gains is not None:
            kp_r, ki_r = tuning.recorded_gains
            ax.plot(kp_r, ki_r, "x", color=COLORS["recorded"], ms=9, mew=2, zorder=5,
                    label=f"recorded: kp = {kp_r:.4g}, ki = {ki_r:.4g}")
        ax.set_xlabel("proportional gain kp [N m s/rad]")
        ax.set_ylabel("integral gain ki [N m/rad]")
        xs = [opt.kp] + ([tuning.recorded_gains[0]] if tuning.recorded_gains else [])
        ys = [opt.ki] + ([tuning.recorded_gains[1]] if tuning.recorded_gains else [])
        if region is not None:
            _, _, hi_all = region.envelope(None)
            xs.append(float(np.nanmax(region.kp)) if np.size(region.kp) else 0.0)
            if np.any(np.isfinite(hi_all)):
                ys.append(float(np.nanmax(hi_all)))
        ax.set_xlim(0.0, 1.12 * max(max(xs), 1e-12))
        ax.set_ylim(0.0, 1.25 * max(max(ys), 1e-12))
        ax.legend(loc="upper left")
        status = "feasible" if opt.feasible else "EMPTY: no gains meet the bound"
        ax.set_title(f"H∞ region ‖S‖∞ < {tuning.ms_bound:g} for {len(tuning.plants)} "
                     f"load position(s) — {status}")
        return _save(fig, Path(path))


# ======================================================================== Nyquist, |S| (Fig. 21)
def plot_sensitivity(tuning: TuningResult, path: str | Path) -> Path:
    """Open-loop Nyquist plots near -1 and ``|S|`` per plant at the chosen gains (Fig. 21).

    The discrete loop (ZOH plant, discrete controller) up to the Nyquist frequency; the
    recorded gains dotted.
    """
    from flexarm_ros.analysis import loop_curves  # noqa: PLC0415

    curves = loop_curves(tuning)
    rec = None
    if tuning.recorded_gains is not None:
        rec = loop_curves(tuning, kp=tuning.recorded_gains[0], ki=tuning.recorded_gains[1])
    with plt.rc_context(_RC):
        fig, (ax_n, ax_s) = plt.subplots(1, 2, figsize=(12.0, 4.8),
                                         gridspec_kw={"width_ratios": [1.0, 1.35]})
        ms = tuning.ms_bound
        circle = np.exp(1j * np.linspace(0, 2 * math.pi, 361)) / ms - 1.0
        ax_n.fill(circle.real, circle.imag, color="#d62728", alpha=0.12, lw=0)
        ax_n.plot(circle.real, circle.imag, color="#d62728", lw=1.0,
                  label=f"|1 + L| = 1/{ms:g}")
        ax_n.plot([-1], [0], "+", color="#d62728", ms=10, mew=1.5)
        for j, (name, (omega, loop, sens)) in enumerate(curves.items()):
            color = _PLANT_COLORS[j % len(_PLANT_COLORS)]
            ax_n.plot(loop.real, loop.imag, color=color, lw=1.1, label=name)
            ax_s.semilogx(omega, _db(sens), color=color, lw=1.2,
                          label=f"{name}: max |S| = {np.max(np.abs(sens)):.3f}")
            if rec is not None and name in rec:
                ax_s.semilogx(rec[name][0], _db(rec[name][2]), color=color, lw=0.8, ls=":")
        if rec is not None:
            ax_s.plot([], [], color="#555555", ls=":", lw=0.8, label="recorded gains")
        ax_n.set_xlim(-3.0, 1.0)
        ax_n.set_ylim(-2.0, 2.0)
        ax_n.set_aspect("equal")
        ax_n.set_xlabel("Re L")
        ax_n.set_ylabel("Im L")
        ax_n.set_title("Open loop L = C P (Nyquist, near −1)")
        ax_n.legend(loc="lower right")
        ax_s.axhline(_db(np.array([ms]))[0], color="#d62728", lw=1.0, ls="--",
                     label=f"Ms = {ms:g} ({_db(np.array([ms]))[0]:.2f} dB)")
        ax_s.set_xlabel("angular frequency ω [rad/s]")
        ax_s.set_ylabel("|S| [dB]")
        ax_s.set_ylim(-50.0, 10.0)
        ax_s.set_xlim(left=0.1)
        ax_s.set_title(f"Sensitivity at kp = {tuning.optimum.kp:.4g}, ki = "
                       f"{tuning.optimum.ki:.4g} (discrete loop)")
        _hz_axis(ax_s)
        ax_s.legend(loc="lower right")
        fig.tight_layout()
        return _save(fig, Path(path))


# ====================================================================== closed loop (Fig. 23-25)
def plot_closed_loop(result: ClosedLoopResult, path: str | Path, *,
                     detail: float = 0.05) -> Path:
    """Measured vs ROM-predicted response (whole test, initial transient) and prediction error."""
    test = result.test
    t = test.time - test.step_time
    with plt.rc_context(_RC):
        fig = plt.figure(figsize=(12.0, 6.6))
        grid = fig.add_gridspec(2, 2, height_ratios=[1.6, 1.0], hspace=0.38, wspace=0.32)
        ax_all = fig.add_subplot(grid[0, 0])
        ax_det = fig.add_subplot(grid[0, 1])
        ax_err = fig.add_subplot(grid[1, :])
        is_ref = test.kind == "step_reference"
        for ax in (ax_all, ax_det):
            if is_ref:
                ax.step(t, test.reference, where="post", color=COLORS["reference"], lw=1.0,
                        label="reference")
            ax.plot(t, test.measured, color=COLORS["measured"], lw=1.1, label="measured")
            if result.predicted is not None:
                ax.plot(t, result.predicted, color=COLORS["rom"], lw=1.3, ls="--",
                        label="ROM closed-loop prediction")
            ax.set_xlabel("time after the step [s]")
            ax.set_ylabel("motor velocity [rad/s]")
            ax.axvline(0.0, color="#bbbbbb", lw=0.8)
        if not is_ref:
            twin = ax_all.twinx()
            twin.step(t, test.disturbance, where="post", color=COLORS["reference"], lw=0.9,
                      alpha=0.8)
            twin.set_ylabel("additive torque [N m]", color=COLORS["reference"])
            twin.grid(False)
            twin.spines["right"].set_visible(True)
        ax_all.set_title("Whole response")
        ax_all.legend(loc="best")
        end = min(float(t[-1]), detail)
        ax_det.set_xlim(min(float(t[0]), -0.1 * end), end)
        inside = (t >= ax_det.get_xlim()[0]) & (t <= end)
        vals = [test.measured[inside]]
        if result.predicted is not None:
            vals.append(result.predicted[inside])
        if is_ref:
            vals.append(test.reference[inside])
        v = np.concatenate(vals)
        v = v[np.isfinite(v)]
        if v.size:
            pad = 0.08 * max(float(v.max() - v.min()), 1e-12)
            ax_det.set_ylim(float(v.min()) - pad, float(v.max()) + pad)
        ax_det.set_title(f"Initial transient (first {1000 * end:.0f} ms)")
        if result.error is not None:
            ax_err.plot(t, result.error, color=COLORS["error"], lw=0.9)
            ax_err.axhline(0.0, color="#bbbbbb", lw=0.8)
            idx = result.indices
            if idx is not None:
                ax_err.text(0.01, 0.95, f"e_rms = {idx.rms:.3g} rad/s    e_pk-pk = "
                            f"{idx.peak_to_peak:.3g} rad/s    (eq. 50, N = {idx.n_samples})",
                            transform=ax_err.transAxes, va="top", fontsize=8.5,
                            bbox={"boxstyle": "round", "fc": "white", "ec": "#cccccc"})
        else:
            ax_err.text(0.5, 0.5, "no ROM prediction", transform=ax_err.transAxes,
                        ha="center", va="center")
        ax_err.set_xlabel("time after the step [s]")
        ax_err.set_ylabel("prediction error e [rad/s]")
        ax_err.set_title("Prediction error e = measured − predicted")
        kind = ("Set-point step" if is_ref else "Input-disturbance step")
        unit = "rad/s" if is_ref else "N m"
        where = (f"l = {1000 * test.load_position:.4g} mm" if test.load_position is not None
                 else "load position unknown")
        fig.suptitle(f"{test.id}: {kind} of {test.amplitude:+.3g} {unit} at t = "
                     f"{test.step_time:.4g} s — {where}, kp = {test.kp:.4g}, ki = {test.ki:.4g}")
        return _save(fig, Path(path))


# ============================================================================ calibration
def plot_calibration(result: CalibrationResult, path: str | Path) -> Path:
    """Measured FRFs with their band against the model before and after calibration."""
    from flexarm_ros.analysis.report import discrete_response  # noqa: PLC0415

    rows: list[tuple[int, str]] = [(f, o) for f, outs in enumerate(result.outputs) for o in outs]
    ncol = min(2, len(rows))
    nrow = math.ceil(len(rows) / ncol)
    with plt.rc_context(_RC):
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.2 * ncol, 3.9 * nrow), squeeze=False)
        for ax, (f, name) in zip(axes.flat, rows, strict=False):
            frf = result.frf[f]
            o = frf.output_index(name)
            w = frf.omega
            ok = frf.valid[o]
            grid = np.geomspace(w[ok][0] * 0.8, min(w[ok][-1] * 1.25,
                                                    0.98 * math.pi * frf.sample_rate), 1200)
            b = result.model_of[f]

            def resp(plant: Any, omega: np.ndarray, fs: float = frf.sample_rate,
                     name: str = name) -> np.ndarray:  # noqa: ANN401
                if result.domain == "s":
                    return plant.select(outputs=[name], inputs=["torque"]).frequency_response(
                        omega)[0, 0]
                return discrete_response(plant, omega, fs, outputs=[name])[0]

            sigma = np.sqrt(np.where(ok, frf.variance[o], 0.0))
            mag = np.abs(frf.frf[o])
            ax.fill_between(w[ok], _db(np.maximum(mag[ok] - 2 * sigma[ok], mag[ok] * 1e-3)),
                            _db(mag[ok] + 2 * sigma[ok]), color=COLORS["band"], alpha=0.45, lw=0,
                            label="measured ± 2σ")
            ax.plot(grid, _db(resp(result.initial_roms[b].plant, grid)), color=COLORS["initial"],
                    lw=1.1, ls="--", alpha=0.9,
                    label=f"before (χ²ᵣ = {result.initial_reduced_chi2:.3g})")
            ax.plot(grid, _db(resp(result.roms[b].plant, grid)), color=COLORS["rom"], lw=1.3,
                    label=f"calibrated (χ²ᵣ = {result.reduced_chi2:.3g})")
            ax.plot(w[ok], _db(frf.frf[o, ok]), color=COLORS["measured"], lw=0.8, marker="o",
                    ms=2.0, label="measured")
            title, unit = _LABELS.get(name, (name, "dB"))
            pos = frf.load_position
            ax.set_title(f"{title}" + (f" — l = {1000 * pos:.4g} mm" if pos is not None else ""))
            ax.set_xscale("log")
            ax.set_xlabel("angular frequency ω [rad/s]")
            ax.set_ylabel(f"magnitude [{unit}]")
            _hz_axis(ax)
            finite = _db(mag[ok])
            span = float(finite.max() - finite.min())
            ax.set_ylim(finite.min() - max(10, 0.2 * span), finite.max() + max(10, 0.2 * span))
        for ax in list(axes.flat)[len(rows):]:
            ax.set_visible(False)
        handles, labels = axes.flat[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False,
                   bbox_to_anchor=(0.5, -0.06))
        what = (f"{result.scale} scale and damping" if result.scale
                else f"frequencies and damping of modes {list(result.modes)}")
        fig.suptitle(f"Model update: {what}")
        fig.tight_layout()
        return _save(fig, Path(path))

