"""``flexarm demo``: the paper's whole workflow, live in the node graph, on the simulated arm.

The demo starts ``plant_sim`` (lock-step simulated time by default, real time on request),
``velocity_controller`` (conservative starting gains), ``excitation``, ``frf_estimator``,
``tuner`` and ``recorder`` as separate processes on a DDS domain of their own, and orchestrates
them over ROS interfaces only (parameters, services, topics):

1. identification: for each load position of the design grid (``load_position`` set live on
   ``plant_sim``), a multisine experiment with the excitation at the torque input; the
   ``frf_estimator`` saves the averaged FRF of motor velocity and arm acceleration; then a
   low-frequency experiment per position (``demo.yaml`` ``low_frequency``: a longer period, so
   that lines lie where the PI loop's low-frequency |S| peak is), merged with the main FRF
   below its first line (``frf_<mm>mm_merged.npz``);
2. tuning: the ``tuner`` (running from the start on the ROM family) takes the measured FRFs
   (``plants.frf_files`` + ``tuner/load_frf``), then ``tuner/tune`` computes the H-infinity
   region for the measured FRFs and the ROMs (Ms < 1.4) and sets ``gains.p`` and ``gains.i`` on the
   controller in one atomic request;
3. validation: a velocity step and a step input disturbance (the controller's built-in test
   signals) at the worst-case load position, recorded;
4. the recorder closes the bag, ``flexarm analyze`` writes the HTML report, and a summary is
   printed and written to ``DIR/summary.json`` (with Ms on the measured lines and on a dense
   grid of the ROM, and where the design binds: ``peak_coverage``).

Everything the nodes use comes from the config directory (``config/<node>.yaml`` plus the
per-node overrides of ``config/demo.yaml``). Ctrl-C stops every node cleanly and keeps the bag.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from flexarm_ros.cli.graph import GraphError, NodeGraph, claim_domain, graph_env
from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.errors import ConfigError, FlexarmError
from flexarm_ros.io.loop_topics import graph_parameters
from flexarm_ros.model.arm import read_ros_parameters

__all__ = ["DemoError", "add_parser", "run"]

NODES = ("plant_sim", "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder")


class DemoError(FlexarmError):
    """A stage of the demo failed (the message says which and why)."""


def add_parser(subparsers: Any) -> None:  # noqa: ANN401 - argparse's private type
    """Register ``flexarm demo``."""
    parser = subparsers.add_parser(
        "demo",
        help="run the simulated identification-and-tuning workflow in the node graph",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory")
    parser.add_argument("--config-dir", type=Path, default=None,
                        help="directory with <node>.yaml and demo.yaml (default: the package's)")
    parser.add_argument("--real-time", action="store_true",
                        help="run plant_sim in real time instead of lock-step simulated time")
    parser.add_argument("--positions", type=float, nargs="+", default=None, metavar="METRES",
                        help="load positions to identify (default: demo.yaml's grid)")
    parser.set_defaults(func=run)


class _Stages:
    """Wall time per stage, printed as it goes."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.t0 = time.monotonic()
        self._name: str | None = None
        self._start = 0.0

    def begin(self, name: str) -> None:
        self.end()
        self._name, self._start = name, time.monotonic()
        print(f"[demo {self.elapsed():6.1f} s] == {name} ==", flush=True)

    def end(self) -> None:
        if self._name is not None:
            self.seconds[self._name] = round(time.monotonic() - self._start, 2)
            self._name = None

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    def say(self, text: str) -> None:
        print(f"[demo {self.elapsed():6.1f} s] {text}", flush=True)


def _demo_settings(config_dir: Path) -> dict[str, Any]:
    settings = read_ros_parameters(config_dir / "demo.yaml", "flexarm_demo")
    if not isinstance(settings, dict):
        msg = f"{config_dir / 'demo.yaml'} has no 'flexarm_demo' block."
        raise ConfigError(msg)
    return settings


