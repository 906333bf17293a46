"""Tests of the identification nodes ``excitation`` and ``frf_estimator`` (separate processes).

The end-to-end test runs plant_sim (lock-step, no quantisation, no noise), velocity_controller
(synchronous additive torque from ``excitation/signal``), excitation and frf_estimator as four
processes; the test process (test/nodes/nodeproc.py) records the topics and recomputes
everything independently: the excitation from the design message, the closed loop offline
(:func:`flexarm_ros.control.simulate_closed_loop`), the FRF offline
(:func:`flexarm_ros.ident.estimate_frf` on the recorded u/y/r) and the ZOH response of the ROM
plant_sim simulates. The bad-input tests feed frf_estimator from the test process.
DDS isolation: test/conftest.py.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.signal
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, Float64MultiArray, String

from flexarm_ros.control import ControllerDesign, simulate_closed_loop
from flexarm_ros.ident import MultisineDesign, design_multisine, estimate_frf
from flexarm_ros.io.frf_file import load_frf
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
FS = 5000.0
OUTPUTS = ("motor_velocity", "arm_acceleration")
# The experiment: N = 500 (10 Hz grid), 50 lines 10-500 Hz, 0.5 N m rms.
N, TRANSIENT, PERIODS = 500, 6, 4
KP = 0.4  # P-only loop: the rigid-body pole at kp/J = 9 rad/s decays within the transient
# The excitation reaches the controller's additive input ``torque_offset`` by remapping the
# publisher (excitation) and the estimator onto it, not the controller's subscription: the
# controller's synchronous wait asks count_publishers("torque_offset"), which ignores remapping
# rules, so with ``-r torque_offset:=excitation/signal`` at the controller it would not wait.
SIGNAL = "/torque_offset"
TO_SIGNAL = ("-r", f"excitation/signal:={SIGNAL[1:]}")
# The end-to-end test asserts every sample of joint_states, accel and the excitation: a keep-last
# writer drops the oldest samples its readers have not acknowledged (a stalled reader loses
# them), so the writers get a history that holds the whole run.
HISTORY = 100_000


def _history(*topics: str) -> list[str]:
    return [a for t in topics for a in ("-p", f"qos_overrides.{t}.publisher.depth:={HISTORY}")]


# ----------------------------------------------------------------------------- helpers
def _k(msg: Any) -> int:
    ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    k = round(ns * 1e-9 * FS)
    assert abs(ns * 1e-9 * FS - k) < 1e-6
    return k


def _qos(depth: int = 100_000, *, latched: bool = False) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _json_records(records: list[tuple[float, Any]]) -> list[dict[str, Any]]:
    return [json.loads(m.data) for _, m in records]


def _trigger(probe: Probe, service: str) -> Any:
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=20.0), service
    future = client.call_async(Trigger.Request())
    probe.executor.spin_until_future_complete(future, timeout_sec=20.0)
    assert future.done(), f"{service} did not answer"
    return future.result()


def _plant() -> Plant:
    """The ROM plant_sim simulates (config/plant_sim.yaml, config/arm.yaml), built here."""
    cfg = read_ros_parameters(CONFIG / "plant_sim.yaml", "plant_sim")
    model = cfg["model"]
    family = build_family(
        load_arm_parameters(CONFIG / "arm.yaml"),
        tuple(model["positions"]),
        n_modes=int(model["n_modes"]),
        cutoff=float(model["cutoff"]),
        damping=float(model["damping"]),
        actuator=ActuatorModel(
            bandwidth=float(model["actuator_bandwidth"]), damping=float(model["actuator_damping"])
        ),
    )
    return family.at(float(cfg["load_position"])).plant


def _controller_design() -> ControllerDesign:
    """config/velocity_controller.yaml with kp = KP, ki = 0, built here field by field."""
    cfg = read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller")
    gains, notch = cfg["gains"], cfg["notch"]
    return ControllerDesign(
        dt=1.0 / FS, kp=KP, ki=0.0,
        u_clamp_max=gains["u_clamp_max"], u_clamp_min=gains["u_clamp_min"],
        antiwindup_strategy=gains["antiwindup_strategy"],
        tracking_time_constant=gains["tracking_time_constant"],
        notch_frequency=notch["frequency"], notch_zero_damping=notch["zero_damping"],
        notch_pole_damping=notch["pole_damping"], lowpass_frequency=cfg["lowpass"]["frequency"],
    )


def _frf_array(msg: Float64MultiArray) -> tuple[np.ndarray, list[str], list[str]]:
    """(5, p, L) block of a ~/frf message and its quantity and output labels."""
    dims = msg.layout.dim
    assert [d.label.split("=")[0] for d in dims[:2]] == ["quantity", "output"]
    # "line;sample_rate=<Hz>;periods=<M>[;load_position=<m>]" (flexarm_ros.nodes._frf_wire)
    line, *facts = dims[2].label.split(";")
    assert line == "line" and facts[0] == f"sample_rate={float(FS)!r}", dims[2].label
    assert facts[1].startswith("periods=") and int(facts[1].split("=")[1]) >= 1, dims[2].label
    sizes = [d.size for d in dims]
    assert [d.stride for d in dims] == [sizes[0] * sizes[1] * sizes[2], sizes[1] * sizes[2],
                                        sizes[2]]
    block = np.asarray(msg.data).reshape(sizes)
    return block, dims[0].label.split("=")[1].split(","), dims[1].label.split("=")[1].split(",")


# ------------------------------------------------------------------------ end to end
def test_closed_loop_frf_in_ros_equals_offline_estimate_and_zoh_plant(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    out_file = tmp_path / "frf.npz"
    joints = probe.record("/joint_states", JointState, _qos())
    accel = probe.record("/accel", Imu, _qos())
    signal = probe.record(SIGNAL, JointState, _qos())
    design_msgs = probe.record("/excitation/design", String, _qos(10, latched=True))
    frf_msgs = probe.record("/frf_estimator/frf", Float64MultiArray, _qos(100, latched=True))
    summaries = probe.record("/frf_estimator/summary", String, _qos(100, latched=True))
    est_status = probe.record("/frf_estimator/status", String, _qos(1000))
    exc_status = probe.record("/excitation/status", String, _qos(1000))
    vc_status = probe.record("/velocity_controller/status", String, _qos(1000))
    plant_status = probe.record("/plant_sim/status", String, _qos(1000))

    def last(records: list[tuple[float, Any]]) -> dict[str, Any]:
        return json.loads(records[-1][1].data) if records else {}

    procs.start(node_command(
        "frf_estimator", *params(output_file=str(out_file), load_position_node="/plant_sim",
                                 timing_mode="lock_step"),
        *TO_SIGNAL, params_file=CONFIG / "frf_estimator.yaml"), "frf_estimator")
    procs.start(node_command(
        "excitation",
        *params(period_samples=N, transient_periods=TRANSIENT, periods=PERIODS,
                band_hz="[5.0,500.0]", rms=0.5, timing_mode="lock_step"),
        *TO_SIGNAL, *_history(SIGNAL), params_file=CONFIG / "excitation.yaml"), "excitation")
    procs.start(node_command(
        "velocity_controller",
        *params(gains__p=KP, gains__i=0.0, additive_input__synchronous=True, timing_mode="lock_step",
                additive_input__timeout=2.0, watchdog__timeout=0.0, state__publish_every=0),
        params_file=CONFIG / "velocity_controller.yaml"), "velocity_controller")
    # Every topic of the loop reliable, and timeouts long against a stall of a process on a
    # busy machine (a plant timeout would apply the held command: a wrong sample).
    procs.start(node_command(
        "plant_sim", *params(timing_mode="lock_step", realism__encoder_bits=0,
                             lock_step__timeout=5.0), *_history("/joint_states", "/accel"),
        params_file=CONFIG / "plant_sim.yaml"), "plant_sim")
    probe.wait_for_endpoints(
        subscribers={SIGNAL: 3, "/excitation/design": 2, "/joint_states": 4, "/accel": 2},
        publishers={SIGNAL: 1, "/torque_cmd": 1, "/joint_states": 1},
        timeout=90.0,
    )
    probe.wait_subscriptions_matched({SIGNAL: 1, "/joint_states": 1, "/accel": 1})
    # The loop runs idle (zero excitation, plant at rest) until the experiment starts; start
    # once the estimator receives every input (matched endpoints may not deliver yet).
    probe.spin_until(lambda: len(signal) > 20 and min(last(est_status).get(
        "received", {"": 0}).values()) > 0, 30.0, "idle samples at the estimator")
    # ... and once the controller applies the excitation's values sample by sample (the graph
    # can list their publisher later than the first values arrive).
    probe.spin_until(lambda: last(vc_status).get("additive_applied", 0) > 0, 30.0,
                     "the controller to apply the excitation's values")
    vc_before = last(vc_status)
    response = _trigger(probe, "/excitation/start")
    assert response.success, response.message
    again = _trigger(probe, "/excitation/start")
    assert not again.success and "running" in again.message

    def saved() -> bool:  # cheap: called after every message the probe receives
        s = last(est_status)
        if s.get("state") == "failed":
            raise AssertionError(
                f"frf_estimator failed: {s['error']}; excitation {last(exc_status)}; "
                f"controller {last(vc_status)}; plant {last(plant_status)}"
            )
        return bool(s.get("saved"))

    # (a limit on progress, not on the total: a loaded machine runs the loop at ~60 samples/s)
    wall = probe.spin_while_progressing(saved, lambda: len(joints), 20.0,
                                        "the FRF file of frf_estimator")
    probe.spin_until(lambda: last(exc_status).get("done", False), 10.0, "excitation done")
    final_status = [s for s in _json_records(est_status) if s["saved"]][-1]
    assert final_status["error"] is None

    # --- the design message: self-describing, latched (a late subscriber gets it too) ---
    assert len(design_msgs) == 1
    data = json.loads(design_msgs[0][1].data)
    design = MultisineDesign.from_dict(data)
    exp = data["experiment"]
    assert (design.period_samples, design.sample_rate) == (N, FS)
    assert design.lines == tuple(range(1, 51))  # 10 Hz grid, 5-500 Hz
    assert design.rms == pytest.approx(0.5, rel=1e-12)
    assert (exp["transient_periods"], exp["periods"], exp["injection"]) == (TRANSIENT, PERIODS,
                                                                              "torque")
    k0, total = exp["start_index"], exp["total_samples"]
    assert total == (TRANSIENT + PERIODS) * N
    end = k0 + total + 10
    probe.spin_until(lambda: _k(signal[-1][1]) >= end and _k(joints[-1][1]) >= end
                     and _k(accel[-1][1]) >= end, 10.0, "samples after the experiment")
    # (every sample reaches the probe as long as the writers' histories hold the run)
    assert max(_k(signal[-1][1]), _k(joints[-1][1]), _k(accel[-1][1])) < HISTORY
    late = probe.record("/excitation/design", String, _qos(10, latched=True))
    probe.spin_until(lambda: len(late) == 1, 10.0, "the latched design")
    assert late[0][1].data == design_msgs[0][1].data

    # --- the excitation: design.sample(k - k0) at sample k, 0 outside ---
    sig = {}
    for _, m in signal:
        sig[_k(m)] = (m.effort[0], list(m.position))
    ks = np.arange(k0 - 10, k0 + total + 10)
    assert all(int(k) in sig for k in ks), "excitation/signal samples missing"
    r_full = np.array([sig[int(k)][0] for k in ks])
    inside = (ks >= k0) & (ks < k0 + total)
    np.testing.assert_array_equal(r_full[inside], design.samples_at(ks[inside] - k0))
    np.testing.assert_array_equal(r_full[~inside], 0.0)
    assert [sig[int(k)][1] for k in ks[inside][:3]] == [[0.0], [1.0], [2.0]]
    assert sig[k0 - 1][1] == [] and sig[k0 + total][1] == []
    last_exc = _json_records(exc_status)[-1]
    assert last_exc["samples"] == total and last_exc["period_index"] == TRANSIENT + PERIODS - 1
    assert last_exc["late_samples"] == 0

    # --- recorded plant signals, sample k: y[k]; u[k] = effort of sample k + 1 ---
    joint = {_k(m): m for _, m in joints}
    acc = {_k(m): m.linear_acceleration.y for _, m in accel}
    run = np.arange(k0, k0 + total)
    assert all(int(k) in joint and int(k) in acc for k in range(k0 - 10, k0 + total + 1))
    vel = np.array([joint[int(k)].velocity[0] for k in run])
    u = np.array([joint[int(k) + 1].effort[0] for k in run])
    y = np.vstack([vel, [acc[int(k)] for k in run]])
    r = r_full[inside]
    # The loop rested before the experiment, and the torque was applied sample-synchronously:
    # the velocity equals the offline closed loop driven by r from rest.
    assert all(joint[k].velocity[0] == 0.0 for k in range(k0 - 10, k0 + 1))
    plant = _plant()
    offline = simulate_closed_loop(plant, _controller_design(), np.zeros(total), torque=r)
    scale = np.max(np.abs(vel))
    assert np.max(np.abs(vel - offline.measurement)) <= 1e-9 * scale, (
        last(vc_status), np.flatnonzero(np.abs(vel - offline.measurement) > 1e-9 * scale)[:5])
    assert np.max(np.abs(u - offline.torque)) <= 1e-9 * np.max(np.abs(u))
    # Every sample since the start got its own value (the counters count from the node's start,
    # which may have waited for the excitation to come up).
    vc_after = last(vc_status)
    for key in ("additive_misses", "additive_unsynced", "additive_no_source"):
        assert vc_after[key] == vc_before[key], (key, vc_before, vc_after)
    assert np.max(np.abs(u)) < 2.0  # linear: far from the 14.4 N m drive limit

    # --- FRF: the node's file equals estimate_frf on the recorded sequences ---
    ref = estimate_frf(u, y, design=design, reference=r, transient_periods=TRANSIENT,
                       output_names=OUTPUTS, input_name="torque", sample_index=run - k0)
    saved_frf = load_frf(out_file)
    assert saved_frf.output_names == OUTPUTS and saved_frf.input_name == "torque"
    assert saved_frf.output_units == ("rad/s", "m/s^2") and saved_frf.input_unit == "N m"
    assert saved_frf.periods == PERIODS and saved_frf.sample_rate == FS
    assert saved_frf.period_samples == N
    np.testing.assert_array_equal(saved_frf.lines, design.lines)
    np.testing.assert_allclose(saved_frf.omega, ref.omega, rtol=1e-15)
    frf_err = np.max(np.abs(saved_frf.frf - ref.frf) / np.abs(ref.frf))
    var_err = np.max(np.abs(saved_frf.variance - ref.variance) / ref.variance)
    assert frf_err <= 1e-9, frf_err
    assert var_err <= 1e-9, var_err
    np.testing.assert_array_equal(saved_frf.flags, ref.flags)
    assert saved_frf.load_position == pytest.approx(0.19, abs=1e-15)  # read from plant_sim
    meta = saved_frf.metadata
    assert meta["excitation"] == design.to_dict() and meta["experiment"] == exp
    assert meta["reference_used"] is True and meta["transient_periods"] == TRANSIENT

    # --- the published FRF: after every averaged period from the second on; last = file ---
    assert [json.loads(m.data)["periods_averaged"] for _, m in summaries] == [2, 3, 4]
    final_summary = json.loads(summaries[-1][1].data)
    assert final_summary["final"] is True and final_summary["load_position"] == 0.19
    block, quantities, outputs = _frf_array(frf_msgs[-1][1])
    assert quantities == ["omega", "re", "im", "variance", "flags"]
    assert outputs == list(OUTPUTS)
    assert block.shape == (5, 2, 50)
    np.testing.assert_array_equal(block[0, 0], saved_frf.omega)
    np.testing.assert_array_equal(block[1] + 1j * block[2], saved_frf.frf)
    np.testing.assert_array_equal(block[3], saved_frf.variance)
    np.testing.assert_array_equal(block[4], saved_frf.flags)

    # --- ...and the plant's ZOH response at the lines (noise off; transient after 6 periods) ---
    zoh = DiscretePlant(plant, 1.0 / FS).frequency_response(saved_frf.omega)
    for row, name in enumerate(OUTPUTS):
        h = zoh[plant.output_index(name), 0]
        rel = np.abs(saved_frf.frf[row] - h) / np.abs(h)
        assert np.max(rel) <= 2e-3, (name, float(np.max(rel)))
        # the node's own uncertainty covers the residual transient error
        z = np.abs(saved_frf.frf[row] - h) / np.sqrt(saved_frf.variance[row])
        assert np.max(z) < 5.0, (name, float(np.max(z)))
    # A measured FRF, not a constant: |P| spans decades over the band.
    mag = np.abs(saved_frf.frf[0])
    assert mag.max() / mag.min() > 10.0
    h_all = zoh[[plant.output_index(o) for o in OUTPUTS], 0]
    zoh_err = np.abs(saved_frf.frf - h_all)
    print(f"lock-step run: {total} samples in {wall:.1f} s wall; FRF vs offline {frf_err:.2e}, "
          f"variance vs offline {var_err:.2e}; vs ZOH: max rel {np.max(zoh_err / np.abs(h_all)):.2e}"
          f", max |dP|/sigma {np.max(zoh_err / np.sqrt(saved_frf.variance)):.2f}; "
          f"flags {np.count_nonzero(saved_frf.flags)}")


# ------------------------------------------------------------------------- bad input
def _fake_design(run: int, start: int, periods: int) -> tuple[MultisineDesign, String]:
    design = design_multisine(sample_rate=FS, band_hz=(100.0, 1000.0), period_samples=64,
                              phases="schroeder", rms=0.3)
    data = design.to_dict()
    data["experiment"] = {"run": run, "injection": "torque", "periods": periods,
                          "transient_periods": 1, "start_index": start,
                          "start_time": start / FS, "total_samples": (1 + periods) * 64,
                          "lead_samples": 1}
    return design, String(data=json.dumps(data))


class _FakeLoop:
    """The test process as plant + excitation: u = r, y = a low-pass of u, stamped k/FS."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.joint = probe.publisher("/joint_states", JointState, _qos(10_000))
        self.accel = probe.publisher("/accel", Imu, _qos(10_000))
        self.signal = probe.publisher("/excitation/signal", JointState, _qos(10_000))
        self.design = probe.publisher("/excitation/design", String, _qos(1, latched=True))

    def play(self, design: MultisineDesign, start: int, count: int, *,
             nan_at: int | None = None, drop: int | None = None) -> None:
        r = design.samples_at(np.arange(count + 1))
        b, a = scipy.signal.butter(2, 0.2)
        y = scipy.signal.lfilter(b, a, r)
        for n in range(count + 1):
            k = start + n
            if n == drop:
                continue
            sec, nsec = divmod(round(k * 1e9 / FS), 1_000_000_000)
            js = JointState()
            js.header.stamp.sec, js.header.stamp.nanosec = sec, nsec
            js.name = ["motor_joint"]
            js.position, js.velocity = [0.0], [math.nan if n == nan_at else float(y[n])]
            js.effort = [float(r[n - 1]) if n else 0.0]  # torque applied over the previous sample
            imu = Imu()
            imu.header.stamp = js.header.stamp
            imu.linear_acceleration.y = float(-y[n])
            ex = JointState()
            ex.header.stamp = js.header.stamp
            ex.name, ex.effort, ex.position = ["excitation"], [float(r[n])], [float(n)]
            self.joint.publish(js)
            self.accel.publish(imu)
            self.signal.publish(ex)
            if n % 50 == 0:
                self.probe.spin_for(0.02)


