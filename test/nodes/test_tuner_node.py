"""Tests of the ``tuner`` node (separate processes; DDS isolation: test/conftest.py).

``velocity_controller``, ``tuner`` (and ``plant_sim`` for the closed loop) run as
``python -m flexarm_ros.nodes.<node>`` processes; the test process is a probe
(test/nodes/nodeproc.py) that calls ``/tuner/tune``, reads parameters and records topics.
References are computed here: the tuning of the same plant set with the core
(:func:`flexarm_ros.control.tuning.tune`), the offline closed loop
(:func:`flexarm_ros.control.simulate_step_reference`) and discrete closed-loop poles.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from flexarm_ros.control import ControllerDesign, closed_loop_poles, simulate_step_reference
from flexarm_ros.control.tuning import tune, velocity_path
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant, save_plant
from flexarm_ros.model.rom import ActuatorModel

ROOT = Path(__file__).resolve().parents[2]
CONTROLLER_CONFIG = ROOT / "config" / "velocity_controller.yaml"
PLANT_CONFIG = ROOT / "config" / "plant_sim.yaml"
TUNER_CONFIG = ROOT / "config" / "tuner.yaml"
DT = 2e-4
PERIOD_NS = 200_000
STATE_TOPIC = "/velocity_controller/state"
FIELDS = ("reference", "feedback", "error", "output", "unsaturated_output", "additive_torque",
          "command", "integral_term", "saturated", "held", "kp", "ki")
LOCK_STEP_PLANT = params(timing_mode="lock_step", realism__encoder_bits=0,
                         realism__torque_limit=math.inf)
GAINS = ["gains.p", "gains.i"]
# The closed-loop test asserts every ~/state record of its run: the controller's keep-last writer
# (depth 1000 by default) drops the oldest records that the test's reader has not acknowledged
# (a stalled reader loses them), so the test gives it a history that holds the whole run.
STATE_DEPTH = 20_000
STATE_HISTORY = ("-p", f"qos_overrides.{STATE_TOPIC}.publisher.depth:={STATE_DEPTH}")


# ------------------------------------------------------------------ independent references
def _design(**changes: Any) -> ControllerDesign:
    cfg = read_ros_parameters(CONTROLLER_CONFIG, "velocity_controller")
    gains, notch = cfg["gains"], cfg["notch"]
    fields: dict[str, Any] = {
        "kp": gains["p"], "ki": gains["i"], "dt": 1.0 / cfg["sample_rate"],
        "u_clamp_max": gains["u_clamp_max"], "u_clamp_min": gains["u_clamp_min"],
        "antiwindup_strategy": gains["antiwindup_strategy"],
        "tracking_time_constant": gains["tracking_time_constant"],
        "notch_frequency": notch["frequency"], "notch_zero_damping": notch["zero_damping"],
        "notch_pole_damping": notch["pole_damping"],
        "lowpass_frequency": cfg["lowpass"]["frequency"],
    }
    fields.update(changes)
    return ControllerDesign(**fields)


def _members() -> list[Plant]:
    model = read_ros_parameters(PLANT_CONFIG, "plant_sim")["model"]
    family = build_family(
        load_arm_parameters(ROOT / "config" / "arm.yaml"), tuple(model["positions"]),
        n_modes=int(model["n_modes"]), cutoff=float(model["cutoff"]),
        damping=float(model["damping"]),
        actuator=ActuatorModel(bandwidth=float(model["actuator_bandwidth"]),
                               damping=float(model["actuator_damping"])),
    )
    return [rom.plant for rom in family.members()]


def _rel(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


# ------------------------------------------------------------------------------ fixtures
def _qos(*, latched: bool = False, depth: int = 10_000) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1 if latched else depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _start(procs: Processes, *, controller: dict[str, object] | None = None,
           tuner: dict[str, object] | None = None, extra: tuple[str, ...] = ()) -> None:
    procs.start(node_command("velocity_controller",
                             *params(timing_mode="lock_step", **(controller or {})), *extra,
                             params_file=CONTROLLER_CONFIG), "velocity_controller")
    procs.start(node_command("tuner", *params(**(tuner or {})), params_file=TUNER_CONFIG),
                "tuner")


def _call_tune(probe: Probe, timeout: float = 60.0, service: str = "/tuner/tune") -> Any:
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=30.0), f"{service} is not available"
    future = client.call_async(Trigger.Request())
    probe.executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), f"{service} did not answer"
    return future.result()


def _wait_for_tuner(probe: Probe, timeout: float = 120.0) -> None:
    """Wait until the tuner serves ~/tune (its start-up imports take long on a loaded machine)."""
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, "/tuner/tune")
    probe.spin_until(client.service_is_ready, timeout, "the tuner's services")


def _last_result(probe: Probe, store: list[tuple[float, Any]], count: int) -> dict[str, Any]:
    probe.spin_until(lambda: len(store) >= count, 10.0, f"{count} /tuner/result message(s)")
    return json.loads(store[-1][1].data)


def _rows(records: list[tuple[float, Any]]) -> dict[int, dict[str, float]]:
    out: dict[int, dict[str, float]] = {}
    for _, msg in records:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        k, rest = divmod(ns, PERIOD_NS)
        if rest == 0 and not msg.position[FIELDS.index("held")]:
            out[int(k)] = dict(zip(FIELDS, msg.position, strict=True))
    return out


# --------------------------------------------------------------------------------- tests
@pytest.mark.ros
def test_tune_sets_the_verified_gains_and_the_loop_then_matches_the_offline_simulation(
    procs: Processes, probe: Probe
) -> None:
    steps, step_time, amplitude = 2500, 0.01, 10.0
    results = probe.record("/tuner/result", String, _qos(latched=True))
    state = probe.record(STATE_TOPIC, JointState, _qos(depth=STATE_DEPTH))
    _start(procs, controller={"reference__profile": "step", "reference__step_time": step_time,
                              "reference__amplitude": amplitude}, extra=STATE_HISTORY)
    expected = tune(_members(), ["S:1.4"], design=_design(), region=False)  # while they start
    assert expected.applicable

    answer = _call_tune(probe)
    assert answer.success, answer.message
    assert "Applied" in answer.message
    gains = probe.get_parameters("velocity_controller", GAINS)
    # the controller runs exactly the gains the core computes for this plant set and F
    assert gains == {"gains.p": expected.kp, "gains.i": expected.ki}
    assert gains != {"gains.p": _design().kp, "gains.i": _design().ki}
    report = _last_result(probe, results, 1)
    assert report["status"] == "applied" and report["applied"] is True
    assert (report["kp"], report["ki"]) == (expected.kp, expected.ki)
    assert report["discrete"] is True and report["sample_time"] == DT
    assert [n["plant"] for n in report["norms"]] == list(expected.plant_names)
    assert all(n["norm"] <= 1.4 * (1 + 1e-6) for n in report["norms"])
    assert max(n["norm"] for n in report["norms"]) >= 1.4 * (1 - 1e-6)
    assert len(report["region"]["kp"]) == len(report["region"]["ki_high"]) > 100
    outputs = probe.get_parameters("tuner", ["result.kp", "result.ki", "result.feasible",
                                             "result.applied", "result.status"])
    assert outputs == {"result.kp": expected.kp, "result.ki": expected.ki,
                       "result.feasible": True, "result.applied": True,
                       "result.status": "applied"}
    region = probe.get_parameters("tuner", ["result.region.ki_high"])["result.region.ki_high"]
    assert np.nanmax(region) <= expected.ki * (1 + 1e-3)
    # the outputs are read-only for everyone else
    refused = probe.set_parameters("tuner", {"result.kp": 1.0}, atomic=True)
    assert not refused.successful and "output of the tuner" in refused.reason
    assert probe.get_parameters("tuner", ["result.kp"])["result.kp"] == expected.kp

    # The loop with the new gains: the step response equals the offline closed loop.
    probe.wait_for_endpoints(subscribers={"/joint_states": 1},
                             publishers={"/torque_cmd": 1, STATE_TOPIC: 1})
    probe.wait_subscriptions_matched({STATE_TOPIC: 1})  # before the first sample
    procs.start(node_command("plant_sim", *LOCK_STEP_PLANT, params_file=PLANT_CONFIG),
                "plant_sim")
    last_ns = steps * PERIOD_NS
    probe.spin_until(lambda: bool(state), 90.0, "the first sample")  # (plant_sim's start-up)
    probe.spin_while_progressing(  # (a limit on progress: a loaded machine is slow)
        lambda: any(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec >= last_ns
                    for _, m in state[-50:]),
        lambda: len(state), 20.0, f"the state of sample {steps}")
    procs.stop("plant_sim")
    probe.spin_for(1.0)
    rows = _rows(state)
    # Reliable delivery of every record: matched before the first, and the writer's history
    # held every record written (its last one is received once the loop has stopped).
    assert max(rows) < STATE_DEPTH, f"the run outgrew the ~/state history: {max(rows)} samples"
    first = min(rows)
    assert first < round(step_time / DT)
    missing = [k for k in range(first, steps + 1) if k not in rows]
    assert not missing, missing[:10]
    got = {f: np.array([rows[k][f] for k in range(first, steps + 1)]) for f in FIELDS}
    assert np.all(got["kp"] == expected.kp) and np.all(got["ki"] == expected.ki)
    load = float(read_ros_parameters(PLANT_CONFIG, "plant_sim")["load_position"])
    plant = next(p for p in _members() if p.metadata["load_position"] == load)
    ref = simulate_step_reference(plant, _design().with_gains(expected.kp, expected.ki),
                                  amplitude=amplitude, duration=steps * DT, step_time=step_time)
    k = slice(first, steps + 1)
    np.testing.assert_array_equal(got["reference"], ref.reference[k])
    assert _rel(got["feedback"], ref.measurement[k]) <= 1e-9
    assert _rel(got["output"], ref.controller_output[k]) <= 1e-9
    assert _rel(got["integral_term"], ref.integral_term[k]) <= 1e-9
    assert ref.measurement[steps] > 0.5 * amplitude  # a real response


@pytest.mark.ros
def test_empty_region_and_missing_target_are_reported_and_change_nothing(
    procs: Processes, probe: Probe
) -> None:
    results = probe.record("/tuner/result", String, _qos(latched=True))
    # Bode's sensitivity integral: max |S| >= 1 for every stabilising controller
    _start(procs, tuner={"constraints": '["S:0.99"]'})
    answer = _call_tune(probe)
    assert not answer.success
    for word in ("Nothing sent", "region is empty", "S<0.99", "best gamma"):
        assert word in answer.message, answer.message
    assert probe.get_parameters("velocity_controller", GAINS) == {"gains.p": 0.15,
                                                                  "gains.i": 0.3}
    report = _last_result(probe, results, 1)
    assert report["status"] == "empty_region" and not report["applied"]
    assert report["feasible"] is False and report["norms"] == []
    rep = report["infeasibility"]
    assert 1.0 <= rep["best_gammas"][0] <= 1.01
    assert rep["emptying_plant"] in [p["name"] for p in report["plants"]]
    assert rep["emptying_constraint"] == "S<0.99"
    assert probe.get_parameters("tuner", ["result.feasible", "result.applied",
                                          "result.status"]) == {
        "result.feasible": False, "result.applied": False, "result.status": "empty_region"}

    # A target that does not exist: reported, nothing changes anywhere.
    ok = probe.set_parameters("tuner", {"constraints": ["S:1.4"],
                                        "target_node": "no_such_controller", "timeout": 1.0},
                              atomic=True)
    assert ok.successful, ok.reason
    answer = _call_tune(probe)
    assert not answer.success
    assert "no_such_controller" in answer.message and "not available" in answer.message
    report = _last_result(probe, results, 2)
    assert report["status"] == "target_unavailable" and report["target"] == "no_such_controller"
    assert probe.get_parameters("velocity_controller", GAINS) == {"gains.p": 0.15,
                                                                  "gains.i": 0.3}
    bad = probe.set_parameters("tuner", {"constraints": ["X:1"]}, atomic=True)
    assert not bad.successful and "kind must be one of" in bad.reason


@pytest.mark.ros
def test_a_rejection_by_the_controller_is_reported_and_not_retried(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    # The controller checks gain changes against a plant with 8x the torque gain of the 190 mm
    # member: the tuned gains (verified on the family) are unstable there, small ones are not.
    members = _members()
    base = velocity_path(next(p for p in members if p.metadata["load_position"] == 0.19))
    strong = Plant(base.A, 8.0 * base.B, base.C, base.D, input_names=base.input_names,
                   output_names=base.output_names)
    path = save_plant(tmp_path / "strong.npz", strong)
    start = _design(kp=0.01, ki=0.01)
    expected = tune(members, ["S:1.4"], design=_design(), region=False)
    poles = closed_loop_poles(strong, start.with_gains(expected.kp, expected.ki),
                              include_hidden=True)
    assert np.max(np.abs(poles)) > 1.0
    assert np.max(np.abs(closed_loop_poles(strong, start, include_hidden=True))) < 1.0

    results = probe.record("/tuner/result", String, _qos(latched=True))
    _start(procs, controller={"gains__p": 0.01, "gains__i": 0.01,
                              "stability__model": str(path)})
    answer = _call_tune(probe)
    assert not answer.success
    assert "rejected the verified gains" in answer.message and "unstable" in answer.message
    report = _last_result(probe, results, 1)
    assert report["status"] == "rejected" and report["applied"] is False
    assert "unstable" in report["controller_reason"] and "|z| = " in report["controller_reason"]
    assert (report["kp"], report["ki"]) == (expected.kp, expected.ki)
    assert probe.get_parameters("velocity_controller", GAINS) == {"gains.p": 0.01,
                                                                  "gains.i": 0.01}
    probe.spin_for(1.0)
    assert len(results) == 1  # one request, one answer: no retry
    assert "design changed" not in procs.log("velocity_controller")
    assert procs.log("tuner").count("rejected the verified gains") == 1


def _frf_estimate(omega: np.ndarray, resp: np.ndarray) -> Any:
    """The fields of an FrfEstimate that frf_estimator's message uses (outputs v and a)."""
    from types import SimpleNamespace

    frf = np.vstack([resp, 2.0 * resp])
    variance = np.vstack([(0.01 * np.abs(resp)) ** 2, np.ones(omega.size)])
    flags = np.zeros(frf.shape, dtype=np.int64)
    frf[0, 3] = np.nan  # a line without excitation
    variance[0, 3] = np.nan
    flags[0, 3] = 1
    return SimpleNamespace(omega=omega, frf=frf, variance=variance, flags=flags,
                           output_names=("motor_velocity", "arm_acceleration"),
                           sample_rate=1.0 / DT, periods=4)


