"""``flexarm model export``: write the ROM as an FMI 2.0 co-simulation FMU (sec. 2.3.3).

``flexarm model export --fmu FILE [--plant NPZ | --load-position METRES] [--sample-time S]
[--config PLANT_SIM_YAML] [--json]``

The plant is read from an NPZ plant file (``--plant``), or built as the ROM family the simulator
runs (model block of ``config/plant_sim.yaml`` or ``--config``: arm file, load-position grid,
modes, damping, actuator) evaluated at ``--load-position`` (default: the file's
``load_position``). ``--sample-time`` [s] (default 1/``sample_rate`` of the same file, 2e-4 s)
is the step for which the exact ZOH matrices are embedded; other step sizes use the FMU's own
matrix exponential. Prints the FMU path, its variables and step, or with ``--json`` one object
``{"fmu", "model_identifier", "inputs", "outputs", "n_states", "sample_time", "load_position",
"plant"}``.

Register with :func:`add_export_parser` on the ``model`` command's subparsers.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import ConfigError, FlexarmError
from flexarm_ros.io.fmu import export_fmu
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant, load_plant
from flexarm_ros.model.rom import ActuatorModel

__all__ = ["add_export_parser", "resolve_plant", "run_export"]


def add_export_parser(model_subparsers: Any) -> argparse.ArgumentParser:  # noqa: ANN401
    """Register ``export`` on the subparsers of ``flexarm model``; returns its parser.

    Parameters
    ----------
    model_subparsers
        The object returned by the ``model`` parser's ``add_subparsers()``.
    """
    parser = model_subparsers.add_parser(
        "export",
        help="export the ROM as an FMI 2.0 co-simulation FMU (compiled C, no Python needed)",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--fmu", type=Path, required=True, metavar="FILE",
                        help="output .fmu file (its stem becomes the model identifier; an "
                        "existing directory is refused)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--plant", type=Path, metavar="NPZ", help="NPZ plant file to export")
    source.add_argument("--load-position", type=float, metavar="METRES",
                        help="load-mass position of the ROM [m] (default: from the config)")
    parser.add_argument("--sample-time", type=float, metavar="S",
                        help="communication step with exact precomputed ZOH matrices [s]")
    parser.add_argument("--config", type=Path, metavar="YAML",
                        help="plant_sim parameter file with the ROM settings "
                        "(default: the package's config/plant_sim.yaml)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run_export)
    return parser


def resolve_plant(
    *, plant_file: Path | None, load_position: float | None, config: Path | None
) -> tuple[Plant, float, dict[str, Any]]:
    """The plant to export, the default sample time [s] and the simulator parameters used.

    Parameters
    ----------
    plant_file : Path, optional
        NPZ plant file; when given, the ROM family is not built.
    load_position : float, optional
        Load position [m] of the ROM (default the config's ``load_position``).
    config : Path, optional
        plant_sim parameter YAML (default ``config/plant_sim.yaml``).

    Raises
    ------
    ConfigError
        If the configuration lacks a needed entry or holds a bad value.
    """
    path = config if config is not None else default_config_path("plant_sim.yaml")
    params = read_ros_parameters(path, "plant_sim")
    rate = float(params.get("sample_rate", 5000.0))
    if not (math.isfinite(rate) and rate > 0.0):
        msg = f"sample_rate in {str(path)!r} must be a positive rate [Hz], got {rate!r}."
        raise ConfigError(msg)
    if plant_file is not None:
        return load_plant(plant_file), 1.0 / rate, params
    model = params.get("model", {}) or {}
    arm_file = str(model.get("arm_file", "") or default_config_path("arm.yaml"))
    family = build_family(
        load_arm_parameters(arm_file),
        tuple(float(p) for p in model.get("positions", (0.18, 0.185, 0.19, 0.195, 0.2))),
        n_modes=int(model.get("n_modes", 11)),
        cutoff=float(model.get("cutoff", math.inf)),
        damping=float(model.get("damping", 0.015)),
        actuator=ActuatorModel(
            bandwidth=float(model.get("actuator_bandwidth", 2.0 * math.pi * 800.0)),
            damping=float(model.get("actuator_damping", 0.7)),
        ),
    )
    position = float(params.get("load_position", 0.19)) if load_position is None else load_position
    return family.at(position).plant, 1.0 / rate, params


def run_export(args: argparse.Namespace) -> int:
    """Run ``flexarm model export``; returns the exit code (0, or 2 on a FlexarmError)."""
    try:
        plant, default_step, _ = resolve_plant(
            plant_file=args.plant, load_position=args.load_position, config=args.config
        )
        step = default_step if args.sample_time is None else float(args.sample_time)
        path = export_fmu(plant, args.fmu, sample_time=step)
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    summary = {
        "fmu": str(path),
        "model_identifier": path.stem,
        "inputs": list(plant.input_names),
        "outputs": list(plant.output_names),
        "n_states": plant.n_states,
        "sample_time": step,
        "load_position": plant.metadata.get("load_position"),
        "plant": None if args.plant is None else str(args.plant),
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"Wrote {path}: FMI 2.0 co-simulation, {plant.n_states} states, inputs "
          f"{', '.join(plant.input_names)}, outputs {', '.join(plant.output_names)}, exact ZOH "
          f"step {step:g} s (other steps via the FMU's matrix exponential).")
    return 0