def run(args: argparse.Namespace) -> int:
    """Run the demo; returns the exit code (0 on success)."""
    config_dir = (args.config_dir or default_config_path("demo.yaml").parent).resolve()
    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    for name in (*NODES, "demo"):
        if not (config_dir / f"{name}.yaml").is_file():
            print(f"ERROR: {config_dir / (name + '.yaml')} is missing.", file=sys.stderr)
            return 2
    settings = _demo_settings(config_dir)
    positions = [float(p) for p in (args.positions or settings.get("load_positions", []))]
    if not positions:
        print("ERROR: no load positions to identify (demo.yaml load_positions).", file=sys.stderr)
        return 2
    try:
        domain, lock = claim_domain(probe=True)
    except GraphError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 1
    env = graph_env(domain)
    import os
    import signal

    # Ctrl-C and SIGTERM both end the demo through the KeyboardInterrupt path below (stop
    # every node, keep the bag), also when SIGINT was ignored at start (a background job of a
    # non-interactive shell inherits SIGINT ignored).
    def interrupt(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal API
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, interrupt)

    from rclpy.executors import ExternalShutdownException

    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    graph = NodeGraph(config_dir=config_dir, log_dir=out / "logs", env=env,
                      overrides=config_dir / "demo.yaml")
    stages = _Stages()
    stages.say(f"DDS domain {domain} (localhost only); config {config_dir}; output {out}")
    orchestrator = None
    code = 1
    summary: dict[str, Any] = {}
    try:
        stages.begin("start nodes")
        # one timing mode (hence one QoS rule) and one rate, the plant's, for every loop node
        timing = "real_time" if args.real_time else "lock_step"
        rate = read_ros_parameters(config_dir / "plant_sim.yaml", "plant_sim").get("sample_rate")
        loop_args = [arg for name, value in graph_parameters(timing, rate).items()
                     for arg in ("-p", f"{name}:={value}")]
        graph.start("plant_sim", *loop_args, "-p", f"load_position:={positions[0]}")
        # In real time plant_sim publishes the samples in bursts (a timer cannot fire at 5 kHz):
        # the excitation's values, sent lead_samples ahead on receipt of a sample, reach the
        # controller after the later samples of a burst, so it applies the latest value (the
        # estimator divides by the measured torque, so the FRF does not depend on which).
        sync = [] if timing == "lock_step" else ["-p", "additive_input.synchronous:=false"]
        graph.start("velocity_controller", *loop_args, *sync,
                    "-r", "torque_offset:=excitation/signal")
        # (All at the same priority: readers of the lock-step samples run at a lower one, the
        # loop outran them by more than their 1000-sample histories and samples were lost.)
        graph.start("excitation", *loop_args)
        graph.start("frf_estimator", *loop_args)
        graph.start("recorder", "-p", f"output:={out / 'bag'}")
        # the ROM family (tuner.yaml plants.family) until the FRFs are measured: the
        # orchestrator then sets plants.frf_files and calls ~/load_frf (one tuner process for
        # the whole run). The design meets Ms on the measured lines AND on the models (dense
        # grids): the lines alone let the optimum put a sharp |S| peak between two lines.
        graph.start("tuner")
        from flexarm_ros.cli._demo_ros import Orchestrator

        orchestrator = Orchestrator(graph, stages, synchronous=not sync)
        orchestrator.wait_ready(timeout=float(settings.get("start_timeout", 60.0)))
        summary = orchestrator.run_workflow(out, positions, settings)
        stages.begin("stop nodes")
        orchestrator.stop_recorder()
        orchestrator.close()
        orchestrator = None
        codes = graph.stop_all(["recorder", "tuner", "excitation", "frf_estimator",
                                "velocity_controller", "plant_sim"])
        bad = {n: c for n, c in codes.items() if c not in (0, None)}
        if bad:
            stages.say(f"nodes that exited with an error code: {bad}")
        stages.begin("analysis of the bag")
        from flexarm_ros.cli.analyze_cmd import analyze_bag

        analysis = analyze_bag(out / "bag", out / "report", config_dir=config_dir,
                               progress=lambda text: stages.say(text.strip()))
        stages.end()
        summary.update(_validation_figures(analysis))
        summary["report"] = str(out / "report" / "report.html")
        summary["bag"] = str(out / "bag")
        summary["stage_seconds"] = stages.seconds
        summary["wall_seconds"] = round(stages.elapsed(), 2)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
        _print_summary(summary)
        code = 0
    except (KeyboardInterrupt, ExternalShutdownException):
        stages.say("interrupted: stopping every node (the bag is kept)")
        code = 130
    except (GraphError, DemoError, FlexarmError) as err:
        print(f"ERROR: {err}", file=sys.stderr)
        code = 1
    finally:
        if orchestrator is not None:
            try:
                orchestrator.stop_recorder()
            except Exception as err:  # noqa: BLE001 - best effort while shutting down
                print(f"[demo] could not stop the recorder cleanly: {err}", file=sys.stderr)
            orchestrator.close()
        graph.stop_all(["recorder", "tuner", "excitation", "frf_estimator",
                        "velocity_controller", "plant_sim"])
        if code != 0 and (out / "bag").exists():
            print(f"[demo] the bag recorded so far is in {out / 'bag'}", file=sys.stderr)
        if lock is not None:
            lock.close()
    return code