def _rom_frf(position: float, omega: np.ndarray) -> np.ndarray:
    """Discrete (ZOH, T = DT) torque -> motor velocity response of a ROM family member."""
    from flexarm_ros.sim.discrete import DiscretePlant

    member = next(p for p in _members() if p.metadata["load_position"] == position)
    return DiscretePlant(velocity_path(member), DT).frequency_response(omega)[0, 0]


def _frf_file(path: Path, est: Any, load_position: float | None = None) -> Path:
    from flexarm_ros.io.frf_file import FrfData, save_frf

    data = FrfData(omega=est.omega, frf=est.frf, variance=est.variance, flags=est.flags,
                   periods=est.periods, sample_rate=est.sample_rate,
                   output_names=est.output_names, load_position=load_position)
    return save_frf(path, data)


#: The demo's line grid: 2 Hz lines from 2 Hz to 2490 Hz [rad/s].
DEMO_LINES = 2.0 * math.pi * 2.0 * np.arange(1, 1246)


def test_live_frf_message_decodes_to_the_estimator_arrays() -> None:
    from flexarm_ros.nodes._frf_wire import decode_frf_message, frf_message

    omega = np.geomspace(1.0, 1e4, 40)
    resp = 1.0 / (1j * omega * 0.044)
    est = _frf_estimate(omega, resp)
    data = decode_frf_message(frf_message(est, load_position=0.185))
    np.testing.assert_array_equal(data.omega, omega)
    np.testing.assert_array_equal(data.frf, est.frf)  # NaN on the unexcited line
    np.testing.assert_array_equal(data.variance, est.variance)
    np.testing.assert_array_equal(data.flags, est.flags)
    assert data.output_names == ("motor_velocity", "arm_acceleration")
    assert (data.sample_rate, data.periods, data.load_position) == (1.0 / DT, 4, 0.185)
    keep = np.arange(40) != 3
    np.testing.assert_array_equal(data.valid[0], keep)
    assert decode_frf_message(frf_message(est)).load_position is None


