"""Benchmark of the main job: wall time of ``flexarm demo`` by stage against the 10-minute target.

The demo's time is spent in lock-step simulation (identification and validation: every sample is
a round trip plant_sim -> velocity_controller -> plant_sim over DDS, with excitation,
frf_estimator and recorder reading the same samples), so its speed is set by that round trip.
The baseline, measured in the same run before and after the demo, is the raw ping-pong of
bench_sim.py (a pong process with plant_sim's lock-step protocol and an echo controller, both
on the EventsExecutor the nodes use): the ceiling of any lock-step loop across two processes
on this machine at this moment. The demo's lock-step rate (``joint_states`` samples in the bag
divided by the identification + validation wall time) is printed as a share of it, so a slow
machine shows up as a slow baseline, a slow graph as a small share.

    .venv/bin/python bench/bench_demo.py            # about 3-6 minutes
    .venv/bin/python bench/bench_demo.py --keep DIR # keep the demo's output in DIR
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import bench_sim  # noqa: E402 - the ping-pong baseline

from flexarm_ros.io.bags import read_bag  # noqa: E402

TARGET_SECONDS = 600.0  # issue 7: "the demo must finish in under 10 minutes on this machine"


def ping_pong(steps: int, repeats: int, workdir: Path) -> float:
    """Median raw lock-step ping-pong rate [round trips/s], EventsExecutor on both sides."""
    domain = 101 + os.getpid() % 100
    rates = [bench_sim.run_loop("pong", "events", steps, domain, workdir)["steps_per_s"]
             for _ in range(repeats)]
    return statistics.median(rates)


def run_demo(out: Path) -> tuple[dict, float]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    start = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "flexarm_ros.cli.main", "demo", "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    wall = time.monotonic() - start
    if proc.returncode != 0:
        raise SystemExit(f"the demo failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n"
                         f"{proc.stderr[-3000:]}")
    return json.loads((out / "summary.json").read_text()), wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="ping-pong round trips per run")
    parser.add_argument("--repeats", type=int, default=2, help="ping-pong runs before/after")
    parser.add_argument("--keep", type=Path, help="write the demo's output here (else a temp dir)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_demo_") as tmp:
        work = Path(tmp)
        before = ping_pong(args.steps, args.repeats, work)
        print(f"ping-pong before the demo: {before:,.0f} round trips/s", flush=True)
        out = args.keep or work / "demo"
        summary, wall = run_demo(out)
        after = ping_pong(args.steps, args.repeats, work)
        print(f"ping-pong after the demo:  {after:,.0f} round trips/s", flush=True)
        samples = int(read_bag(out / "bag", ["joint_states"], check=False)["joint_states"].count)
    stages = summary["stage_seconds"]
    loop_seconds = stages["identification"] + stages["validation"]
    rate = samples / loop_seconds
    baseline = statistics.mean([before, after])
    order = ["start nodes", "identification", "tuning", "validation", "stop nodes",
             "analysis of the bag"]  # summary.json's keys are sorted; print them as they ran
    names = [n for n in order if n in stages] + [n for n in stages if n not in order]
    rows = [(f"stage: {name}", f"{stages[name]:.1f} s") for name in names]
    rows += [
        ("demo wall time (summary)", f"{summary['wall_seconds']:.1f} s"),
        ("demo process wall time", f"{wall:.1f} s"),
        ("target", f"< {TARGET_SECONDS:.0f} s: "
                   f"{'PASS' if summary['wall_seconds'] < TARGET_SECONDS else 'FAIL'} "
                   f"({summary['wall_seconds'] / TARGET_SECONDS:.0%} of it)"),
        ("lock-step samples in the bag", f"{samples:,d} (joint_states)"),
        ("demo lock-step rate", f"{rate:,.0f} samples/s over identification + validation"),
        ("ping-pong baseline (mean)", f"{baseline:,.0f} round trips/s "
                                      f"(before {before:,.0f}, after {after:,.0f})"),
        ("demo rate / ping-pong", f"{rate / baseline:.0%}"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
