"""The main job end to end: ``flexarm demo`` on the simulated arm (issue: the main job).

Runs the README's main command once (all five load positions; several minutes), then checks

* the summary printed and ``summary.json`` agree with the report's ``analysis.json``;
* the final gains give Ms <= 1.4 (+1e-3) on all five ROMs, by a dense frequency sweep of the
  discrete loop (ZOH plant x the controller's own discrete frequency response) that shares
  nothing with the tuner's region code;
* the recorded velocity step matches the ROM's closed-loop prediction: e_rms below 5 sigma of
  the velocity noise (sigma = 0.002 rad/s in config/demo.yaml). The error of a correct model is
  S n, |S| <= 1.4, so about sigma; the rest of the bound covers the residual motion that the
  prediction (started from equilibrium) does not know;
* and that killing plant_sim mid-run ends the demo with a clear message, the controller keeps
  its starting gains and the bag written so far is readable.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.control import ControllerDesign
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim import DiscretePlant

ROOT = Path(__file__).resolve().parents[1]
NOISE_STD = 0.002  # [rad/s] config/demo.yaml plant_sim realism.velocity_noise_std

# The demo runs for several minutes: longer than the suite-wide per-test timeout.
pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(1500)]


def _demo(out: Path, *args: str, timeout: float = 900.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)  # the demo claims a domain of its own
    return subprocess.run(
        [sys.executable, "-m", "flexarm_ros.cli.main", "demo", "--out", str(out), *args],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout, check=False,
    )


def _node_children(parent: int, node: str) -> list[int]:
    """PIDs (oldest first) of the processes ``python -m flexarm_ros.nodes.<node>`` whose parent is
    ``parent`` (the demo started by the test): from /proc, not by name across the machine,
    where another run's nodes may be."""
    module = f"flexarm_ros.nodes.{node}"
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            argv = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, IndexError, ValueError):
            continue  # it has exited meanwhile
        if ppid == parent and module.encode() in argv:
            found.append(int(stat.parent.name))
    return sorted(found)


def _decoy(node: str) -> subprocess.Popen[bytes]:
    """A harmless process whose command line names ``node`` like a node of another run."""
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(900)", "-m",
                             f"flexarm_ros.nodes.{node}", "--ros-args"])


def _end(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10.0)


def _family() -> tuple[list, ControllerDesign]:
    cfg = read_ros_parameters(default_config_path("plant_sim.yaml"), "plant_sim")["model"]
    family = build_family(
        load_arm_parameters(default_config_path("arm.yaml")),
        tuple(cfg["positions"]), n_modes=int(cfg["n_modes"]), cutoff=float(cfg["cutoff"]),
        damping=float(cfg["damping"]),
        actuator=ActuatorModel(bandwidth=float(cfg["actuator_bandwidth"]),
                               damping=float(cfg["actuator_damping"])),
    )
    ctrl = read_ros_parameters(default_config_path("velocity_controller.yaml"),
                               "velocity_controller")
    design = ControllerDesign(
        kp=1.0, ki=1.0, dt=1.0 / float(ctrl["sample_rate"]),
        notch_frequency=float(ctrl["notch"]["frequency"]),
        notch_zero_damping=float(ctrl["notch"]["zero_damping"]),
        notch_pole_damping=float(ctrl["notch"]["pole_damping"]),
        lowpass_frequency=float(ctrl["lowpass"]["frequency"]),
    )
    return family.members(), design


def _peak_sensitivity(plant, design: ControllerDesign) -> float:  # noqa: ANN001
    """max |1 / (1 + C(e^jwT) P(e^jwT))| by a dense sweep, refined around the maximum."""
    dt = design.dt
    disc = DiscretePlant(plant, dt)
    iv = plant.output_index("motor_velocity")
    w = np.geomspace(1e-2, math.pi / dt * 0.9999, 200_000)
    for _ in range(3):
        p = disc.frequency_response(w)[iv, 0]
        s = 1.0 / (1.0 + design.frequency_response(w, discrete=True) * p)
        k = int(np.argmax(np.abs(s)))
        lo, hi = w[max(k - 2, 0)], w[min(k + 2, w.size - 1)]
        peak = float(np.abs(s[k]))
        w = np.linspace(lo, hi, 2001)
    return peak


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("demo")
    return out, _demo(out)


