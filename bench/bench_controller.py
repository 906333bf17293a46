"""Micro-benchmark: per-sample cost of the velocity controller beside a bare Python call.

Run: ``.venv/bin/python bench/bench_controller.py [--samples N] [--repeats R]``.
Every figure is the best of R runs of N calls in one loop, measured in this process, so the
ratio to the baseline (a Python function that returns its argument, called the same way) is
meaningful on a loaded machine. Also reports the per-sample cost of the offline closed loop.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from flexarm_ros.control.closed_loop import simulate_closed_loop
from flexarm_ros.control.velocity_controller import ControllerDesign, VelocityController
from flexarm_ros.model.plant import Plant

if TYPE_CHECKING:
    from collections.abc import Callable


def _baseline(e: float) -> float:
    return e


def _per_call(func: Callable[[float], float], values: list[float], repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for v in values:
            func(v)
        best = min(best, time.perf_counter() - start)
    return best / len(values)


def _two_mass_plant() -> Plant:
    jm, jl, k, c, wa, za = 0.005, 0.06, 32000.0, 0.3, 2 * math.pi * 1000.0, 0.7
    a = np.zeros((6, 6))
    b = np.zeros((6, 1))
    a[0, 1] = 1.0
    a[1, 0], a[1, 1], b[1, 0] = -wa * wa, -2 * za * wa, wa * wa
    a[2, 3] = a[4, 5] = 1.0
    a[3] = [1 / jm, 0, -k / jm, -c / jm, k / jm, c / jm]
    a[5] = [0, 0, k / jl, c / jl, -k / jl, -c / jl]
    cmat = np.zeros((1, 6))
    cmat[0, 3] = 1.0
    return Plant(a, b, cmat, np.zeros((1, 1)), input_names=("torque",),
                 output_names=("motor_velocity",))


def main(argv: list[str] | None = None) -> int:
    """Print the per-sample costs and their ratios to the baseline; return 0."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    errors = (0.01 * rng.standard_normal(args.samples)).tolist()

    base = _per_call(_baseline, errors, args.repeats)
    print(f"baseline (bare Python function call): {base * 1e9:8.1f} ns/call")
    cases = {
        "update, linear (default design)": ControllerDesign(kp=74.9, ki=188.2),
        "update, clamped, back_calculation": ControllerDesign(
            kp=74.9, ki=188.2, u_clamp_min=-1e-3, u_clamp_max=1e-3,
            antiwindup_strategy="back_calculation"),
        "update, clamped, conditional_integration": ControllerDesign(
            kp=74.9, ki=188.2, u_clamp_min=-1e-3, u_clamp_max=1e-3,
            antiwindup_strategy="conditional_integration"),
    }
    for label, design in cases.items():
        ctrl = VelocityController(design)
        cost = _per_call(ctrl.update, errors, args.repeats)
        print(f"{label:42s}: {cost * 1e9:8.1f} ns/sample  ({cost / base:5.1f} x baseline)")

    n = min(args.samples, 20_000)
    plant = _two_mass_plant()
    design = ControllerDesign(kp=2.0, ki=20.0)
    ref = np.ones(n)
    best = math.inf
    for _ in range(max(1, args.repeats // 2)):
        start = time.perf_counter()
        simulate_closed_loop(plant, design, ref)
        best = min(best, time.perf_counter() - start)
    print(f"{'simulate_closed_loop (6-state plant)':42s}: {best / n * 1e9:8.1f} ns/sample  "
          f"({best / n / base:5.1f} x baseline)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