def _validation_figures(analysis: dict[str, Any]) -> dict[str, Any]:
    figures: dict[str, Any] = {}
    for exp in analysis.get("experiments", []):
        kind = exp.get("type")
        if kind in ("step_reference", "step_disturbance"):
            key = "step" if kind == "step_reference" else "disturbance"
            figures[key] = {k: exp.get(k) for k in
                            ("e_rms", "e_pk_pk", "overshoot", "settling_time", "load_position")}
    step = figures.get("step", {})
    figures["e_rms"] = step.get("e_rms")
    figures["e_pk_pk"] = step.get("e_pk_pk")
    return figures


def _fmt(value: Any, spec: str) -> str:  # noqa: ANN401
    if isinstance(value, (int, float)) and math.isfinite(value):
        return format(value, spec)
    return "n/a"


def _print_summary(s: dict[str, Any]) -> None:
    print("")
    print("=== flexarm demo summary ===")
    print(f"gains: kp = {_fmt(s.get('kp'), '.6g')} N m s/rad, ki = {_fmt(s.get('ki'), '.6g')} N m/rad"
          f" (feasible: {s.get('feasible')})")
    dense = s.get("ms_rom_dense") or [math.nan] * len(s.get("ms", []))
    lines = s.get("ms_measured_lines") or [math.nan] * len(s.get("ms", []))
    for mm, ms, on_lines, on_rom in zip(s.get("load_positions_mm", []), s.get("ms", []), lines,
                                        dense):
        print(f"  Ms at {mm:.0f} mm: {_fmt(ms, '.4f')} (tuner), {_fmt(on_lines, '.4f')} on the "
              f"measured lines, {_fmt(on_rom, '.4f')} on a dense grid of the ROM")
    for p in s.get("peak_coverage", []):
        print(f"  peak {p['plant']} {p['constraint']} at {p['frequency']:.4g} rad/s "
              f"(|S|/gamma {p['ratio']:.4f}): "
              + ("measured, resolved" if p["covered"] else
                 ("OUTSIDE the measured band" if not p["in_band"] else "NOT resolved"))
              + f" (band {p['band'][0]:.4g}-{p['band'][1]:.4g} rad/s, line spacing "
              f"{_fmt(p['line_spacing'], '.4g')}, width {_fmt(p['width'], '.4g')} rad/s)")
    for key, label in (("step", "velocity step"), ("disturbance", "input-disturbance step")):
        f = s.get(key) or {}
        over = f.get("overshoot")
        over = 100.0 * over if isinstance(over, (int, float)) else over
        print(f"{label}: overshoot {_fmt(over, '.3g')} %, settling time "
              f"{_fmt(f.get('settling_time'), '.3g')} s, e_rms {_fmt(f.get('e_rms'), '.3g')}, "
              f"e_pk-pk {_fmt(f.get('e_pk_pk'), '.3g')}")
    print("stage wall times: " + ", ".join(f"{k} {v:.1f} s" for k, v in s["stage_seconds"].items()))
    print(f"total wall time: {s['wall_seconds']:.1f} s")
    print(f"report: {s['report']}")
