"""Benchmark of the CalculiX FEA path against the analytical model, measured in one run.

Times (wall clock, one thread for CalculiX):

* one CalculiX modal analysis at 190 mm: deck writing + ``ccx`` + parsing (and ``ccx`` alone);
* the five-position CalculiX ROM family (five jobs + the family builder);
* the analytical ROM family built in the same run (same parameters, 11 flexible modes).

Also prints the first flexible frequencies of both families and, with ``--tune``, runs the
H-infinity region tuner (flexarm_ros.control.hinf_region, S < 1.4 with the default notch and
low-pass of eq. 47) on both families' ``torque -> motor_velocity`` plants (order 25, the
rigid-body angle state removed; see ``_velocity_plant``).

Usage: ``.venv/bin/python bench/bench_fea.py [--modes N] [--elements N] [--repeat R] [--tune]
[--json]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.control.hinf_region import (
    Constraint,
    RegionProblem,
    find_optimum,
)
from flexarm_ros.control.velocity_controller import ControllerDesign
from flexarm_ros.control.verification import verify_optimum
from flexarm_ros.errors import FlexarmError
from flexarm_ros.fea import (
    DEFAULT_DAMPING,
    FeaOptions,
    calculix_family,
    calculix_modal_data,
    ccx_version,
)
from flexarm_ros.model import RomFamily, build_family, load_arm_parameters
from flexarm_ros.model.plant import Plant


def _velocity_plant(plant: Plant) -> Plant:
    """``torque -> motor_velocity`` without the rigid-body angle state.

    The ROM's state space carries the rigid-body angle eta_0; the velocity output and every other
    state are independent of it, so it is an unobservable pole at s = 0 that no velocity
    controller can move, and the tuner's closed-loop pole test then finds no stabilising gain.
    Removing it leaves the minimal order-25 velocity plant of eq. (46).
    """
    ps = plant.select(outputs=["motor_velocity"])
    a, b, c, d = ps.A, ps.B, ps.C, ps.D
    keep = [i for i in range(a.shape[0]) if np.any(a[:, i] != 0.0) or np.any(c[:, i] != 0.0)]
    return Plant(
        a[np.ix_(keep, keep)],
        b[keep],
        c[:, keep],
        d,
        input_names=ps.input_names,
        output_names=ps.output_names,
        state_names=tuple(ps.state_names[i] for i in keep),
        metadata=dict(ps.metadata),
    )


def _tune(family: RomFamily, name: str) -> dict[str, Any]:
    design = ControllerDesign(kp=0.0, ki=0.0)
    plants = [_velocity_plant(rom.plant) for rom in family.members()]
    problem = RegionProblem(
        plants,
        [Constraint("S", 1.4)],
        fixed=lambda w: design.fixed_response(w, discrete=False),
        plant_names=tuple(f"{name}_{p * 1e3:.0f}mm" for p in family.positions),
    )
    start = time.perf_counter()
    try:
        opt = find_optimum(problem)
    except FlexarmError as err:
        return {"error": f"{type(err).__name__}: {err}", "time": time.perf_counter() - start}
    out = {"time": time.perf_counter() - start, "order": plants[0].n_states, **opt.to_dict()}
    if opt.feasible:
        out["verified_max_S"] = 1.4 * verify_optimum(problem, opt).max_ratio
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modes", type=int, default=40, help="CalculiX eigenmodes per job")
    parser.add_argument("--elements", type=int, default=40, help="bricks along the arm")
    parser.add_argument("--repeat", type=int, default=3, help="repetitions of the single run")
    parser.add_argument("--tune", action="store_true", help="run the H-infinity tuner too")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    args = parser.parse_args(argv)

    params = load_arm_parameters(default_config_path("arm.yaml"))
    options = FeaOptions(elements_along=args.elements)
    result: dict[str, Any] = {
        "ccx_version": ccx_version(),
        "modes": args.modes,
        "options": options.to_dict(),
    }
    with tempfile.TemporaryDirectory(prefix="bench_fea_") as tmp:
        single, solver = [], []
        for k in range(args.repeat):
            start = time.perf_counter()
            fea = calculix_modal_data(
                params, directory=Path(tmp) / f"single{k}", options=options, modes=args.modes
            )
            single.append(time.perf_counter() - start)
            solver.append(fea.run.wall_time)
        result["single_run_total"] = statistics.median(single)
        result["single_run_ccx"] = statistics.median(solver)
        result["single_run_coupled_modes"] = fea.modal.n_modes

        start = time.perf_counter()
        family, runs = calculix_family(
            params,
            directory=Path(tmp) / "family",
            options=options,
            modes=args.modes,
            damping=DEFAULT_DAMPING,
        )
        result["family_total"] = time.perf_counter() - start
        result["family_ccx"] = sum(r.run.wall_time for r in runs)

    start = time.perf_counter()
    analytical = build_family(params, n_modes=11, damping=DEFAULT_DAMPING)
    result["analytical_family_total"] = time.perf_counter() - start
    result["positions"] = list(family.positions)
    result["omega_calculix"] = [md.omega[1:5].tolist() for md in family.modal]
    result["omega_analytical"] = [md.omega[1:5].tolist() for md in analytical.modal]
    if args.tune:
        result["tuner_calculix"] = _tune(family, "calculix")
        result["tuner_analytical"] = _tune(analytical, "analytical")

    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"CalculiX {result['ccx_version']}, {args.modes} modes, {args.elements} bricks along")
    print(
        f"one modal run (190 mm): {result['single_run_total']:.2f} s total, "
        f"{result['single_run_ccx']:.2f} s in ccx (median of {args.repeat}); "
        f"{result['single_run_coupled_modes']} coupled modes"
    )
    print(
        f"five-position CalculiX family: {result['family_total']:.2f} s total, "
        f"{result['family_ccx']:.2f} s in ccx"
    )
    print(f"analytical family (same run): {result['analytical_family_total'] * 1e3:.1f} ms")
    print("first flexible modes [rad/s], CalculiX / analytical:")
    for p, fea_w, an_w in zip(
        result["positions"], result["omega_calculix"], result["omega_analytical"], strict=True
    ):
        pairs = "  ".join(f"{a:8.1f}/{b:8.1f}" for a, b in zip(fea_w, an_w, strict=True))
        print(f"  {p * 1e3:5.1f} mm: {pairs}")
    for key in ("tuner_calculix", "tuner_analytical"):
        if key in result:
            t = result[key]
            if "error" in t:
                print(f"{key}: {t['error']} ({t['time']:.1f} s)")
            else:
                print(
                    f"{key}: order {t['order']}, feasible={t['feasible']} kp={t['kp']:.5f} "
                    f"ki={t['ki']:.5f}, binding {t['binding_plant']} at "
                    f"{t['binding_frequency']:.2f} rad/s, verified max|S| = "
                    f"{t.get('verified_max_S', float('nan')):.4f} ({t['time']:.1f} s)"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
