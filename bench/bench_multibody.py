"""Benchmark of the multibody bench-arm plant (Exudyn) beside the ROM simulator, same run.

Run from the repository root::

    .venv/bin/python bench/bench_multibody.py              # 4, 8, 12 elements (about 1-3 min)
    .venv/bin/python bench/bench_multibody.py --samples 500 --elements 8

For 4, 8 and 12 ANCF elements: samples per second of the stepwise co-simulation
(``measure(); apply(u); advance()`` per 200 us sample, what plant_sim would do) and of the batch
mode (``simulate``: one solver call, torque from a buffer), with the sub-steps that keep the
generalized-alpha period error below 0.1 % up to 5000 rad/s (10 steps of 20 us), for both Newton
strategies: modified Newton with one Jacobian per sample, kept while Newton contracts (the
default), and a fresh Jacobian in every step. The last column is the largest difference between
the stepwise and the batch readings relative to each signal's range (0: bitwise equal). The
baseline measured in the same run is the ROM simulator (``flexarm_ros.sim.PlantSimulator`` on
the config/arm.yaml family, 26 states) stepping the same torque sequence.

Target (issue 15): stepwise >= 5000 samples/s (1x real time at 5 kHz) for 8 elements with the
accuracy sub-steps. The script exits 1 when the target is missed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DT = 2e-4
TARGET = 5000.0  # samples/s, stepwise, 8 elements


def _commands(samples: int):  # noqa: ANN202
    import numpy as np

    rng = np.random.default_rng(0)
    return 0.5 * np.where(rng.random(samples) < 0.5, -1.0, 1.0)


def _rom_rate(samples: int, repeats: int) -> float:
    import math

    from flexarm_ros.model.arm import load_arm_parameters
    from flexarm_ros.model.family import build_family
    from flexarm_ros.model.rom import ActuatorModel
    from flexarm_ros.sim.plant_simulator import PlantSimulator

    family = build_family(
        load_arm_parameters(ROOT / "config" / "arm.yaml"), n_modes=11, damping=0.015,
        actuator=ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7),
    )
    u = [float(v) for v in _commands(samples)]
    best = 0.0
    for _ in range(repeats):
        sim = PlantSimulator(family, DT, load_position=0.19)
        t0 = time.perf_counter()
        for v in u:
            sim.measure()
            sim.apply(v)
            sim.advance()
        best = max(best, samples / (time.perf_counter() - t0))
    return best


def _multibody_rates(elements: int, samples: int, repeats: int, per_step: bool):  # noqa: ANN202
    import numpy as np

    from flexarm_ros.multibody import (
        BenchArmParameters,
        IntegratorSettings,
        MultibodyPlant,
        StageParameters,
    )

    params = BenchArmParameters(
        stage=StageParameters(elements=elements, stiffness_damping=2.8e-5),
        integrator=IntegratorSettings(jacobian_update_per_step=per_step),
    )
    u = _commands(samples)
    us = [float(v) for v in u]
    best_step = best_batch = 0.0
    diff = 0.0
    for _ in range(repeats):
        plant = MultibodyPlant(params)
        rows = []
        t0 = time.perf_counter()
        for v in us:
            r = plant.measure()
            rows.append((r.position, r.velocity, r.effort, r.acceleration))
            plant.apply(v)
            plant.advance()
        best_step = max(best_step, samples / (time.perf_counter() - t0))
        status_step = plant.status()
        plant = MultibodyPlant(params)
        t0 = time.perf_counter()
        batch = plant.simulate(u)
        best_batch = max(best_batch, samples / (time.perf_counter() - t0))
        status_batch = plant.status()
        step = np.asarray(rows)
        scale = np.maximum(np.max(np.abs(step), axis=0), 1e-300)
        diff = float(np.max(np.abs(step - batch) / scale))
    return best_step, best_batch, diff, status_step, status_batch


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=1000, help="samples per run")
    parser.add_argument("--repeats", type=int, default=2, help="runs per kind (best is kept)")
    parser.add_argument("--elements", default="4,8,12", help="comma-separated element counts")
    args = parser.parse_args(argv)
    elements = [int(e) for e in args.elements.split(",")]

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"{args.samples} samples of {DT * 1e6:.0f} us, best of {args.repeats}")
    from flexarm_ros.multibody import EXUDYN_MODULE, IntegratorSettings

    integ = IntegratorSettings()
    print(f"exudyn module {EXUDYN_MODULE}; {integ.steps_per_sample} sub-steps per sample "
          f"(h = {integ.step_size * 1e6:.0f} us, period error "
          f"{(integ.max_frequency * integ.step_size) ** 2 / 12:.3%} at "
          f"{integ.max_frequency:.0f} rad/s)")
    rom = _rom_rate(args.samples * 5, args.repeats)
    print(f"baseline: ROM PlantSimulator (26 states) {rom:,.0f} samples/s\n")
    header = f"{'elements':>8}  {'newton':<18} {'stepwise/s':>11} {'us/sample':>10} " \
             f"{'batch/s':>9} {'jac/sample':>10} {'it/step':>8} {'step-batch':>10}"
    print(header)
    print("-" * len(header))
    target_rate = None
    for n in elements:
        for per_step in (False, True):
            step, batch, diff, st, _ = _multibody_rates(n, args.samples, args.repeats, per_step)
            label = "Jacobian per step" if per_step else "Jacobian per sample"
            jac = st["jacobian_updates"] / max(st["step"], 1)
            its = st["newton_steps"] / max(st["step"] * st["steps_per_sample"], 1)
            print(f"{n:>8}  {label:<18} {step:>11,.0f} {1e6 / step:>10.0f} {batch:>9,.0f} "
                  f"{jac:>10.2f} {its:>8.2f} {diff:>10.1e}")
            if n == 8:
                target_rate = max(target_rate or 0.0, step)
    print()
    if target_rate is None:
        print("target not measured (8 elements not in --elements)")
        return 0
    ok = target_rate >= TARGET
    print(f"stepwise, 8 elements, accuracy sub-steps: {target_rate:,.0f} samples/s = "
          f"{target_rate * DT:.2f}x real time, {target_rate / rom:.3f} of the ROM simulator: "
          f"{'PASS' if ok else 'FAIL'} (target >= {TARGET:.0f} samples/s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
