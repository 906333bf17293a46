"""``flexarm tune``: PI gains of the velocity loop by the H-infinity region (sec. 3.7).

Usage::

    flexarm tune [--plant FILE ... [--input NAME|INDEX] [--output NAME|INDEX]] [--frf FILE ...]
                 [--family [--plant-config FILE]]
                 [--fixed FILE | --config FILE] [--constraint KIND:GAMMA ...]
                 [--criterion max_ki|max_ki_gain_margin|center] [--gain-margin FACTOR]
                 [--robust [--confidence P]] [--discrete | --no-discrete]
                 [--json] [--plot PNG]

Plant set (at least one source; all are combined):

* ``--plant FILE``: NPZ plant files (:func:`flexarm_ros.model.load_plant`), channel
  ``torque -> motor_velocity``, or the only channel of a plant without names, or the one that
  ``--input NAME|INDEX`` / ``--output NAME|INDEX`` choose
  (:func:`flexarm_ros.control.tuning.velocity_channel`);
* ``--frf FILE``: FRF files (:func:`flexarm_ros.io.load_frf`), output ``motor_velocity``;
* ``--family``: the analytical ROM family of the ``model`` block of ``config/plant_sim.yaml``
  (or ``--plant-config``) at its grid positions (eq. 46), as ``plant_sim`` builds it.

Fixed part F (eq. 47): ``--fixed FILE`` (a SISO state-space F(s) in the plant format) or the
notch and low-pass of a ``velocity_controller`` parameter file ``--config FILE``; by default the
package's ``config/velocity_controller.yaml``. ``--discrete`` (the default whenever F comes from a
controller configuration, i.e. without ``--fixed``) designs against the discrete loop that runs:
``C(e^{jwT})`` of the controller and the ZOH plant response at its sample rate; ``--no-discrete``
designs the continuous loop ``C(jw) P(jw)``.

Constraints: ``--constraint KIND:GAMMA`` (repeatable; KIND one of S, T, PS, CS; default
``S:1.4``, eq. 48). ``--gain-margin FACTOR`` adds an upward gain-margin floor (criterion
``max_ki_gain_margin`` unless ``--criterion center``). ``--robust`` uses the FRF confidence discs
of level ``--confidence`` (default 0.95) from the files' variances.

Output: a summary, or with ``--json`` the object of
:meth:`flexarm_ros.control.tuning.TuningResult.to_dict` (keys ``kp``, ``ki``, ``feasible``,
``verified``, ``applicable``, ``reason``, ``norms`` (per plant and constraint: ``norm``,
``frequency`` [rad/s], ``ratio``), ``margins``, ``binding``, ``active``, ``infeasibility``,
``region`` (envelope per kp), ``peak_coverage`` (each binding or near-binding peak of an FRF
plant: inside the measured band? resolved by its lines?), ``coverage_warnings``, ``timings``
...). A peak that measured lines do not back is also printed as ``WARNING: ...`` on stderr.
``--plot PNG`` draws the regions of each plant,
their intersection and the chosen point (Fig. 20) and the Nyquist and |S| plots (Fig. 21).

Exit codes: 0 when the gains are applicable (region non-empty and verified), 1 when not (the
result is still printed), 2 on a usage or input error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.control.tuning import (
    CRITERIA,
    DEFAULT_CONSTRAINTS,
    TuningResult,
    controller_design_from_parameters,
    family_plants,
    load_frf_plants,
    load_model_plants,
    parse_constraint,
    tune,
)
from flexarm_ros.errors import ConfigError, FlexarmError
from flexarm_ros.model.arm import read_ros_parameters
from flexarm_ros.model.plant import load_plant

__all__ = ["add_parser", "format_summary", "run"]

_EPILOG = (
    "--json prints an object with kp [N m s/rad], ki [N m/rad], feasible, verified, applicable, "
    "reason, norms (plant, constraint, norm, frequency [rad/s], ratio, satisfied), margins, "
    "binding, active, infeasibility, region (kp, ki_low, ki_high per plant and intersection) "
    "and timings [s]. Exit code 0: applicable gains; 1: none (region empty or not verified)."
)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:  # noqa: ANN401
    """Register the ``tune`` command on an argparse ``subparsers`` object.

    Parameters
    ----------
    subparsers
        The object returned by ``ArgumentParser.add_subparsers()``.

    Returns
    -------
    argparse.ArgumentParser
        The ``tune`` parser; ``func`` is :func:`run`.
    """
    parser = subparsers.add_parser(
        "tune",
        help="PI gains by the H-infinity region of a plant set (Figs. 20-21)",
        description=(
            "Tune kp, ki of the velocity PI controller (eq. 47) for a set of plants by the "
            "H-infinity admissible region (sec. 3.7): the largest ki with every constraint met "
            "on every plant, verified independently."
        ),
        epilog=_EPILOG,
    )
    src = parser.add_argument_group("plant set")
    src.add_argument("--plant", type=Path, action="append", default=[], metavar="FILE",
                     help="NPZ plant file (repeatable)")
    src.add_argument("--frf", type=Path, action="append", default=[], metavar="FILE",
                     help="FRF file (repeatable)")
    src.add_argument("--input", metavar="NAME|INDEX",
                     help="input of the --plant files' channel (default 'torque', or the only "
                     "input of a plant without names)")
    src.add_argument("--output", metavar="NAME|INDEX",
                     help="output of the --plant files' channel (default 'motor_velocity', or "
                     "the only output of a plant without names)")
    src.add_argument("--family", action="store_true",
                     help="the analytical ROM family of plant_sim's model block (eq. 46)")
    src.add_argument("--plant-config", type=Path, metavar="FILE",
                     help="plant_sim parameter file for --family (default: the package's "
                     "config/plant_sim.yaml)")
    fixed = parser.add_argument_group("fixed controller part F").add_mutually_exclusive_group()
    fixed.add_argument("--fixed", type=Path, metavar="FILE",
                       help="F(s) as a SISO state-space NPZ plant file (continuous design)")
    fixed.add_argument("--config", type=Path, metavar="FILE",
                       help="velocity_controller parameter file: its notch and low-pass (default: "
                       "the package's config/velocity_controller.yaml)")
    design = parser.add_argument_group("design")
    design.add_argument("--constraint", action="append", default=[], metavar="KIND:GAMMA",
                        help="||S_KIND||_inf < GAMMA, KIND in S, T, PS, CS (repeatable; default "
                        f"{' '.join(DEFAULT_CONSTRAINTS)})")
    design.add_argument("--criterion", choices=CRITERIA, default="max_ki",
                        help="selection rule (default max_ki, eq. 35)")
    design.add_argument("--gain-margin", type=float, metavar="FACTOR",
                        help="upward gain-margin floor (factor > 1)")
    design.add_argument("--robust", action="store_true",
                        help="worst case over the FRF confidence discs")
    design.add_argument("--confidence", type=float, default=0.95, metavar="P",
                        help="confidence level of the FRF discs (default 0.95)")
    design.add_argument("--discrete", action=argparse.BooleanOptionalAction, default=None,
                        help="design the discrete loop (default: on unless --fixed)")
    out = parser.add_argument_group("output")
    out.add_argument("--json", action="store_true", help="print the result as JSON")
    out.add_argument("--plot", type=Path, metavar="PNG",
                     help="write the region, Nyquist and |S| figure (Figs. 20-21)")
    parser.set_defaults(func=run)
    return parser


def _plants(args: argparse.Namespace) -> list[Any]:
    plants: list[Any] = []
    if args.family:
        config = args.plant_config or default_config_path("plant_sim.yaml")
        plants.extend(family_plants(config))
    elif args.plant_config is not None:
        msg = "--plant-config is only used with --family."
        raise ConfigError(msg)
    if (args.input is not None or args.output is not None) and not args.plant:
        msg = "--input/--output choose the channel of --plant files; give --plant FILE."
        raise ConfigError(msg)
    plants.extend(load_model_plants(args.plant, input_signal=args.input,
                                    output_signal=args.output))
    plants.extend(load_frf_plants(args.frf, confidence=args.confidence))
    if not plants:
        msg = "No plant given: use --plant FILE, --frf FILE and/or --family."
        raise ConfigError(msg)
    return plants


def _result(args: argparse.Namespace) -> TuningResult:
    constraints = [parse_constraint(c) for c in (args.constraint or DEFAULT_CONSTRAINTS)]
    plants = _plants(args)
    if args.fixed is not None:
        if args.discrete:
            msg = (
                "--discrete designs against the controller's discrete filters (--config); "
                "--fixed gives a continuous F(s): drop --discrete or use --config."
            )
            raise ConfigError(msg)
        return tune(
            plants, constraints, fixed=load_plant(args.fixed), discrete=False,
            criterion=args.criterion, gain_margin_floor=args.gain_margin, robust=args.robust,
        )
    config = args.config or default_config_path("velocity_controller.yaml")
    design = controller_design_from_parameters(read_ros_parameters(config, "velocity_controller"))
    return tune(
        plants, constraints, design=design,
        discrete=True if args.discrete is None else bool(args.discrete),
        criterion=args.criterion, gain_margin_floor=args.gain_margin, robust=args.robust,
    )


def format_summary(result: TuningResult) -> str:
    """Human-readable summary of a :class:`TuningResult` (several lines)."""
    mode = (f"discrete, T = {result.sample_time:g} s" if result.discrete else "continuous")
    cons = ", ".join(c.name for c in result.constraints)
    lines = [
        f"H-infinity region PI tuning ({mode}; {cons}; criterion {result.criterion}"
        + (f", gain margin >= {result.gain_margin_floor:g}" if result.gain_margin_floor else "")
        + ")",
        f"  plants: {', '.join(result.plant_names)}",
    ]
    state = "applicable" if result.applicable else "NOT applicable"
    lines.append(f"  kp = {result.kp:.9g} N m s/rad, ki = {result.ki:.9g} N m/rad ({state})")
    if result.reason:
        lines.append(f"  {result.reason}")
    lines.extend(f"  WARNING: {w}" for w in result.warnings)
    opt = result.optimum
    if result.feasible:
        lines.append(f"  binding: {opt.binding_plant}, {opt.binding_constraint} at "
                     f"{opt.binding_frequency:.6g} rad/s")
    ver = result.verification
    if ver is not None:
        lines.append(f"  {'plant':<14} {'constraint':<10} {'norm':>12} {'at [rad/s]':>12} "
                     f"{'ok':>3}")
        lines.extend(
            f"  {n.plant:<14} {n.constraint:<10} {n.norm:>12.9g} {n.frequency:>12.6g} "
            f"{'yes' if n.satisfied else 'NO':>3}"
            for n in ver.norms
        )
        lines.append(f"  {'plant':<14} {'gain margin':>12} {'phase [deg]':>12} {'1/Ms':>8}")
        lines.extend(
            f"  {m.plant:<14} {m.gain_margin:>12.4g} {m.phase_margin_deg:>12.4g} "
            f"{m.stability_margin:>8.4g}"
            for m in ver.margins
        )
    lines.append(f"  time: {result.timings['total_s']:.2f} s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``flexarm tune``; returns the exit code (0 applicable, 1 not, 2 on an error)."""
    try:
        result = _result(args)
        if args.plot is not None:
            from flexarm_ros.cli.tune_plots import plot_tuning  # noqa: PLC0415 (matplotlib)

            plot_tuning(result, args.plot)
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.to_dict(), allow_nan=False))
    else:
        print(format_summary(result))
        if args.plot is not None:
            print(f"  figure: {args.plot}")
    # a design that binds where the FRFs have no (or too coarse) lines: say so (the JSON has
    # them as coverage_warnings, with every checked peak in peak_coverage)
    for warning in result.coverage_warnings:
        print(f"WARNING: {warning}", file=sys.stderr)
    return 0 if result.applicable else 1
