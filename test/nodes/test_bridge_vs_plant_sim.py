"""drive_bridge + emulated CiA 402 drive as a drop-in for plant_sim, with the real nodes.

1. A velocity step of the velocity_controller node through the bridge matches the same
   experiment on plant_sim within the timing and quantisation error derived below.
2. Issue 8's must-show: the multisine experiment of the identification issue, run with the real
nodes (velocity_controller closing a P loop, excitation at its additive torque input,
frf_estimator) once against ``plant_sim`` and once against ``drive_bridge`` talking CANopen to
the emulated drive (``flexarm_ros.testing.cia402_emulator``, a separate process on a
``udp_multicast`` bus), gives the same FRF within its confidence bounds.

Both plants are the same ROM (an NPZ plant file from config/arm.yaml at 0.19 m) with the same
sensor noise levels (independent seeds), both in lock-step at the bridge's 1 kHz. What differs
is the whole drive path: CiA 402 state machine, PDO mapping, SYNC, scaling to drive units and
back, the drive's quantisation (torque in per-mille of the rated torque, velocity in
encoder counts/s, acceleration in mm/s^2) and the drive's one-sample command delay (the
command answering sample k is latched at SYNC k+1). The delay lies inside the loop, before the
measured torque (``effort`` = 0x6077, the torque the drive applied over the previous sample),
so the plant's FRF from measured torque to velocity and acceleration is unchanged; were the
torque misaligned by one sample, the FRF would be off by ``exp(-j w T)``, tens of standard
deviations at every line above a few Hz.

Velocity step (1): the controller node (PI, notch and low-pass off) with a built-in step on the
rigid-coupling ROM with two flexible modes, once on plant_sim (noise and quantisation off) and
once through the bridge. Offline references with :class:`flexarm_ros.control.VelocityController`
and :class:`flexarm_ros.sim.PlantSimulator`: the loop with the command applied at once
(plant_sim's lock-step timing) and with the drive's one-sample delay. plant_sim must equal the
first to 1e-9; the bridge must equal the second within the quantisation bound
``q_v/2 (1 + sum|h_v|) + q_tau/2 sum|h_tau|`` (h_v, h_tau: the delayed loop's velocity responses
to a unit impulse of measurement and of torque error, the worst case of errors bounded by half a
unit per sample); so bridge and plant_sim differ by at most the timing error
``max|v_delayed - v_immediate|`` plus that bound.

Statistics (2). Each FRF estimate has variance sigma^2 per line from M periods; the two runs are
independent, so ``z^2 = |P_b - P_s|^2 / (sigma_b^2 + sigma_s^2)`` follows approximately
F(2, nu) with nu = 4 (M - 1) (both variances estimated). The test checks that at least 85 %
of the lines lie within the 95 % circle of the difference (expected: 95 %; the binomial
standard deviation over the ~450 lines is 1 %), that no line lies beyond z = 5.5 (the chance
of that for one line is (1 + 5.5^2 * 2 / nu)^(-nu/2) ~ 1e-6 for nu = 20), and that where the
signal-to-noise ratio is high the two agree to a fraction of a percent.
"""

from __future__ import annotations

import json
import math
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.stats
from nodeproc import Probe, Processes, node_command, node_env, params
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.control import ControllerDesign, VelocityController
from flexarm_ros.io.cia402 import DriveScaling
from flexarm_ros.io.frf_file import load_frf
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import save_plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant
from flexarm_ros.sim.plant_simulator import PlantSimulator

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
GROUP = "239.74.163.3"
FS = 1000.0  # the bridge's SYNC rate (config/drive_bridge.yaml)
N, TRANSIENT, PERIODS = 500, 4, 6  # 2 Hz line spacing; 2 s transient, 3 s averaged
BAND_HZ = "[2.0,450.0]"
KP = 0.4  # P-only loop: the rigid-body pole at kp/J ~ 9 rad/s decays within the transient
VELOCITY_NOISE, ACCEL_NOISE = 0.002, 0.05  # [rad/s], [m/s^2], as in config/demo.yaml
OUTPUTS = ("motor_velocity", "arm_acceleration")
# As in test_ident_nodes.py: the excitation publisher and the estimator are remapped onto the
# controller's additive input, so that the controller's synchronous wait sees the publisher.
SIGNAL = "/torque_offset"
TO_SIGNAL = ("-r", f"excitation/signal:={SIGNAL[1:]}")


