"""``flexarm model ...``: the analytical beam model from the command line.

Subcommands
-----------
``flexarm model poles [--formulation consistent|published] [--elements N]
[--payload-position METRES] [--config FILE] [--json]``
    Print the poles of the linearised model (eq. 44) in rad/s. Parameters come from ``--config``
    if given, else from the package's ``config/arm.yaml`` (``consistent``) or
    :data:`~flexarm_ros.model.arm.PUBLISHED_PARAMETERS` (``published``, so that the bare
    ``flexarm model poles --formulation published`` prints the paper's list); ``--elements`` and
    ``--payload-position`` override single fields. ``--json`` prints one JSON object::

        {"formulation": "consistent", "elements": 8, "payload_position": 0.19,
         "arm_length": 0.235,
         "config": "/.../config/arm.yaml",  # the file used; null for PUBLISHED_PARAMETERS
         "poles": [[re, im], ...],            # rad/s, each pole as a [real, imaginary] pair
         "natural_frequencies": [0.0, ...]}   # rad/s, one per mode, ascending
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from flexarm_ros.cli import fea_cmd
from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import FlexarmError
from flexarm_ros.model.arm import (
    MAX_ELEMENTS,
    PUBLISHED_PARAMETERS,
    ArmParameters,
    load_arm_parameters,
)
from flexarm_ros.model.beam import (
    FORMULATIONS,
    Formulation,
    assemble_beam,
    beam_modal_data,
    beam_poles,
)

__all__ = ["add_parser", "poles_summary", "resolve_parameters", "run", "run_poles"]

_POLES_EPILOG = (
    "--json prints an object with keys formulation, elements, payload_position [m], arm_length "
    "[m], config (path or null), poles (list of [real, imag] pairs in rad/s) and "
    "natural_frequencies (rad/s)."
)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:  # noqa: ANN401 - private argparse type
    """Register the ``model`` command and its subcommands on an argparse ``subparsers`` object.

    Parameters
    ----------
    subparsers
        The object returned by ``ArgumentParser.add_subparsers()``.

    Returns
    -------
    argparse.ArgumentParser
        The ``model`` parser. Each leaf parser sets ``func`` to its ``run_*`` function, which
        takes the parsed namespace and returns an exit code.
    """
    parser = subparsers.add_parser(
        "model",
        help="analytical Euler-Bernoulli model of the arm",
        description="Analytical Euler-Bernoulli FE model of the rotating flexible arm.",
    )
    sub = parser.add_subparsers(dest="model_command", metavar="COMMAND", required=True)
    fea_cmd.add_fea_parser(sub)
    poles = sub.add_parser(
        "poles",
        help="print the poles of the linearised model [rad/s]",
        description="Print the poles of the linearised beam model (eq. 44) in rad/s.",
        epilog=_POLES_EPILOG,
    )
    poles.add_argument(
        "--formulation",
        choices=FORMULATIONS,
        default="consistent",
        help="'consistent' (default, correct physics) or 'published' (matrices as printed)",
    )
    poles.add_argument("--elements", type=int, metavar="N",
                       help=f"number of beam elements, 1 to {MAX_ELEMENTS}")
    poles.add_argument(
        "--payload-position",
        type=float,
        metavar="METRES",
        help="payload radius along the arm [m]",
    )
    poles.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="arm parameter YAML (default: the package's config/arm.yaml; PUBLISHED_PARAMETERS "
        "for --formulation published)",
    )
    poles.add_argument("--json", action="store_true", help="print a JSON object")
    poles.set_defaults(func=run_poles)
    from flexarm_ros.cli.export_cmd import add_export_parser

    add_export_parser(sub)
    parser.set_defaults(func=run)
    return parser


def resolve_parameters(
    *,
    formulation: Formulation,
    config: Path | None = None,
    elements: int | None = None,
    payload_position: float | None = None,
) -> ArmParameters:
    """Arm parameters for a command: from ``config``, else the defaults, plus overrides.

    Parameters
    ----------
    formulation : {'consistent', 'published'}
        Selects the default source when ``config`` is None: ``config/arm.yaml`` or
        :data:`PUBLISHED_PARAMETERS`.
    config : Path, optional
        Parameter YAML file.
    elements : int, optional
        Override of the number of elements.
    payload_position : float, optional
        Override of the payload radius [m].

    Raises
    ------
    ConfigError
        If the file cannot be loaded or an override is out of range.
    """
    if config is not None:
        params = load_arm_parameters(config)
    elif formulation == "published":
        params = PUBLISHED_PARAMETERS
    else:
        params = load_arm_parameters(default_config_path("arm.yaml"))
    changes: dict[str, Any] = {}
    if elements is not None:
        changes["elements"] = elements
    if payload_position is not None:
        changes["payload_position"] = payload_position
    return params.replace(**changes) if changes else params


def poles_summary(params: ArmParameters, *, formulation: Formulation) -> dict[str, Any]:
    """Poles [rad/s] and natural frequencies [rad/s] of the beam model as a JSON-ready dict."""
    model = assemble_beam(params, formulation=formulation)
    poles = beam_poles(model)
    omega = beam_modal_data(model).omega
    return {
        "formulation": formulation,
        "elements": params.elements,
        "payload_position": params.payload_position,
        "arm_length": params.arm_length,
        "poles": [[float(p.real) + 0.0, float(p.imag) + 0.0] for p in poles],
        "natural_frequencies": [float(w) for w in omega],
    }


def run_poles(args: argparse.Namespace) -> int:
    """Run ``flexarm model poles``; returns the exit code (0, or 2 on a FlexarmError)."""
    try:
        params = resolve_parameters(
            formulation=args.formulation,
            config=args.config,
            elements=args.elements,
            payload_position=args.payload_position,
        )
        summary = poles_summary(params, formulation=args.formulation)
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    if args.config is not None:
        summary["config"] = str(args.config)
    elif args.formulation == "published":
        summary["config"] = None  # PUBLISHED_PARAMETERS
    else:
        summary["config"] = str(default_config_path("arm.yaml"))
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"Poles of the {summary['formulation']} beam model ({summary['elements']} elements, "
        f"arm length {summary['arm_length']:g} m, payload at {summary['payload_position']:g} m) "
        "[rad/s]:"
    )
    for re, im in summary["poles"]:
        print(f"  {re:.2f} {im:+.2f}j")
    return 0


def run(args: argparse.Namespace) -> int:
    """Dispatch ``flexarm model <COMMAND>`` to the subcommand's ``run_*`` function."""
    commands = {"poles": run_poles}
    command = getattr(args, "model_command", None)
    if command not in commands:
        print(f"ERROR: Unknown 'model' subcommand {command!r}; expected one of "
              f"{sorted(commands)!r}.", file=sys.stderr)
        return 2
    return commands[command](args)