def test_demo_completes_and_report_agrees_with_summary(demo_run) -> None:  # noqa: ANN001
    out, proc = demo_run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("kp", "ki", "ms", "load_positions_mm", "e_rms", "e_pk_pk", "stage_seconds"):
        assert key in summary, key
    assert summary["load_positions_mm"] == [180.0, 185.0, 190.0, 195.0, 200.0]
    analysis = json.loads((out / "report" / "analysis.json").read_text())
    steps = [e for e in analysis["experiments"] if e["type"] == "step_reference"]
    assert steps, analysis["experiments"]
    assert summary["e_rms"] == pytest.approx(steps[-1]["e_rms"], rel=1e-12)
    assert summary["e_pk_pk"] == pytest.approx(steps[-1]["e_pk_pk"], rel=1e-12)
    assert f"kp = {summary['kp']:.6g}" in proc.stdout
    assert f"e_rms {summary['e_rms']:.3g}" in proc.stdout
    assert (out / "report" / "report.html").stat().st_size > 10_000
    # The 10-minute target is measured by bench/bench_demo.py, not asserted here (a loaded CI
    # machine is slower); the summary must account for the wall time by stage.
    stages = summary["stage_seconds"]
    assert {"start nodes", "identification", "tuning", "validation", "analysis of the bag"} <= set(
        stages), stages
    assert 0.0 < sum(stages.values()) <= summary["wall_seconds"] + 0.5
    assert sum(stages.values()) > 0.9 * summary["wall_seconds"], (stages, summary["wall_seconds"])
    idents = [e for e in analysis["experiments"] if e["type"] == "identification"]
    grid = [0.18, 0.185, 0.19, 0.195, 0.2]
    for period in (2500, 12500):  # the main and the low-frequency experiment at each position
        assert sorted(round(e["load_position"], 3) for e in idents
                      if e["period_samples"] == period) == grid, period
    assert len(idents) == 10
    # the tuner's gains reached the controller as one parameter event, P and I together
    from flexarm_ros.io.bags import read_bag

    events = read_bag(out / "bag", ["/parameter_events"])["/parameter_events"].fields["messages"]
    gains = [{p.name: p.value.double_value for p in m.changed_parameters} for m in events
             if m.node == "/velocity_controller"
             and {"gains.p", "gains.i"} & {p.name for p in m.changed_parameters}]
    assert gains == [{"gains.p": summary["kp"], "gains.i": summary["ki"]}], gains


def test_demo_gains_meet_ms_on_all_roms(demo_run) -> None:  # noqa: ANN001
    from flexarm_ros.io import load_frf

    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    members, design = _family()
    design = design.with_gains(summary["kp"], summary["ki"])
    peaks = [_peak_sensitivity(rom.plant, design) for rom in members]
    assert max(peaks) <= 1.4 + 1e-3, peaks
    assert max(peaks) > 1.3, peaks  # the design is not trivially detuned
    assert summary["ms"] == pytest.approx(peaks, abs=5e-3)  # measured-FRF design vs models
    # the summary's own figures: the ROM on a dense grid (an independent sweep here) and the
    # measured lines, both within Ms 1.4
    assert summary["ms_rom_dense"] == pytest.approx(peaks, rel=1e-4)
    assert max(summary["ms_rom_dense"]) <= 1.4
    assert len(summary["ms_measured_lines"]) == 5 and max(summary["ms_measured_lines"]) <= 1.4
    # every binding/near-binding peak of the design lies on measured, resolving lines
    peaks_checked = summary["peak_coverage"]
    assert peaks_checked and all(p["in_band"] and p["resolved"] for p in peaks_checked), \
        peaks_checked
    assert summary["binding_measured"] is True and summary["coverage_warnings"] == []
    # the design binds where the 200 mm FRF has lines (the low-frequency experiment's band)
    binding = summary["tuning"]["binding"]["frequency"]
    merged = [load_frf(f) for f in summary["frf_files"]]
    assert all(f.omega[0] < binding < f.omega[-1] for f in merged), binding


def test_demo_step_matches_prediction(demo_run) -> None:  # noqa: ANN001
    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    # From equilibrium (settle_time) the prediction error is the velocity noise seen through the
    # loop: measured 1.003 sigma; 2 sigma leaves room for 1.7 sigma of anything systematic.
    assert summary["e_rms"] < 2.0 * NOISE_STD, summary
    # the validation runs at the worst case of the design: the largest Ms, ties (within 1e-3)
    # to the larger load position
    positions = [mm / 1000.0 for mm in summary["load_positions_mm"]]
    top = max(summary["ms"])
    worst = max(p for p, m in zip(positions, summary["ms"], strict=True) if m >= top - 1e-3)
    assert summary["step"]["load_position"] == pytest.approx(worst)
    # the disturbance test starts once the step's ringing has died out (disturbance_settle_time)
    assert summary["disturbance"]["e_rms"] < 5.0 * NOISE_STD, summary["disturbance"]


