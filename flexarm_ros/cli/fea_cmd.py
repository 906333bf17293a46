"""``flexarm model fea ...``: the arm's modal analysis in CalculiX, parsed into ROM plant files.

``flexarm model fea (--load-position METRES | --family) --out DIR [--config FILE] [--modes N]
[--rom-modes K] [--damping ZETA] [--elements N] [--poisson-ratio NU] [--json]``

Writes the CalculiX deck of the arm (parameters from ``--config``, default the package's
``config/arm.yaml``), runs ``ccx`` (one thread) and writes into ``DIR``, per load position
``<job>`` = ``arm_190.0mm`` etc.:

* ``<job>.inp``, ``<job>.dat``, ``<job>.frd``: the CalculiX deck and results;
* ``<job>.log``: the solver's stdout and stderr;
* ``<job>_modal.npz``: the coupled modes (modal-data file, :func:`save_modal_data`);
* ``<job>_plant.npz``: the ROM (plant file, :func:`save_plant`): balanced selection of
  ``--rom-modes`` flexible modes (with ``--family``: one mode set for all five members, eq. 46),
  modal damping ``--damping``, the default actuator;
* ``summary.json``: per position the CalculiX and analytical natural frequencies [rad/s] of the
  kept modes, the rigid-body inertia from both [kg m^2], the kept modes, the wall time [s].

``--family`` runs the paper's grid 0.180 ... 0.200 m. ``--json`` prints the summary. A failed or
not understood CalculiX run prints ``ERROR: <reason>`` and exits with 2 (the log stays in DIR).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import FlexarmError
from flexarm_ros.fea.calculix import (
    DEFAULT_DAMPING,
    DEFAULT_FEA_MODES,
    DEFAULT_ROM_MODES,
    FeaResult,
    calculix_family,
    calculix_rom,
)
from flexarm_ros.fea.deck import FeaOptions
from flexarm_ros.model.arm import ArmParameters, load_arm_parameters
from flexarm_ros.model.family import DEFAULT_POSITIONS, analytical_modal_data
from flexarm_ros.model.modal import ModalData, save_modal_data
from flexarm_ros.model.plant import Plant, save_plant

__all__ = ["add_fea_parser", "run_fea"]

_EPILOG = (
    "Files in DIR per load position <job> (e.g. arm_190.0mm): <job>.inp/.dat/.frd (CalculiX), "
    "<job>.log (solver log), <job>_modal.npz (coupled modes), <job>_plant.npz (ROM); "
    "summary.json compares CalculiX and analytical frequencies [rad/s] and inertia [kg m^2]."
)


def add_fea_parser(model_subparsers: Any) -> argparse.ArgumentParser:  # noqa: ANN401
    """Register ``fea`` on the ``model`` command's subparsers (``flexarm model fea``).

    Parameters
    ----------
    model_subparsers
        The object returned by the ``model`` parser's ``add_subparsers()``.

    Returns
    -------
    argparse.ArgumentParser
        The ``fea`` parser; its ``func`` is :func:`run_fea`.
    """
    parser = model_subparsers.add_parser(
        "fea",
        help="modal analysis of the arm in CalculiX -> ROM plant file(s)",
        description=(
            "Write the CalculiX deck of the arm, run ccx (*FREQUENCY), parse the modes and build "
            "the ROM plant file (sec. 2.3 / 3.2 of the paper)."
        ),
        epilog=_EPILOG,
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--load-position", type=float, metavar="METRES", help="payload radius along the arm [m]"
    )
    where.add_argument(
        "--family",
        action="store_true",
        help="run the load-position grid 0.180 ... 0.200 m (five CalculiX jobs, eq. 46)",
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    parser.add_argument(
        "--config", type=Path, metavar="FILE", help="arm parameter YAML (default config/arm.yaml)"
    )
    parser.add_argument(
        "--modes",
        type=int,
        default=DEFAULT_FEA_MODES,
        metavar="N",
        help=f"eigenmodes CalculiX computes (default {DEFAULT_FEA_MODES})",
    )
    parser.add_argument(
        "--rom-modes",
        type=int,
        default=DEFAULT_ROM_MODES,
        metavar="K",
        help=f"flexible modes kept by balanced truncation (default {DEFAULT_ROM_MODES})",
    )
    parser.add_argument(
        "--damping",
        type=float,
        default=DEFAULT_DAMPING,
        metavar="ZETA",
        help=f"modal damping ratio (default {DEFAULT_DAMPING})",
    )
    parser.add_argument(
        "--elements",
        type=int,
        default=FeaOptions().elements_along,
        metavar="N",
        help="brick elements along the arm (default %(default)s)",
    )
    parser.add_argument(
        "--poisson-ratio",
        type=float,
        default=FeaOptions().poisson_ratio,
        metavar="NU",
        help="Poisson's ratio of the arm (default %(default)s)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=run_fea)
    return parser


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _member_summary(
    fea: FeaResult, plant: Plant, kept: list[int], analytical: ModalData
) -> dict[str, Any]:
    an_kept = [i for i in kept if i < analytical.n_modes]
    return {
        "load_position": fea.load_position,
        "jobname": fea.run.jobname,
        "wall_time": fea.run.wall_time,
        "calculix_version": fea.results.version,
        "calculix_modes": fea.results.n_modes,
        "coupled_modes": fea.modal.n_modes,
        "kept_modes": kept,
        "omega_calculix": [float(fea.modal.omega[i]) for i in kept],
        "omega_analytical": [float(analytical.omega[i]) for i in an_kept],
        "rigid_body_inertia_calculix": fea.modal.metadata.get("rigid_body_inertia"),
        "rigid_body_inertia_analytical": float(1.0 / analytical.actuator[0] ** 2),
        "normalisation_checks": fea.modal.metadata.get("normalisation_checks"),
        "plant_states": plant.n_states,
        "files": {
            "deck": str(fea.run.path(".inp")),
            "log": str(fea.run.log),
            "modal": str(fea.run.directory / f"{fea.run.jobname}_modal.npz"),
            "plant": str(fea.run.directory / f"{fea.run.jobname}_plant.npz"),
        },
    }


def _load_parameters(config: Path | None) -> tuple[ArmParameters, Path]:
    path = config if config is not None else default_config_path("arm.yaml")
    return load_arm_parameters(path), path


def run_fea(args: argparse.Namespace) -> int:
    """Run ``flexarm model fea``; returns the exit code (0, or 2 on a FlexarmError)."""
    try:
        params, config = _load_parameters(args.config)
        options = FeaOptions(elements_along=args.elements, poisson_ratio=args.poisson_ratio)
        out = Path(args.out)
        members: list[dict[str, Any]] = []
        if args.family:
            family, runs = calculix_family(
                params,
                DEFAULT_POSITIONS,
                directory=out,
                options=options,
                modes=args.modes,
                n_modes=args.rom_modes,
                damping=args.damping,
            )
            for fea, rom in zip(runs, family.members(), strict=True):
                _write(fea, rom.plant)
                kept = [int(i) for i in family.kept]
                an = analytical_modal_data(params, fea.load_position)
                members.append(_member_summary(fea, rom.plant, kept, an))
        else:
            position = float(args.load_position)
            rom, fea = calculix_rom(
                params.replace(payload_position=position),
                directory=out,
                options=options,
                modes=args.modes,
                n_modes=args.rom_modes,
                damping=args.damping,
            )
            _write(fea, rom.plant)
            kept = [int(i) for i in rom.plant.metadata.get("kept_modes", [])]
            an = analytical_modal_data(params, position)
            members.append(_member_summary(fea, rom.plant, kept, an))
    except FlexarmError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    summary = {
        "config": str(config),
        "options": options.to_dict(),
        "damping": args.damping,
        "rom_modes": args.rom_modes,
        "coupling_stiffness": _finite(params.coupling_stiffness),
        "members": members,
    }
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(summary))
        return 0
    for m in members:
        fea_w, an_w = m["omega_calculix"][1:4], m["omega_analytical"][1:4]
        pairs = ", ".join(f"{c:.1f}/{a:.1f}" for c, a in zip(fea_w, an_w, strict=False))
        print(
            f"{m['jobname']}: {m['coupled_modes']} coupled of {m['calculix_modes']} modes, "
            f"kept {len(m['kept_modes'])}; first flexible CalculiX/analytical [rad/s]: {pairs}; "
            f"ccx {m['wall_time']:.2f} s -> {m['files']['plant']}"
        )
    print(f"summary: {path}")
    return 0


def _write(fea: FeaResult, plant: Plant) -> None:
    directory, job = fea.run.directory, fea.run.jobname
    save_modal_data(directory / f"{job}_modal.npz", fea.modal)
    save_plant(directory / f"{job}_plant.npz", plant)
