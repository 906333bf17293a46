"""One self-contained HTML report of ``flexarm analyze`` (figures embedded as data URIs).

The report is built from the ``analysis.json`` summary alone (plus the PNG files it names, which
are embedded as base64 ``data:`` URIs so that the single file can be mailed or archived) and
links the PNG, JSON, CSV and FRF files next to it. Sections: overview, problems found in the
bag, one section per experiment (identification runs: FRF figure, fit and model comparison;
closed-loop tests: prediction figure and eq. (50) indices), the H-infinity tuning (Fig. 20/21),
a Table 3 style summary of the prediction errors, and the files.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

__all__ = ["render_report", "write_report"]

_CSS = """
body { font-family: -apple-system, 'Segoe UI', Roboto, Helvetica, Arial, sans-serif;
       margin: 0; color: #1d1d1f; background: #f5f6f8; }
header { background: #1f3b5c; color: #fff; padding: 18px 32px; }
header h1 { margin: 0 0 4px 0; font-size: 22px; }
header p { margin: 2px 0; opacity: .85; font-size: 13px; }
main { max-width: 1280px; margin: 0 auto; padding: 12px 32px 40px; }
section { background: #fff; border-radius: 8px; box-shadow: 0 1px 3px rgba(0,0,0,.08);
          padding: 14px 22px 18px; margin: 18px 0; }
h2 { font-size: 18px; margin: 4px 0 10px; color: #1f3b5c; }
h3 { font-size: 15px; margin: 14px 0 6px; }
table { border-collapse: collapse; font-size: 13px; margin: 6px 0 10px; }
th, td { border-bottom: 1px solid #e3e5e8; padding: 4px 10px; text-align: right; }
th { background: #f0f2f5; font-weight: 600; }
td.l, th.l { text-align: left; }
img { max-width: 100%; border: 1px solid #e3e5e8; border-radius: 4px; margin: 8px 0; }
.badge { display: inline-block; border-radius: 10px; padding: 1px 9px; font-size: 12px;
         font-weight: 600; }
.ok { background: #e3f4e6; color: #1e6b2c; } .warn { background: #fff1d6; color: #8a5a00; }
.bad { background: #fde3e3; color: #a11a1a; }
ul.issues li { margin: 4px 0; font-size: 13px; }
.muted { color: #6b7280; font-size: 12px; }
a { color: #1f5fbf; }
nav a { margin-right: 14px; font-size: 13px; }
"""


def _e(text: Any) -> str:  # noqa: ANN401
    return html.escape(str(text))


def _num(value: Any, fmt: str = ".4g", unit: str = "") -> str:  # noqa: ANN401
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, (int, float)):
        return f"{value:{fmt}}{(' ' + unit) if unit else ''}"
    return _e(value)


def _pct(value: Any, digits: int = 3, *, signed: bool = True) -> str:  # noqa: ANN401
    if value is None:
        return "—"
    return f"{100 * value:{'+' if signed else ''}.{digits}g} %"


def _img(out_dir: Path, name: str | None, alt: str) -> str:
    if not name:
        return ""
    path = out_dir / name
    if not path.is_file():
        return f"<p class='muted'>figure {_e(name)} missing</p>"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f"<a href='{_e(name)}'><img alt='{_e(alt)}' "
            f"src='data:image/png;base64,{data}'></a>")


def _table(headers: list[str], rows: list[list[str]], left: int = 1) -> str:
    head = "".join(f"<th class='{'l' if i < left else ''}'>{h}</th>"
                   for i, h in enumerate(headers))
    body = "".join(
        "<tr>" + "".join(f"<td class='{'l' if i < left else ''}'>{c}</td>"
                         for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _links(entry: dict[str, Any]) -> str:
    files = [(k, entry[k]) for k in ("frf_file", "csv", "figure") if entry.get(k)]
    return " · ".join(f"<a href='{_e(v)}'>{_e(v)}</a>" for _, v in files)


def _issues(items: list[dict[str, Any]]) -> str:
    if not items:
        return "<p><span class='badge ok'>no problems found</span></p>"
    lis = "".join(
        f"<li><span class='badge {'bad' if i.get('source') == 'bag' else 'warn'}'>"
        f"{_e(i.get('kind'))}</span> {_e(i.get('message'))}</li>" for i in items)
    return f"<ul class='issues'>{lis}</ul>"


def _ident_section(e: dict[str, Any], out_dir: Path) -> str:
    fit = e.get("fit") or {}
    chan_rows = [[_e(c["name"]), _e(c["unit"]), str(c["flagged_lines"]),
                  _pct(c.get("median_relative_std"), signed=False),
                  _pct(c.get("fit_median_relative_error"), signed=False),
                  _pct(c.get("rom_median_relative_error"), signed=False),
                  _pct(c.get("analytical_median_relative_error"), signed=False)]
                 for c in e.get("channels", [])]
    mode_rows = []
    for i, m in enumerate(fit.get("modes", []), start=1):
        mode_rows.append([
            str(i), _num(m["natural_frequency"], ".2f"),
            _num(m["natural_frequency_hz"], ".2f"),
            "± " + _num(m["natural_frequency_std"], ".2g"),
            _num(m["damping"], ".4f"), "± " + _num(m["damping_std"], ".2g"),
            _num(m["rom_frequency"], ".2f"), _pct(m["rom_relative_error"]),
            _num(m["rom_damping"], ".4f"),
            _num(m["analytical_frequency"], ".2f"), _pct(m["analytical_relative_error"])])
    lp = e.get("load_position")
    info = (f"load position <b>{_num(None if lp is None else 1000 * lp, '.4g', 'mm')}</b> "
            f"({_e(e.get('load_position_source'))}), run {_e(e.get('run'))}, injection "
            f"{_e(e.get('injection'))}, t = {_num(e.get('t_start'), '.4g')}–"
            f"{_num(e.get('t_end'), '.4g')} s, {_e(e.get('lines'))} lines "
            f"{_num(e['band'][0], '.4g')}–{_num(e['band'][1], '.4g')} rad/s, "
            f"{_e(e.get('periods_averaged'))} periods of {_e(e.get('period_samples'))} samples "
            f"averaged (periods {_e(e.get('periods_used'))}).")
    fit_line = ("<p>no parametric fit</p>" if not fit else
                f"<p>Parametric z-domain fit of order <b>{fit['order']}</b> (one integrator), "
                f"reduced χ² = {_num(fit['reduced_chi2'], '.3g')}; orders tried: " +
                ", ".join(f"{o['order']} ({_num(o['reduced_chi2'], '.3g')})"
                          for o in fit.get("orders_tried", [])) + ".</p>")
    return (
        f"<section id='{_e(e['id'])}'><h2>{_e(e['id'])} — identification run</h2>"
        f"<p>{info}</p><p class='muted'>input: {_e(e.get('input_source'))}</p>"
        + _img(out_dir, e.get("figure"), f"FRF of {e['id']}")
        + "<h3>Channels</h3>"
        + _table(["channel", "unit", "flagged lines", "median σ/|P|", "fit deviation",
                  "ROM deviation", "analytical deviation"], chan_rows, left=2)
        + "<h3>Resonances: fit vs models</h3>" + fit_line
        + (_table(["#", "ω fit [rad/s]", "f [Hz]", "σ", "ζ fit", "σ", "ω ROM", "ROM error",
                   "ζ ROM", "ω analytical", "analytical error"], mode_rows)
           if mode_rows else "")
        + f"<p>Files: {_links(e)}</p>" + _issues(e.get("issues", [])) + "</section>")


def _test_section(e: dict[str, Any], out_dir: Path) -> str:
    m, p = e.get("measured", {}), e.get("predicted", {})
    keys = [k for k in ("overshoot", "rise_time", "settling_time", "peak_value", "peak_time",
                        "peak_deviation", "integral_error") if k in m]
    units = {"overshoot": "", "rise_time": "s", "settling_time": "s", "peak_time": "s",
             "peak_value": "rad/s", "peak_deviation": "rad/s", "integral_error": "rad"}
    rows = []
    for k in keys:
        if k == "overshoot" and m.get(k) is None:
            continue
        fmt = (lambda v: _pct(v, 3)) if k == "overshoot" else (
            lambda v, k=k: _num(v, ".4g", units[k]))
        rows.append([_e(k.replace("_", " ")), fmt(m.get(k)), fmt(p.get(k))])
    kind = "set-point step" if e["type"] == "step_reference" else "input-disturbance step"
    unit = "rad/s" if e["type"] == "step_reference" else "N m"
    lp = e.get("load_position")
    start = ("rest at sample 0" if e.get("initial_state") == "rest"
             else "the equilibrium before the step")
    return (
        f"<section id='{_e(e['id'])}'><h2>{_e(e['id'])} — {kind}</h2>"
        f"<p>Step of <b>{_num(e.get('amplitude'), '+.4g', unit)}</b> at t = "
        f"{_num(e.get('step_time'), '.4g', 's')}, load position "
        f"{_num(None if lp is None else 1000 * lp, '.4g', 'mm')}, kp = {_num(e.get('kp'))}, "
        f"ki = {_num(e.get('ki'))}; window {_num(e.get('duration'), '.3g', 's')} after the step; "
        f"simulation from {start}.</p>"
        f"<p>Prediction error (eq. 50): <b>e_rms = {_num(e.get('e_rms'), '.4g', 'rad/s')}</b>, "
        f"<b>e_pk-pk = {_num(e.get('e_pk_pk'), '.4g', 'rad/s')}</b></p>"
        + _img(out_dir, e.get("figure"), f"closed-loop test {e['id']}")
        + _table(["figure", "measured", "ROM prediction"], rows)
        + f"<p>Files: {_links(e)}</p>" + _issues(e.get("issues", [])) + "</section>")


def _tuning_section(t: dict[str, Any] | None, out_dir: Path) -> str:
    if not t:
        return ("<section id='tuning'><h2>H∞ tuning</h2><p>Not computed (no load position or "
                "no model).</p></section>")
    rows = [[_e(p["name"]), _num(None if p["load_position"] is None else
                                 1000 * p["load_position"], ".4g", "mm"),
             _num(p.get("ms"), ".4f"), _num(p.get("ms_recorded"), ".4f")]
            for p in t.get("plants", [])]
    rec = t.get("recorded")
    badge = ("<span class='badge ok'>feasible</span>" if t.get("feasible")
             else "<span class='badge bad'>infeasible</span>")
    rec_line = "" if not rec else (
        f"<p>Recorded gains kp = {_num(rec['kp'])}, ki = {_num(rec['ki'])}: "
        + ("meet" if rec.get("feasible") else "do not meet")
        + f" ‖S‖∞ &lt; {t['ms_bound']:g}.</p>")
    figs = "".join(_img(out_dir, f, "tuning figure") for f in t.get("figures", []))
    return (
        f"<section id='tuning'><h2>H∞ region and chosen gains</h2>"
        f"<p>{_e(t.get('method'))}. Bound ‖S‖∞ &lt; {t['ms_bound']:g}. {badge}</p>"
        f"<p>Chosen (largest ki): <b>kp = {_num(t.get('kp'))}</b> N m s/rad, "
        f"<b>ki = {_num(t.get('ki'))}</b> N m/rad; binding plant {_e(t.get('binding_plant'))} "
        f"at {_num(t.get('binding_frequency'), '.4g', 'rad/s')}.</p>" + rec_line
        + _table(["plant", "load position", "max |S| chosen", "max |S| recorded"], rows)
        + figs + "</section>")


def render_report(summary: dict[str, Any], out_dir: str | Path) -> str:
    """The HTML text of the report of ``summary`` (``analysis.json``) written in ``out_dir``."""
    out = Path(out_dir)
    exps = summary.get("experiments", [])
    issues = summary.get("issues", [])
    n_id = sum(1 for e in exps if e["type"] == "identification")
    n_cl = len(exps) - n_id
    status = ("<span class='badge ok'>analysed</span>" if summary.get("analysed")
              else "<span class='badge bad'>nothing could be analysed</span>")
    rows = []
    for e in exps:
        lp = e.get("load_position")
        if e["type"] == "identification":
            modes = (e.get("fit") or {}).get("modes", [])
            key = ", ".join(_num(m["natural_frequency"], ".1f") for m in modes[:3])
            figures = f"resonances {key} rad/s" if key else "no fit"
        else:
            figures = (f"e_rms {_num(e.get('e_rms'), '.3g')}, e_pk-pk "
                       f"{_num(e.get('e_pk_pk'), '.3g')} rad/s")
        rows.append([f"<a href='#{_e(e['id'])}'>{_e(e['id'])}</a>", _e(e["type"]),
                     _num(None if lp is None else 1000 * lp, ".4g", "mm"), figures,
                     str(len(e.get("issues", [])))])
    table3 = [[_e(e["id"]), _e(e["type"]), _num(e.get("e_rms"), ".4g"),
               _num(e.get("e_pk_pk"), ".4g"), _pct(e.get("overshoot")),
               _num(e.get("settling_time"), ".4g")]
              for e in exps if e["type"] != "identification"]
    body = [
        f"<header><h1>flexarm analysis — {_e(Path(str(summary.get('bag', ''))).name)}</h1>"
        f"<p>{_e(summary.get('bag'))}</p><p>created {_e(summary.get('created'))} · sample "
        f"rate {_num(summary.get('sample_rate'), 'g', 'Hz')} · {n_id} identification run(s), "
        f"{n_cl} closed-loop test(s) · {status} · <a style='color:#fff' href='#problems'>"
        f"{len(issues)} problem(s)</a></p></header><main>",
        "<nav>" + "".join(f"<a href='#{_e(e['id'])}'>{_e(e['id'])}</a>" for e in exps)
        + "<a href='#tuning'>tuning</a><a href='#problems'>problems</a>"
          "<a href='#files'>files</a></nav>",
        "<section><h2>Overview</h2>"
        + (_table(["experiment", "type", "load position", "key figures", "issues"], rows)
           if rows else "<p>No experiment was found in the bag.</p>")
        + "</section>",
        f"<section id='problems'><h2>Problems found in the bag ({len(issues)})</h2>"
        "<p class='muted'>Red: reported by the bag reader; amber: found by the analysis. Each "
        "says what is missing and what was still analysed.</p>" + _issues(issues) + "</section>",
    ]
    for e in exps:
        body.append(_ident_section(e, out) if e["type"] == "identification"
                    else _test_section(e, out))
    body.append(_tuning_section(summary.get("tuning"), out))
    if table3:
        body.append("<section><h2>Prediction errors (Table 3 style)</h2>"
                    + _table(["test", "type", "e_rms [rad/s]", "e_pk-pk [rad/s]", "overshoot",
                              "settling time [s]"], table3, left=2) + "</section>")
    files = summary.get("files", [])
    body.append("<section id='files'><h2>Files</h2><ul>" + "".join(
        f"<li><a href='{_e(f)}'>{_e(f)}</a></li>" for f in files) + "</ul>"
        + "<p class='muted'>Models: " + ", ".join(
            f"{_e(k)} = {_e(v)}" for k, v in (summary.get("config") or {}).items())
        + "</p></section></main>")
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>flexarm analysis</title><style>{_CSS}</style></head><body>"
            + "".join(body) + "</body></html>")


def write_report(summary: dict[str, Any], out_dir: str | Path, *,
                 name: str = "report.html") -> Path:
    """Write :func:`render_report` to ``out_dir/name``; returns the path."""
    path = Path(out_dir) / name
    path.write_text(render_report(summary, out_dir), encoding="utf-8")
    return path
