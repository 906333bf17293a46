"""Benchmark of the identification core: FRF update per period and the 25th-order fit.

Run from the repository root::

    .venv/bin/python bench/bench_ident.py

Prints, for a 5 kHz loop,

* the cost of the streaming FRF update for one completed period (block push, sample-by-sample
  push, and ``estimate()``), against the period's duration (the ratio must stay far below 1 for
  on-line use), with a plain ``numpy.fft.rfft`` of the same period as a baseline measured in the
  same run;
* the time of an order-25 fit (z domain, one integrator, SK iterations + Levenberg-Marquardt) on
  999 lines, with a baseline dense least-squares solve of one SK step's size.

Timings are medians of repeated runs; on a loaded 2-core machine read them as orders of
magnitude (set ``OPENBLAS_NUM_THREADS=1`` to avoid BLAS thread contention).
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flexarm_ros.ident import (  # noqa: E402
    StreamingFrf,
    design_multisine,
    estimate_frf,
    fit_frf,
)
from flexarm_ros.model.plant import Plant  # noqa: E402
from flexarm_ros.sim.discrete import DiscretePlant  # noqa: E402

FS = 5000.0


def _median_time(func: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _plant() -> Plant:
    """A 25-state flexible-arm-like velocity plant (actuator, rigid body, 11 modes)."""
    hz = np.array([40, 150, 320, 520, 760, 1000, 1250, 1500, 1750, 2000, 2250.0])
    zeta = np.array([0.03, 0.02, 0.015, 0.01, 0.012, 0.02, 0.015, 0.025, 0.01, 0.02, 0.015])
    gain = np.array([0.6, 0.3, 0.2, 0.12, 0.08, 0.06, 0.05, 0.04, 0.03, 0.025, 0.02]) / 0.065
    wa = 2 * np.pi * 1200.0
    n = 25
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    c = np.zeros((2, n))
    a[0, 1], a[1, 0], a[1, 1], b[1, 0] = 1.0, -(wa**2), -1.4 * wa, wa**2
    a[2, 0] = 1 / 0.065
    c[0, 2] = 1.0
    c[1, 0] = 0.19 / 0.065
    for i, (f, z, g) in enumerate(zip(hz, zeta, gain, strict=True)):
        w = 2 * np.pi * f
        q, qd = 3 + 2 * i, 4 + 2 * i
        a[q, qd], a[qd, q], a[qd, qd], a[qd, 0] = 1.0, -(w**2), -2 * z * w, np.sqrt(g)
        c[0, qd] = np.sqrt(g)
        phi_s = 0.15 * np.sqrt(g) * (-1) ** i
        c[1, q], c[1, qd] = -phi_s * w**2, -phi_s * 2 * z * w
        c[1, 0] += phi_s * np.sqrt(g)
    return Plant(a, b, c, np.zeros((2, 1)), input_names=("torque",),
                 output_names=("motor_velocity", "arm_acceleration"))


def bench_frf(period_samples: int) -> None:
    design = design_multisine(sample_rate=FS, period_samples=period_samples,
                              band_hz=(FS / period_samples, 0.999 * FS / 2), rms=1.0)
    periods = 12
    u = np.tile(design.samples(), periods)
    y = DiscretePlant(_plant(), 1 / FS).simulate(u, x0=np.zeros(25)).T
    y = y + np.random.default_rng(0).standard_normal(y.shape) * np.array([[1e-3], [0.2]])
    duration = period_samples / FS
    n = period_samples

    def block_update() -> None:
        stream = StreamingFrf.from_design(design, n_outputs=2, transient_periods=0,
                                          use_reference=True)
        for k in range(periods):
            sl = slice(k * n, (k + 1) * n)
            stream.push(u[sl], y[:, sl], u[sl])
            if stream.periods_averaged >= 2:
                stream.estimate()

    def block_push_only() -> None:
        stream = StreamingFrf.from_design(design, n_outputs=2, transient_periods=0,
                                          use_reference=True)
        for k in range(periods):
            sl = slice(k * n, (k + 1) * n)
            stream.push(u[sl], y[:, sl], u[sl])

    def sample_update() -> None:
        stream = StreamingFrf.from_design(design, n_outputs=2, transient_periods=0,
                                          use_reference=True)
        for k in range(3 * n):
            stream.push(u[k], y[:, k], u[k])

    def fft_baseline() -> None:
        stack = np.vstack([u[:n], y[:, :n], u[:n]])
        for _ in range(periods):
            np.fft.rfft(stack, axis=-1)

    per_block = _median_time(block_update, 5) / periods
    per_push = _median_time(block_push_only, 5) / periods
    per_sample_period = _median_time(sample_update, 3) / 3
    fft = _median_time(fft_baseline, 20) / periods
    batch = _median_time(
        lambda: estimate_frf(u, y, design=design, reference=u, transient_periods=0), 5
    )
    print(f"FRF, N = {n} samples ({duration * 1e3:.0f} ms period), {len(design.lines)} lines, "
          "2 outputs + reference:")
    print(f"  baseline numpy rfft of one period (4 rows) : {fft * 1e6:9.1f} us")
    print(f"  streaming push of one period (block)        : {per_push * 1e6:9.1f} us  "
          f"({per_push / fft:.1f} x rfft)")
    print(f"  streaming update per period, push+estimate  : {per_block * 1e6:9.1f} us  "
          f"ratio to period {per_block / duration:.2e}  ({per_block / fft:.1f} x rfft)")
    print(f"  streaming, sample-by-sample pushes, per period: {per_sample_period * 1e3:7.1f} ms  "
          f"ratio to period {per_sample_period / duration:.2e}")
    print(f"  batch estimate_frf of {periods} periods          : {batch * 1e3:9.2f} ms")


def bench_fit() -> None:
    design = design_multisine(sample_rate=FS, period_samples=2000, band_hz=(2.5, 2497.5),
                              rms=1.0)
    u = np.tile(design.samples(), 18)
    y = DiscretePlant(_plant(), 1 / FS).simulate(u, x0=np.zeros(25)).T
    y = y + np.random.default_rng(1).standard_normal(y.shape) * np.array([[1e-3], [0.2]])
    est = estimate_frf(u, y, design=design, transient_periods=10,
                       output_names=("motor_velocity", "arm_acceleration"))
    lines = len(design.lines)
    rng = np.random.default_rng(2)
    a = rng.standard_normal((2 * 2 * lines, 77))
    rhs = rng.standard_normal(2 * 2 * lines)
    base = _median_time(lambda: np.linalg.lstsq(a, rhs, rcond=None), 20)
    one = _median_time(lambda: fit_frf(est, order=25, integrators=1, domain="z",
                                       outputs=["motor_velocity"]), 3)
    two = _median_time(lambda: fit_frf(est, order=25, integrators=1, domain="z"), 3)
    vf_only = _median_time(lambda: fit_frf(est, order=25, integrators=1, domain="z",
                                           refine=False), 3)
    fit = fit_frf(est, order=25, integrators=1, domain="z")
    print(f"Fit, order 25 (1 integrator), z domain, {lines} lines:")
    print(f"  baseline dense lstsq ({a.shape[0]} x {a.shape[1]})      : {base * 1e3:8.2f} ms")
    print(f"  SK iterations only, 2 outputs            : {vf_only * 1e3:8.1f} ms "
          f"({vf_only / base:.0f} x baseline)")
    print(f"  SK + LM, 1 output (motor_velocity)       : {one * 1e3:8.1f} ms")
    print(f"  SK + LM, 2 outputs                       : {two * 1e3:8.1f} ms "
          f"({two / base:.0f} x baseline), reduced chi2 {fit.reduced_chi2:.3f}, "
          f"{fit.iterations} SK iterations")
    wn = fit.modes.natural_frequency[:2] / (2 * np.pi)
    zeta = fit.modes.damping[:2]
    print(f"  first modes: {wn[0]:.4f} Hz zeta {zeta[0]:.5f}, {wn[1]:.4f} Hz zeta {zeta[1]:.5f} "
          "(truth 40 Hz 0.03, 150 Hz 0.02)")


def main() -> int:
    for n in (1000, 5000):
        bench_frf(n)
    bench_fit()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