@pytest.mark.ros
def test_the_live_frf_topic_is_a_plant_of_the_set(procs: Processes, probe: Probe) -> None:
    from flexarm_ros.control.tuning import frf_plant
    from flexarm_ros.io.frf_file import FrfData
    from flexarm_ros.nodes.frf_estimator import frf_message
    from flexarm_ros.sim.discrete import DiscretePlant

    member = next(p for p in _members() if p.metadata["load_position"] == 0.19)
    omega = np.geomspace(0.05, 0.999 * math.pi / DT, 3000)
    resp = DiscretePlant(velocity_path(member), DT).frequency_response(omega)[0, 0]
    est = _frf_estimate(omega, resp)
    pub = probe.publisher("/frf_estimator/frf", type(frf_message(est)), _qos(latched=True))
    pub.publish(frf_message(est))  # latched: the tuner gets it when it connects
    results = probe.record("/tuner/result", String, _qos(latched=True))
    _start(procs, tuner={"plants__family": False, "plants__frf_topic": "frf_estimator/frf"})
    keep = np.arange(omega.size) != 3
    data = FrfData(omega=omega[keep], frf=resp[keep], variance=est.variance[0, keep],
                   periods=4, sample_rate=1.0 / DT, output_names=("motor_velocity",))
    expected = tune([frf_plant(data, name="live FRF")], ["S:1.4"], design=_design(),
                    region=False)
    assert expected.applicable
    _wait_for_tuner(probe)
    probe.spin_until(lambda: pub.get_subscription_count() >= 1, 30.0, "the tuner's FRF reader")
    probe.spin_for(0.5)
    answer = _call_tune(probe)
    assert answer.success, answer.message
    assert probe.get_parameters("velocity_controller", GAINS) == {"gains.p": expected.kp,
                                                                  "gains.i": expected.ki}
    report = _last_result(probe, results, 1)
    assert report["plants"] == [{"name": "live FRF", "kind": "frf", "load_position": None}]
    assert "0 plant(s) + live FRF 'frf_estimator/frf'" in procs.log("tuner")