@pytest.fixture(scope="module")
def plant_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = read_ros_parameters(CONFIG / "plant_sim.yaml", "plant_sim")["model"]
    family = build_family(
        load_arm_parameters(CONFIG / "arm.yaml"), (0.19,),
        n_modes=int(cfg["n_modes"]), cutoff=float(cfg["cutoff"]), damping=float(cfg["damping"]),
        actuator=ActuatorModel(bandwidth=float(cfg["actuator_bandwidth"]),
                               damping=float(cfg["actuator_damping"])),
    )
    path = tmp_path_factory.mktemp("plant") / "rom_190mm.npz"
    save_plant(path, family.at(0.19).plant)
    return path


def _start_emulator(port: int, plant_file: Path, *options: str) -> subprocess.Popen[str]:
    """The emulated drive as a process; it runs until its standard input ends (kept open)."""
    emulator = subprocess.Popen(
        [sys.executable, "-m", "flexarm_ros.testing.cia402_emulator", "--interface",
         "udp_multicast", "--channel", GROUP, "--port", str(port), "--plant-file",
         str(plant_file), "--sample-rate", str(FS), *options],
        cwd=ROOT, env=node_env(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert emulator.stdout is not None and emulator.stdout.readline().strip() == "READY"
    return emulator


def _start_bridge(procs: Processes, port: int) -> None:
    """drive_bridge with the shipped YAML, in lock-step on the emulator's bus."""
    procs.start(node_command(
        "drive_bridge",
        *params(can__interface="udp_multicast", can__channel=GROUP, can__port=port,
                timing_mode="lock_step", sample_rate=FS, lock_step__timeout=5.0,
                watchdog__command_timeout=10.0, watchdog__feedback_timeout=10.0,
                watchdog__quick_stop_delay=10.0),
        params_file=CONFIG / "drive_bridge.yaml"), "drive_bridge")


def _start_identification_nodes(procs: Processes, out_file: Path) -> None:
    procs.start(node_command(
        "frf_estimator", *params(output_file=str(out_file), load_position=0.19,
                                 timing_mode="lock_step"),
        *TO_SIGNAL, params_file=CONFIG / "frf_estimator.yaml"), "frf_estimator")
    procs.start(node_command(
        "excitation",
        *params(sample_rate=FS, period_samples=N, transient_periods=TRANSIENT, periods=PERIODS,
                band_hz=BAND_HZ, rms=0.5, timing_mode="lock_step", lead_samples=1),
        *TO_SIGNAL, params_file=CONFIG / "excitation.yaml"), "excitation")
    procs.start(node_command(
        "velocity_controller",
        *params(sample_rate=FS, gains__p=KP, gains__i=0.0, lowpass__frequency=2000.0,
                timing_mode="lock_step", additive_input__synchronous=True,
                additive_input__timeout=2.0, watchdog__timeout=0.0, state__publish_every=0,
                stability__model="none"),  # (another plant and rate than the ROM family's)
        params_file=CONFIG / "velocity_controller.yaml"), "velocity_controller")


def _measure(out_file: Path, plant: str, status_topic: str) -> dict[str, Any]:
    """Wait for the graph, run one experiment; the estimator's and the plant's last status."""
    probe = Probe(f"bridge_ident_probe_{plant}")
    try:
        est_status = probe.record("/frf_estimator/status", String, 1000)
        exc_status = probe.record("/excitation/status", String, 1000)
        plant_status = probe.record(status_topic, String, 1000)
        vc_status = probe.record("/velocity_controller/status", String, 1000)
        joints = probe.record("/joint_states", JointState, 1000)

        def last(records: list[tuple[float, Any]]) -> dict[str, Any]:
            return json.loads(records[-1][1].data) if records else {}

        probe.wait_for_endpoints(
            subscribers={SIGNAL: 2, "/joint_states": 3, "/accel": 1},
            publishers={SIGNAL: 1, "/torque_cmd": 1, "/joint_states": 1},
            timeout=60.0,
        )
        probe.spin_until(lambda: len(joints) > 20 and min(last(est_status).get(
            "received", {"": 0}).values()) > 0, 60.0, f"idle samples at the estimator ({plant})")
        probe.spin_until(lambda: bool(plant_status), 10.0, f"{status_topic}")
        # (the controller must receive the excitation's values before the experiment: the graph
        # can list their publisher later than the first values arrive)
        probe.spin_until(lambda: last(vc_status).get("additive_applied", 0) > 0, 30.0,
                         f"the controller to apply the excitation's values ({plant})")
        timeouts_before = last(plant_status)["lock_step_timeouts"]
        vc_before = last(vc_status)
        client = probe.node.create_client(Trigger, "/excitation/start")
        assert client.wait_for_service(timeout_sec=20.0)
        future = client.call_async(Trigger.Request())
        probe.executor.spin_until_future_complete(future, timeout_sec=20.0)
        assert future.done() and future.result().success, future.result()

        def saved() -> bool:
            s = last(est_status)
            if s.get("state") == "failed":
                raise AssertionError(f"frf_estimator failed on {plant}: {s['error']}; "
                                     f"excitation {last(exc_status)}; plant {last(plant_status)}")
            return bool(s.get("saved"))

        # (a limit on progress, not on the total: a loaded machine runs the loop at ~50 samples/s)
        wall = probe.spin_while_progressing(saved, lambda: len(joints), 30.0,
                                            f"the FRF file ({plant})")
        probe.spin_for(0.6)  # one more plant status
        status = {"estimator": last(est_status), "plant": last(plant_status),
                  "controller": last(vc_status), "wall": wall}
        # (lock-step timeouts during the experiment cost wall time only: the estimator checks
        # that its samples are consecutive)
        status["lock_step_timeouts"] = status["plant"]["lock_step_timeouts"] - timeouts_before
        # every sample of the experiment had its excitation value (no timed-out wait; the
        # counters count from the node's start, which may have waited for the excitation)
        for key in ("additive_misses", "additive_unsynced", "additive_no_source"):
            assert status["controller"][key] == vc_before[key], (key, vc_before, status)
        assert status["estimator"]["error"] is None
        assert last(exc_status).get("late_samples", 0) == 0
        assert out_file.is_file()
        return status
    finally:
        probe.close()


@pytest.mark.timeout(900)  # two identifications of 5000 lock-step samples: minutes under load
def test_identification_through_the_bridge_gives_the_plant_sim_frf(
    tmp_path: Path, plant_file: Path,
) -> None:
    files = {"plant_sim": tmp_path / "frf_plant_sim.npz", "bridge": tmp_path / "frf_bridge.npz"}
    walls = {}
    # --- run 1: plant_sim ---
    procs = Processes(tmp_path)
    try:
        _start_identification_nodes(procs, files["plant_sim"])
        procs.start(node_command(
            "plant_sim",
            *params(timing_mode="lock_step", sample_rate=FS, model__plant_file=str(plant_file),
                    lock_step__timeout=5.0,
                    realism__encoder_bits=0, realism__velocity_noise_std=VELOCITY_NOISE,
                    realism__accel_noise_std=ACCEL_NOISE, realism__seed=11),
            params_file=CONFIG / "plant_sim.yaml"), "plant_sim")
        walls["plant_sim"] = _measure(files["plant_sim"], "plant_sim", "/plant_sim/status")["wall"]
    finally:
        procs.stop_all()
    # --- run 2: drive_bridge + the emulated drive (fresh processes, fresh probe records) ---
    port = random.randint(40000, 60000)
    procs = Processes(tmp_path / "bridge_logs")
    (tmp_path / "bridge_logs").mkdir()
    emulator = _start_emulator(port, plant_file, "--velocity-noise-std", str(VELOCITY_NOISE),
                               "--accel-noise-std", str(ACCEL_NOISE), "--seed", "12")
    try:
        _start_identification_nodes(procs, files["bridge"])
        _start_bridge(procs, port)
        measured = _measure(files["bridge"], "drive_bridge", "/drive_bridge/status")
        walls["bridge"] = measured["wall"]
        walls["bridge_lock_step_timeouts"] = measured["lock_step_timeouts"]
    finally:
        procs.stop_all()
        emulator.kill()
        emulator.wait(10)
    assert measured["plant"]["state"] == "OPERATION ENABLED", measured["plant"]

    sim, bridge = load_frf(files["plant_sim"]), load_frf(files["bridge"])
    assert sim.output_names == bridge.output_names == OUTPUTS
    np.testing.assert_array_equal(sim.omega, bridge.omega)
    assert sim.periods == bridge.periods == PERIODS
    assert sim.sample_rate == bridge.sample_rate == FS
    assert not np.any(sim.flags) and not np.any(bridge.flags), (sim.flags, bridge.flags)

    # the truth both estimate (a sanity check of each, not the must-show)
    from flexarm_ros.model.plant import load_plant

    rom = load_plant(plant_file)
    zoh = DiscretePlant(rom, 1.0 / FS).frequency_response(sim.omega)
    truth = zoh[[rom.output_index(o) for o in OUTPUTS], 0]

    diff = bridge.frf - sim.frf
    var = bridge.variance + sim.variance
    z = np.abs(diff) / np.sqrt(var)
    nu = 4 * (PERIODS - 1)
    r95 = np.sqrt(var * scipy.stats.f.ppf(0.95, 2, nu))
    inside = np.abs(diff) <= r95
    snr = np.abs(sim.frf) / np.sqrt(var)
    rel = np.abs(diff) / np.abs(sim.frf)
    z_truth = {name: np.abs(f.frf - truth) / np.sqrt(f.variance) for name, f in
               (("plant_sim", sim), ("bridge", bridge))}
    delayed = np.abs(bridge.frf * np.exp(-1j * bridge.omega / FS) - sim.frf) / np.sqrt(var)
    print(f"bridge vs plant_sim over {z.size} lines: {inside.mean():.1%} inside the 95 % "
          f"circle, max z {z.max():.2f}, median |dP|/|P| {np.median(rel):.2e}; "
          f"vs truth: max z plant_sim {z_truth['plant_sim'].max():.2f}, "
          f"bridge {z_truth['bridge'].max():.2f}; a one-sample torque shift would give "
          f"median z {np.median(delayed):.0f}; wall {walls}")
    assert inside.mean() >= 0.85, inside.mean()
    assert z.max() < 5.5, (float(z.max()), np.unravel_index(np.argmax(z), z.shape))
    high = snr > 100.0
    assert high.sum() > 0.5 * z.size  # the comparison is not noise against noise
    assert np.max(rel[high]) < 0.05, float(np.max(rel[high]))
    # each estimate agrees with the ROM it measured, within its own bounds (z^2 ~ F(2, 10):
    # z > 7 has a chance of 7e-6 per line)
    for name, zt in z_truth.items():
        assert zt.max() < 7.0, (name, float(zt.max()))
    # and the test would see a one-sample misalignment of the torque
    assert np.median(delayed) > 20.0
    mag = np.abs(sim.frf[0])
    assert mag.max() / mag.min() > 10.0  # a measured FRF spanning decades, not a constant
    assert math.isfinite(walls["bridge"])


# ------------------------------------------------------------------------- velocity step
STEP_KP, STEP_KI, STEP_AMPLITUDE = 1.0, 10.0, 2.0
STEP_SAMPLES, STEP_LEAD = 400, 10  # samples compared, of which before the step
STATE_FIELDS = ("reference", "feedback", "error", "output", "unsaturated_output",
                "additive_torque", "command", "integral_term", "saturated", "held", "kp", "ki")


@pytest.fixture(scope="module")
def step_plant_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Rigid coupling, two flexible modes: a bare PI at 1 kHz is stable on it (the full ROM's
    coupling mode lies next to the 1 kHz Nyquist frequency, see test/io/test_cia402.py)."""
    family = build_family(
        load_arm_parameters(CONFIG / "arm.yaml").replace(coupling_stiffness=math.inf), (0.19,),
        n_modes=2, damping=0.015,
        actuator=ActuatorModel(bandwidth=2.0 * math.pi * 800.0, damping=0.7),
    )
    path = tmp_path_factory.mktemp("plant") / "rigid2.npz"
    save_plant(path, family.at(0.19).plant)
    return path


def _step_design() -> ControllerDesign:
    gains = read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller")["gains"]
    return ControllerDesign(
        dt=1.0 / FS, kp=STEP_KP, ki=STEP_KI, u_clamp_max=gains["u_clamp_max"],
        u_clamp_min=gains["u_clamp_min"], antiwindup_strategy=gains["antiwindup_strategy"],
        tracking_time_constant=gains["tracking_time_constant"], notch_frequency=None,
        lowpass_frequency=None,
    )


def _offline_loop(plant_file: Path, *, delay: bool, meas: np.ndarray | None = None,
                  torque: np.ndarray | None = None) -> np.ndarray:
    """Velocity y[k] of the loop from rest, step of the reference at sample STEP_LEAD."""
    from flexarm_ros.model.plant import load_plant

    n = STEP_SAMPLES
    r = np.where(np.arange(n) >= STEP_LEAD, STEP_AMPLITUDE, 0.0)
    meas = np.zeros(n) if meas is None else meas
    torque = np.zeros(n) if torque is None else torque
    sim = PlantSimulator(load_plant(plant_file), 1.0 / FS)
    ctrl = VelocityController(_step_design())
    held, out = 0.0, np.zeros(n)
    for k in range(n):
        v = sim.measure().velocity
        out[k] = v
        u = ctrl.update(r[k] - (v + meas[k]))
        if delay:  # the drive latches the command of sample k at SYNC k + 1
            sim.apply(held + torque[k])
            held = u
        else:  # plant_sim (lock-step): the command of sample k acts over (k, k + 1)
            sim.apply(u + torque[k])
        sim.advance()
    return out


STATE_DEPTH = 100_000


def _step_experiment(procs: Processes, plant: str) -> np.ndarray:
    """Start the controller, arm its built-in step a little after the current sample, return
    the feedback of the STEP_SAMPLES samples from STEP_LEAD before the step."""
    procs.start(node_command(
        "velocity_controller",
        *params(sample_rate=FS, gains__p=STEP_KP, gains__i=STEP_KI, notch__frequency=0.0,
                lowpass__frequency=0.0, timing_mode="lock_step", watchdog__timeout=0.0,
                reference__profile="step", reference__step_time=1e6,
                reference__amplitude=STEP_AMPLITUDE,
                stability__model="none"),  # (another plant and rate than the ROM family's)
        # every record of the window is asserted: a ~/state history that holds the whole run
        # (a keep-last writer drops the oldest records its readers have not acknowledged)
        "-p", f"qos_overrides./velocity_controller/state.publisher.depth:={STATE_DEPTH}",
        params_file=CONFIG / "velocity_controller.yaml"), "velocity_controller")
    probe = Probe(f"bridge_step_probe_{plant}")
    try:
        state = probe.record("/velocity_controller/state", JointState, 100_000)
        probe.spin_until(lambda: len(state) > 20, 90.0, f"controller samples ({plant})")
        period_ns = round(1e9 / FS)
        for margin in (500, 2000, 8000):  # samples ahead: the parameter call takes wall time
            k_step = max(_ns(m) for _, m in state) // period_ns + margin
            result = probe.set_parameters("velocity_controller",
                                          {"reference.step_time": k_step / FS}, atomic=True)
            assert result.successful, result.reason
            if max(_ns(m) for _, m in state) // period_ns < k_step - STEP_LEAD:
                break  # set before the window began
        else:
            pytest.fail(f"{plant}: the loop outran every step time set")
        k_end = k_step - STEP_LEAD + STEP_SAMPLES
        probe.spin_until(lambda: _ns(state[-1][1]) >= k_end * period_ns, 120.0,
                         f"the step response ({plant})")
        rows = {round(_ns(m) * FS * 1e-9): m for _, m in state}
        ks = range(k_step - STEP_LEAD, k_end)
        assert max(rows) < ks[0] + STATE_DEPTH, "the run outgrew the ~/state history"
        missing = [k for k in ks if k not in rows]
        assert not missing, f"{plant}: samples missing in ~/state: {missing[:10]}"
        fb = STATE_FIELDS.index("feedback")
        ref = STATE_FIELDS.index("reference")
        assert [rows[k].position[ref] for k in ks] == [
            0.0 if k < k_step else STEP_AMPLITUDE for k in ks]
        return np.array([rows[k].position[fb] for k in ks])
    finally:
        probe.close()


def _ns(msg: JointState) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_velocity_step_through_the_bridge_matches_plant_sim(
    tmp_path: Path, step_plant_file: Path,
) -> None:
    procs = Processes(tmp_path)
    try:
        procs.start(node_command(
            "plant_sim",
            *params(timing_mode="lock_step", sample_rate=FS, model__plant_file=str(step_plant_file),
                    realism__encoder_bits=0, realism__torque_limit=math.inf),
            params_file=CONFIG / "plant_sim.yaml"), "plant_sim")
        v_sim = _step_experiment(procs, "plant_sim")
    finally:
        procs.stop_all()
    port = random.randint(40000, 60000)
    (tmp_path / "bridge").mkdir()
    procs = Processes(tmp_path / "bridge")
    emulator = _start_emulator(port, step_plant_file)
    try:
        _start_bridge(procs, port)
        v_bridge = _step_experiment(procs, "drive_bridge")
    finally:
        procs.stop_all()
        emulator.kill()
        emulator.wait(10)

    immediate = _offline_loop(step_plant_file, delay=False)
    delayed = _offline_loop(step_plant_file, delay=True)
    pulse = np.zeros(STEP_SAMPLES)
    pulse[0] = 1.0
    h_v = _offline_loop(step_plant_file, delay=True, meas=pulse) - delayed
    h_t = _offline_loop(step_plant_file, delay=True, torque=pulse) - delayed
    units = DriveScaling()  # config/drive_bridge.yaml's units = the emulator's defaults
    quantisation = (units.velocity_unit / 2 * (1 + np.abs(h_v).sum())
                    + units.torque_quantum / 2 * np.abs(h_t).sum())
    timing = np.abs(delayed - immediate).max()
    err_sim = np.abs(v_sim - immediate).max()
    err_bridge = np.abs(v_bridge - delayed).max()
    diff = np.abs(v_bridge - v_sim).max()
    print(f"velocity step {STEP_AMPLITUDE} rad/s: plant_sim vs offline {err_sim:.2e}; bridge vs "
          f"offline with the drive's delay {err_bridge:.2e} (quantisation bound "
          f"{quantisation:.2e}); bridge vs plant_sim {diff:.3e} rad/s <= timing {timing:.3e} "
          f"+ quantisation")
    assert immediate[-1] == pytest.approx(STEP_AMPLITUDE, abs=0.05)  # it did settle
    assert err_sim <= 1e-9 * STEP_AMPLITUDE
    assert err_bridge <= quantisation
    assert diff <= timing + quantisation
    assert diff > 0.5 * timing  # the one-sample delay is really there (and is what differs)