def test_killing_plant_sim_ends_demo_cleanly(tmp_path: Path) -> None:
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.cli.main", "demo", "--out", str(tmp_path),
         "--positions", "0.19"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    # plant_sim look-alikes of "another run", started before and after the demo's own: the test
    # must kill the demo's plant_sim (found by parent PID), never one of these.
    decoys = [_decoy("plant_sim")]
    try:
        deadline = time.monotonic() + 120.0
        pid = None
        while time.monotonic() < deadline and pid is None and proc.poll() is None:
            time.sleep(0.5)
            mine = _node_children(proc.pid, "plant_sim")
            if mine and len(decoys) == 1:
                decoys.append(_decoy("plant_sim"))  # from now on the newest 'plant_sim'
            log = tmp_path / "logs" / "frf_estimator.log"
            if mine and log.exists() and (tmp_path / "bag").exists():
                pid = mine[-1]
        ended = proc.communicate()[1][-2000:] if proc.poll() is not None else "still running"
        assert pid is not None, f"plant_sim never started; the demo: {ended}"
        # mid-identification: the estimator measures (a fixed wait after the start of the
        # processes can end before a loaded machine has started the loop)
        while (time.monotonic() < deadline + 180.0 and proc.poll() is None
               and "measurement of run" not in log.read_text(errors="replace")):
            time.sleep(0.5)
        time.sleep(3.0)
        assert proc.poll() is None, f"the demo ended by itself: {proc.communicate()[1][-2000:]}"
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120.0)
        assert all(d.poll() is None for d in decoys), "a process the demo did not start was hit"
    finally:
        if proc.poll() is None:
            proc.kill()
        for decoy in decoys:
            _end(decoy)
    assert proc.returncode == 1, stdout[-2000:] + stderr[-2000:]
    assert "plant_sim" in stderr and "exited unexpectedly" in stderr, stderr[-2000:]
    from flexarm_ros.io.bags import read_bag

    bag = read_bag(tmp_path / "bag")
    assert len(bag["/joint_states"].log_time) > 100
    # no gain change of the controller in /parameter_events (its ~/state is off while the
    # demo identifies; test_demo_completes_... sees the tuner's gains there)
    events = bag["/parameter_events"].fields["messages"]
    changed = {p.name for m in events if m.node == "/velocity_controller"
               for p in m.changed_parameters}
    assert not changed & {"gains.p", "gains.i"}, "the controller's gains changed although no tuning ran"


def test_bag_analysis_reproduces_online_frfs_and_resonances(demo_run) -> None:  # noqa: ANN001
    """The FRF from the bag equals the frf_estimator's; the fitted first two resonances are
    within 0.5 % of the ROM's (issue: recording and offline analysis, end to end)."""
    from flexarm_ros.io import load_frf

    out, proc = demo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    analysis = json.loads((out / "report" / "analysis.json").read_text())
    idents = [e for e in analysis["experiments"] if e["type"] == "identification"]
    assert len(idents) == 10  # main and low-frequency experiment at each of five positions
    for exp in idents:
        mm = round(1000.0 * exp["load_position"], 3)
        tag = "" if exp["period_samples"] == 2500 else "_low"
        online = load_frf(out / "frf" / f"frf_{mm:g}mm{tag}.npz")
        offline = load_frf(out / "report" / exp["frf_file"])
        np.testing.assert_allclose(offline.omega, online.omega, rtol=1e-12)
        for name in online.output_names:
            a = online.frf[online.output_index(name)]
            b = offline.frf[offline.output_index(name)]
            assert np.max(np.abs(a - b) / np.abs(a)) < 1e-9, (mm, name)
        if tag:
            continue  # 0.4-4 Hz: below the first resonance
        modes = exp["fit"]["modes"]
        for mode in modes[:2]:
            assert abs(mode["rom_relative_error"]) < 5e-3, (mm, mode)


def test_killing_the_tuner_during_the_service_call_keeps_the_old_gains(tmp_path: Path) -> None:
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.cli.main", "demo", "--out", str(tmp_path),
         "--positions", "0.19"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    decoys = [_decoy("tuner")]  # a tuner of "another run": never the one to kill
    try:
        deadline = time.monotonic() + 400.0
        pid = None
        while time.monotonic() < deadline and pid is None and proc.poll() is None:
            time.sleep(0.2)
            log = tmp_path / "logs" / "tuner.log"
            # the tuner runs from the start; the tuning begins when it loads the FRFs
            if log.exists() and "~/load_frf: Plant set loaded" in log.read_text(errors="replace"):
                mine = _node_children(proc.pid, "tuner")
                if mine:
                    pid = mine[-1]
        assert pid is not None, "the tuner never loaded the FRFs"
        decoys.append(_decoy("tuner"))
        time.sleep(0.3)  # the demo calls ~/tune right after ~/load_frf: kill it while tuning
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=180.0)
        assert all(d.poll() is None for d in decoys), "a process the demo did not start was hit"
    finally:
        if proc.poll() is None:
            proc.kill()
        for decoy in decoys:
            _end(decoy)
    assert proc.returncode == 1, stdout[-2000:] + stderr[-2000:]
    assert "tuner" in stderr, stderr[-2000:]
    from flexarm_ros.io.bags import read_bag

    bag = read_bag(tmp_path / "bag")
    # Every parameter change of the controller is in /parameter_events (recorded from the
    # start; the finished demo's bag has the tuner's gains.p/gains.i there): none of gains.
    events = bag["/parameter_events"].fields["messages"]
    changed = {p.name for m in events if m.node == "/velocity_controller"
               for p in m.changed_parameters}
    assert not changed & {"gains.p", "gains.i"}, changed
    if "/velocity_controller/state" in bag:  # (the per-sample record is off while identifying)
        state = bag["/velocity_controller/state"]
        names = list(state.fields["name"])
        kp = state.fields["position"][:, names.index("kp")]
        ki = state.fields["position"][:, names.index("ki")]
        assert np.all(kp == 0.05) and np.all(ki == 0.02), "the controller left its starting gains"