@pytest.mark.ros
def test_a_live_frf_gives_the_gains_of_the_same_frf_in_a_file(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    # Issue 12 sec. 3: a ROM FRF from 2 Hz. Before the fix the live route skipped the
    # low-frequency integrator extension of the file route: kp 0.111, ki 13.4 (not
    # applicable) against the file's kp 0.0917, ki 0.304.
    from flexarm_ros.control.tuning import load_frf_plants
    from flexarm_ros.nodes.frf_estimator import frf_message

    est = _frf_estimate(DEMO_LINES, _rom_frf(0.19, DEMO_LINES))
    path = _frf_file(tmp_path / "frf_190mm.npz", est, load_position=0.19)
    by_file = tune(load_frf_plants([path]), ["S:1.4"], design=_design(), region=False)
    assert by_file.applicable, by_file.reason
    pub = probe.publisher("/frf_estimator/frf", type(frf_message(est)), _qos(latched=True))
    pub.publish(frf_message(est))
    results = probe.record("/tuner/result", String, _qos(latched=True))
    _start(procs, tuner={"plants__family": False, "plants__frf_topic": "frf_estimator/frf"})
    _wait_for_tuner(probe)
    probe.spin_until(lambda: pub.get_subscription_count() >= 1, 30.0, "the tuner's FRF reader")
    probe.spin_for(0.5)
    answer = _call_tune(probe)
    report = _last_result(probe, results, 1)
    assert abs(report["kp"] - by_file.kp) <= 1e-12 * by_file.kp, (report["kp"], by_file.kp)
    assert abs(report["ki"] - by_file.ki) <= 1e-12 * by_file.ki, (report["ki"], by_file.ki)
    assert answer.success, answer.message
    assert report["applicable"] is True


@pytest.mark.ros
def test_load_frf_replaces_the_plant_set_at_run_time(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    from flexarm_ros.control.tuning import load_frf_plants

    files = [str(_frf_file(tmp_path / f"frf_{mm}mm.npz", _frf_estimate(
        DEMO_LINES, _rom_frf(mm / 1000.0, DEMO_LINES)), load_position=mm / 1000.0))
        for mm in (190, 200)]
    expected = tune(load_frf_plants(files), ["S:1.4"], design=_design(), region=False)
    assert expected.applicable, expected.reason
    _start(procs, tuner={"plants__family": False})
    _wait_for_tuner(probe)
    answer = _call_tune(probe)
    assert not answer.success and "No plant configured" in answer.message, answer.message

    # a file that cannot be read: refused with the reason, the node keeps its (empty) set
    missing = str(tmp_path / "no_such_frf.npz")
    ok = probe.set_parameters("tuner", {"plants.frf_files": [files[0], missing]}, atomic=True)
    assert ok.successful, ok.reason
    answer = _call_tune(probe, service="/tuner/load_frf")
    assert not answer.success
    assert "no_such_frf.npz" in answer.message and "unchanged (0 plant(s))" in answer.message
    assert not _call_tune(probe).success  # still no plant

    ok = probe.set_parameters("tuner", {"plants.frf_files": files}, atomic=True)
    assert ok.successful, ok.reason
    answer = _call_tune(probe, service="/tuner/load_frf")
    assert answer.success, answer.message
    assert "2 plant(s)" in answer.message
    answer = _call_tune(probe)
    assert answer.success, answer.message
    assert probe.get_parameters("velocity_controller", GAINS) == {"gains.p": expected.kp,
                                                                  "gains.i": expected.ki}
    # the tuner process is the one started above: no restart to change its plant set
    assert procs.log("tuner").count("tuner: 0 plant(s)") == 1
