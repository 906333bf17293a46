"""Figures of ``flexarm tune``: the H-infinity region (Fig. 20) and the loop shapes (Fig. 21).

:func:`plot_tuning` writes one PNG with four panels:

1. the admissible ``(kp, ki)`` region of every plant (its upper and lower ``ki`` boundary per
   ``kp``), their intersection (shaded) and the chosen point, like Fig. 20 of [1];
2. the same around the chosen point (the corner where the binding peaks meet);
3. the Nyquist curves ``L = C P`` of every plant with the critical point and the circle
   ``|1 + L| = 1/Ms`` of every S constraint (Fig. 21 left);
4. ``|S|`` over a logarithmic frequency axis [rad/s] with the ``Ms`` lines and the verified peak
   of every plant marked (Fig. 21 right).

Legends name the plants by their load positions in mm. Uses matplotlib's Agg backend (no
display needed); ``mpl`` is only used for its colour maps.

References
----------
.. [1] M. Goubej et al., Appl. Sci. 11 (2021) 3689, Figs. 20-21.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

from flexarm_ros.control.hinf_region import RegionResult, compute_region
from flexarm_ros.control.tuning import LoopCurve, TuningResult, loop_curves
from flexarm_ros.errors import ControlError

if TYPE_CHECKING:
    from matplotlib.axes import Axes

__all__ = ["plot_tuning"]


def _colours(n: int) -> list[Any]:
    cmap = mpl.colormaps["viridis"]
    return [cmap(0.85 * k / max(n - 1, 1)) for k in range(n)]


def _region_panel(ax: Axes, result: TuningResult, region: RegionResult, colours: list[Any],
                  title: str) -> None:
    kp = np.asarray(region.kp)
    for k, name in enumerate(result.plant_names):
        _, low, high = region.envelope(k)
        ax.plot(kp, high, color=colours[k], lw=1.3, label=name)
        if np.any(np.nan_to_num(low, nan=0.0) > 0):
            ax.plot(kp, low, color=colours[k], lw=0.9, ls="--")
    _, low, high = region.envelope()
    if np.any(np.isfinite(high)):
        ax.fill_between(kp, np.nan_to_num(low, nan=0.0), high, where=np.isfinite(high),
                        color="0.55", alpha=0.35, lw=0, label="intersection (admissible)")
    rep = result.optimum.infeasibility
    if rep is not None:
        ax.text(0.03, 0.95, f"region empty (emptied by {rep.emptying_plant}, "
                f"{rep.emptying_constraint});\nbest gamma scale {rep.best_gamma_scale:.5g}",
                transform=ax.transAxes, va="top", fontsize=9, color="crimson")
    marker = "*" if result.applicable else "X"
    label = (f"chosen: kp = {result.kp:.4g}, ki = {result.ki:.4g}" if result.feasible
             else f"best γ point: kp = {result.kp:.3g}, ki = {result.ki:.3g}")
    ax.plot([result.kp], [result.ki], marker=marker, ms=14, color="crimson", mec="k",
            ls="none", label=label, zorder=5)
    ax.set_xlabel(r"$k_p$ [N m s/rad]")
    ax.set_ylabel(r"$k_i$ [N m/rad]")
    ax.set_title(title)
    ax.grid(visible=True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")


def _zoom_region(result: TuningResult) -> RegionResult | None:
    kp = result.kp
    if not (math.isfinite(kp) and kp > 0):
        return None
    try:
        return compute_region(result.problem, kp_range=(0.85 * kp, 1.15 * kp), n_kp=121,
                              gain_margin_floor=result.gain_margin_floor)
    except ControlError:
        return None


def _nyquist_panel(ax: Axes, result: TuningResult, curves: tuple[LoopCurve, ...],
                   colours: list[Any], sym: str) -> None:
    for k, c in enumerate(curves):
        style = {"ls": "none", "marker": ".", "ms": 2} if c.frf else {"lw": 1.1}
        ax.plot(c.loop.real, c.loop.imag, color=colours[k], label=c.name, **style)
    theta = np.linspace(0.0, 2.0 * math.pi, 400)
    for ms in sorted({c.gamma for c in result.constraints if c.kind == "S"}):
        ax.plot(-1.0 + np.cos(theta) / ms, np.sin(theta) / ms, "r--", lw=1.2,
                label=f"|1 + L| = 1/Ms, Ms = {ms:g}")
    ax.plot([-1.0], [0.0], "r+", ms=12, mew=2, label="critical point −1")
    _mark_peaks(ax, result, curves, colours, nyquist=True)
    ax.set_xlim(-2.6, 1.0)
    ax.set_ylim(-2.2, 1.4)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(rf"Re $L({sym})$ [-]")
    ax.set_ylabel(rf"Im $L({sym})$ [-]")
    ax.set_title("Nyquist plot of the open loop, |S| peaks circled (Fig. 21)")
    ax.grid(visible=True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")


def _sensitivity_panel(ax: Axes, result: TuningResult, curves: tuple[LoopCurve, ...],
                       colours: list[Any], sym: str) -> None:
    for k, c in enumerate(curves):
        style = {"ls": "none", "marker": ".", "ms": 2} if c.frf else {"lw": 1.1}
        ax.semilogx(c.omega, np.abs(c.sensitivity), color=colours[k], label=c.name, **style)
    for ms in sorted({c.gamma for c in result.constraints if c.kind == "S"}):
        ax.axhline(ms, color="r", ls="--", lw=1.2, label=f"Ms = {ms:g}")
    _mark_peaks(ax, result, curves, colours, nyquist=False)
    if result.discrete and result.sample_time is not None:
        ax.axvline(math.pi / result.sample_time, color="0.4", ls=":", lw=1.0,
                   label="Nyquist frequency π/T")
    ax.set_xlabel(r"$\omega$ [rad/s]")
    ax.set_ylabel(rf"$|S({sym})|$ [-]")
    ax.set_title("Sensitivity magnitude, verified peaks circled (Fig. 21)")
    ax.grid(visible=True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")


def _mark_peaks(ax: Axes, result: TuningResult, curves: tuple[LoopCurve, ...],
                colours: list[Any], *, nyquist: bool) -> None:
    """Circle the verified ||S||_inf peak of every plant (on L for the Nyquist plot)."""
    if result.verification is None:
        return
    for k, c in enumerate(curves):
        for m in result.verification.norms:
            if m.plant != c.name or m.kind != "S":
                continue
            if nyquist:
                i = int(np.argmin(np.abs(c.omega - m.frequency)))
                x, y = c.loop[i].real, c.loop[i].imag
            else:
                x, y = m.frequency, m.norm
            ax.plot([x], [y], marker="o", mfc="none", color=colours[k], ms=8)


def plot_tuning(result: TuningResult, path: str | Path, *, dpi: int = 130) -> Path:
    """Write the region / Nyquist / |S| figure of a tuning result to ``path`` (PNG).

    Parameters
    ----------
    result : TuningResult
        Result of :func:`flexarm_ros.control.tuning.tune` (with its region).
    path : str or Path
        Output file (its suffix selects the format; PNG recommended).
    dpi : int
        Resolution.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    colours = _colours(len(result.plant_names))
    fig = Figure(figsize=(14, 11), layout="constrained")  # Agg canvas, no pyplot state
    (ax_region, ax_zoom), (ax_nyq, ax_s) = fig.subplots(2, 2)
    mode = (f"discrete loop, T = {1e3 * result.sample_time:g} ms"
            if result.discrete and result.sample_time is not None else "continuous loop")
    cons = ", ".join(c.name for c in result.constraints)
    status = "verified" if result.applicable else ("region empty" if not result.feasible
                                                   else "NOT verified")
    fig.suptitle(
        f"H∞-region PI tuning ({mode}; {cons}; {result.criterion}): "
        f"kp = {result.kp:.5g} N m s/rad, ki = {result.ki:.5g} N m/rad — {status}",
        fontsize=12,
    )
    if result.region is not None:
        _region_panel(ax_region, result, result.region, colours,
                      "Admissible (kp, ki) region per load position (Fig. 20)")
    else:
        ax_region.set_axis_off()
    zoom = _zoom_region(result)
    if zoom is not None:
        _region_panel(ax_zoom, result, zoom, colours, "Detail around the chosen point")
        if result.feasible and math.isfinite(result.ki) and result.ki > 0:
            ax_zoom.set_ylim(0.6 * result.ki, 1.15 * result.ki)
    else:
        ax_zoom.set_axis_off()
    curves = loop_curves(result)
    sym = r"e^{j\omega T}" if result.discrete else r"j\omega"
    _nyquist_panel(ax_nyq, result, curves, colours, sym)
    _sensitivity_panel(ax_s, result, curves, colours, sym)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