def test_nan_and_dropped_samples_fail_the_measurement_instead_of_a_wrong_frf(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    out_file = tmp_path / "bad.npz"
    status = probe.record("/frf_estimator/status", String, _qos(1000))
    summaries = probe.record("/frf_estimator/summary", String, _qos(100, latched=True))
    fake = _FakeLoop(probe)
    procs.start(node_command(
        "frf_estimator", *params(output_file=str(out_file), load_position=0.2, max_reorder=20,
                                 timing_mode="lock_step"),
        params_file=CONFIG / "frf_estimator.yaml"), "frf_estimator")
    for pub in (fake.joint, fake.accel, fake.signal, fake.design):  # DDS matched, not the graph
        probe.wait_matched(pub)

    def last() -> dict[str, Any]:
        return _json_records(status)[-1] if status else {}

    def state_is(state: str, run: int) -> bool:
        s = last()
        return s.get("state") == state and s.get("run") == run

    # Run 1: a NaN velocity in the third averaged period.
    design, msg = _fake_design(1, 1000, 5)
    fake.design.publish(msg)
    probe.spin_until(lambda: state_is("measuring", 1), 10.0, "measurement 1")
    fake.play(design, 1000, 6 * 64, nan_at=64 * 3 + 10)
    probe.spin_until(lambda: state_is("failed", 1), 10.0, "failure on NaN")
    assert "non-finite" in last()["error"], last()["error"]
    assert last()["saved"] is None and not out_file.exists()
    refused = _trigger(probe, "/frf_estimator/save")
    assert not refused.success and "non-finite" in refused.message
    assert all(json.loads(m.data)["periods_averaged"] < 3 for _, m in summaries)
    before = len(status)
    reset = _trigger(probe, "/frf_estimator/reset")  # a new measurement of the same run
    assert reset.success and "New measurement from sample" in reset.message, reset.message
    probe.spin_until(
        lambda: any(s["state"] == "measuring" and s["run"] == 1 and s["error"] is None
                    for s in _json_records(status[before:])), 10.0, "measuring after ~/reset")

    # Run 2: one sample missing on every topic (dropped) in the fourth period.
    design, msg = _fake_design(2, 5000, 5)
    fake.design.publish(msg)
    probe.spin_until(lambda: state_is("measuring", 2), 10.0, "measurement 2")
    fake.play(design, 5000, 6 * 64, drop=64 * 4 + 5)
    try:
        probe.spin_until(lambda: state_is("failed", 2), 10.0, "failure on a dropped sample")
    except AssertionError:
        print(status[-3:], procs.log("frf_estimator"))
        raise
    error = last()["error"]
    assert "dropped" in error and str(5000 + 64 * 4 + 5) in error, error
    assert not out_file.exists()

    # Run 3: the same stream without faults gives the offline FRF (the node is not just failing).
    design, msg = _fake_design(3, 9000, 5)
    fake.design.publish(msg)
    probe.spin_until(lambda: state_is("measuring", 3), 10.0, "measurement 3")
    fake.play(design, 9000, 6 * 64)
    probe.spin_until(lambda: state_is("done", 3) and last()["saved"], 10.0, "measurement 3 done")
    got = load_frf(out_file)
    r = design.samples_at(np.arange(6 * 64))
    b, a = scipy.signal.butter(2, 0.2)
    y = scipy.signal.lfilter(b, a, r)
    ref = estimate_frf(r, np.vstack([y, -y]), design=design, reference=r, transient_periods=1)
    assert np.max(np.abs(got.frf - ref.frf) / np.abs(ref.frf)) <= 1e-9
    w = np.exp(1j * design.omega / FS)
    h = np.polyval(b[::-1], 1 / w) / np.polyval(a[::-1], 1 / w)  # the filter at e^{j w T}
    assert np.max(np.abs(got.frf[0] - h) / np.abs(h)) <= 1e-9
    assert got.periods == 5 and got.load_position == 0.2


def test_excitation_start_stop_and_restart_driven_by_the_encoder_stamps(
    procs: Processes, probe: Probe
) -> None:
    signal = probe.record("/excitation/signal", JointState, _qos())
    designs = probe.record("/excitation/design", String, _qos(10, latched=True))
    status = probe.record("/excitation/status", String, _qos(1000))
    # Every fed stamp must reach the node and every value the probe: reliable both ways, the
    # writers' histories hold what is unacknowledged (the probe's holds all 1000 it sends; the
    # node's 1000 values, as the probe waits for each batch), all matched before the first.
    joint = probe.publisher("/joint_states", JointState, _qos(10_000))
    procs.start(node_command(
        "excitation", *params(period_samples=100, phases="schroeder", band_hz="[50.0,1000.0]",
                              rms=0.0, peak=1.5, lead_samples=3, periods=2, transient_periods=1,
                              timing_mode="lock_step"),
        params_file=CONFIG / "excitation.yaml"), "excitation")
    probe.wait_matched(joint)
    probe.wait_subscriptions_matched({"/excitation/signal": 1, "/excitation/status": 1})
    k = 40

    def feed(count: int) -> None:
        nonlocal k
        for _ in range(count):
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(round(k * 1e9 / FS),
                                                                    1_000_000_000)
            joint.publish(msg)
            joint.publish(msg)  # a repeated stamp: its values once more, nothing new
            k += 1
            probe.spin_for(0.002)
        # the node has handled the batch: its value lead_samples ahead of the last stamp is here
        # (one reliable writer delivers in order: so is everything it sent before)
        probe.spin_until(lambda: bool(signal) and _k(signal[-1][1]) == k - 1 + 3, 20.0,
                         f"the value of sample {k + 2}")

    feed(10)
    started = _trigger(probe, "/excitation/start")
    assert started.success, started.message
    feed(150)
    stopped = _trigger(probe, "/excitation/stop")
    assert stopped.success, stopped.message
    feed(20)
    restarted = _trigger(probe, "/excitation/start")
    assert restarted.success
    feed(320)  # beyond the 300 samples of run 2: it ends by itself
    probe.spin_for(0.5)

    assert len(designs) == 2
    d1, d2 = (json.loads(m.data) for _, m in designs)
    design = MultisineDesign.from_dict(d1)
    assert design.peak == pytest.approx(1.5, rel=1e-12)
    e1, e2 = d1["experiment"], d2["experiment"]
    assert (e1["run"], e2["run"]) == (1, 2)
    assert (e1["total_samples"], e2["total_samples"]) == (300, 300)
    values: dict[int, tuple[float, list[float]]] = {}
    for _, m in signal:  # a value sent again (after a repeated stamp) is the same value
        got = (m.effort[0], list(m.position))
        assert values.setdefault(_k(m), got) == got, (_k(m), values[_k(m)], got)
    ks = sorted(values)
    # Every sample once, up to 3 ahead of the last fed (lead_samples).
    assert ks == list(range(40, k + 3))
    # Each run starts at the first sample not yet published when ~/start is handled (49 + 3 + 1
    # after samples 40..49) and ~/stop ends it after the values already published (199 + 3).
    start1 = int(started.message.split("at sample ")[1].rstrip("."))
    stop1 = int(stopped.message.split("before sample ")[1].rstrip("."))
    start2 = int(restarted.message.split("at sample ")[1].rstrip("."))
    assert (e1["start_index"], e2["start_index"]) == (start1, start2)
    assert (start1, stop1, start2) == (53, 203, 223)  # (each batch was handled: feed())
    for j in ks:
        v, pos = values[j]
        if start1 <= j < stop1:
            assert (v, pos) == (design.sample(j - start1), [float(j - start1)])
        elif start2 <= j < start2 + 300:
            assert (v, pos) == (design.sample(j - start2), [float(j - start2)])
        else:
            assert (v, pos) == (0.0, [])
    states = [s["state"] for s in _json_records(status)]
    assert "stopped" in states and states[-1] == "done"
    final = _json_records(status)[-1]
    assert final["samples"] == 300 and final["period_index"] == 2 and final["run"] == 2
    assert 450 <= final["duplicate_samples"] <= 500 and final["late_samples"] == 0
    assert final["republished"] == final["duplicate_samples"]  # each a repeat of the last
    assert len(signal) > len(values) + 400  # ... and its values went out again


def test_velocity_setpoint_injection_publishes_the_next_samples_value(
    procs: Processes, probe: Probe
) -> None:
    signal = probe.record("/excitation/signal", JointState, _qos())
    setpoints = probe.record("/velocity_setpoint", Float64, _qos())
    designs = probe.record("/excitation/design", String, _qos(10, latched=True))
    joint = probe.publisher("/joint_states", JointState, _qos(1000))
    # every fed stamp reaches the node (reliable; best effort may lose any), all matched first
    procs.start(node_command(
        "excitation", *params(injection="velocity_setpoint", autostart=True, period_samples=64,
                              phases="random", band_hz="[100.0,2000.0]", rms=2.0, periods=1,
                              transient_periods=1, lead_samples=0, timing_mode="lock_step"),
        params_file=CONFIG / "excitation.yaml"), "excitation")
    probe.wait_matched(joint)
    probe.wait_subscriptions_matched({"/velocity_setpoint": 1, "/excitation/signal": 1})
    fed = list(range(7, 7 + 160))
    for k in fed:
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(round(k * 1e9 / FS),
                                                                1_000_000_000)
        joint.publish(msg)
        probe.spin_for(0.003)
    probe.spin_until(lambda: bool(signal) and _k(signal[-1][1]) == fed[-1] + 1, 20.0,
                     "the value after the last fed sample")  # (the node handled every one)
    probe.spin_for(0.5)

    data = json.loads(designs[-1][1].data)
    design = MultisineDesign.from_dict(data)
    assert (design.signal_name, design.unit) == ("velocity", "rad/s")
    exp = data["experiment"]
    assert exp["injection"] == "velocity_setpoint" and exp["lead_samples"] == 1  # at least 1
    k0 = exp["start_index"]
    assert k0 == 7  # autostart: the experiment begins with the first encoder sample
    value = {_k(m): m.effort[0] for _, m in signal}
    for k, v in value.items():
        inside = k0 <= k < k0 + 128
        assert v == (design.sample(k - k0) if inside else 0.0)
    # On receipt of sample k the set-point of sample k + 1 is published, in order.
    got = [m.data for _, m in setpoints]
    assert len(got) >= 0.9 * len(fed)
    j = fed[0] - 1
    for s in got:
        j += 1
        while value.get(j + 1) != s:
            j += 1
            assert j <= fed[-1], f"set-point {s!r} is no sample's next value"
    assert got[0] == design.sample(1) and 0.0 in got[-20:]  # back to 0 after the 128 samples
