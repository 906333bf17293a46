"""Benchmark of the H-infinity region PI tuner against a brute-force grid, in one run.

Five 25th-order velocity plants (rigid body, 11 flexible modes, 2nd-order actuator; load
positions 180...200 mm, eq. 46) with the notch and low-pass of eq. (47) and ``Ms < 1.4``
(eq. 48). Times

* the region on a 201-point kp grid (:func:`compute_region`, Fig. 20),
* the max-ki optimum with frequency refinement (:func:`find_optimum`, eq. 35),
* the independent verification at the optimum,
* the brute-force reference: a three-level dense (kp, ki) grid on a dense frequency grid with
  closed-loop poles (test/control/plantset.py),

and prints the optimum of both, their relative difference and the time ratio.

Run: ``.venv/bin/python bench/bench_tuner.py [--repeat 3]`` from the repository root.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test" / "control"))

from plantset import brute_force_max_ki, fixed_filter, plant_set  # noqa: E402

from flexarm_ros.control.hinf_region import (  # noqa: E402
    Constraint,
    RegionProblem,
    compute_region,
    find_optimum,
)
from flexarm_ros.control.verification import verify_optimum  # noqa: E402

MS = 1.4


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns an exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed repetitions (best is shown)")
    parser.add_argument("--no-brute-force", action="store_true", help="skip the grid reference")
    args = parser.parse_args(argv)

    plants = plant_set(n_extra_modes=7)
    filt = fixed_filter()
    problem = RegionProblem(plants, [Constraint("S", MS)], fixed=filt)
    print(f"plants: {len(plants)} x order {plants[0].n_states}, filter order {filt.n_states}")

    t_region, t_opt = [], []
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        region = compute_region(problem, n_kp=201)
        t1 = time.perf_counter()
        opt = find_optimum(problem)
        t2 = time.perf_counter()
        t_region.append(t1 - t0)
        t_opt.append(t2 - t1)
    t0 = time.perf_counter()
    report = verify_optimum(problem, opt)
    t_ver = time.perf_counter() - t0
    best_region, best_opt = min(t_region), min(t_opt)
    print(f"region (201 kp lines):    {best_region:7.3f} s   (runs: "
          + ", ".join(f"{t:.3f}" for t in t_region) + ")")
    print(f"optimum (max ki):         {best_opt:7.3f} s   (runs: "
          + ", ".join(f"{t:.3f}" for t in t_opt) + ")")
    print(f"region + optimum:         {best_region + best_opt:7.3f} s   (target < 1 s)")
    print(f"optimum: kp = {opt.kp:.6f}, ki = {opt.ki:.4f}, binding {opt.binding_plant} "
          f"{opt.binding_constraint} at {opt.binding_frequency:.2f} rad/s, "
          f"{opt.refinements} refinement round(s), frequencies {opt.n_frequencies}")
    print(f"verification:             {t_ver:7.3f} s   max ||S_k|| = "
          f"{report.max_ratio * MS:.8f} ({report.binding_plant} at "
          f"{report.binding_frequency:.2f} rad/s), feasible = {report.feasible}")
    print(f"region empty: {region.is_empty}, {len(region.kp)} kp lines")
    if args.no_brute_force:
        return 0
    t0 = time.perf_counter()
    bf = brute_force_max_ki(plants, filt, MS, (0.2, 15.0), (1.0, 2500.0), n_grid=31, keep=2)
    t_bf = time.perf_counter() - t0
    print(f"brute force ({bf.evaluated} grid points, 3 levels): {t_bf:7.3f} s   "
          f"kp = {bf.kp:.6f}, ki = {bf.ki:.4f}, max ||S_k|| = {bf.peak:.6f}")
    print(f"difference: kp {abs(opt.kp - bf.kp) / bf.kp:.2e}, ki {abs(opt.ki - bf.ki) / bf.ki:.2e}"
          " (relative)")
    print(f"time ratio brute force / (region + optimum): {t_bf / (best_region + best_opt):.1f}; "
          f"brute force / optimum: {t_bf / best_opt:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
