"""The online FRF when the estimator is not the only reader of the loop (issue 12, section 7).

frf_estimator is not part of the lock-step loop: plant_sim waits for velocity_controller only,
so while the estimator's callbacks are delayed (other processes on the CPUs: recorders, other
subscribers) the samples queue up in its subscriptions' history. The burst test makes that
deterministic: the test process publishes a whole experiment at once, faster than the
estimator's callbacks run, as a loop does while the estimator is starved.

In the loop test, plant_sim (lock-step), velocity_controller, excitation and frf_estimator run
as in test_ident_nodes.py, and two more processes (test/nodes/loop_listener.py) subscribe every
loop topic at full rate, as a user's own recorders would. The identification must complete with a
gap-free record, and the estimator's FRF must equal :func:`flexarm_ros.ident.estimate_frf` on
the samples the test process recorded. DDS isolation: test/conftest.py.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from nodeproc import Probe, Processes, node_command, params
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from flexarm_ros.ident import MultisineDesign, design_multisine, estimate_frf
from flexarm_ros.io.frf_file import load_frf

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config"
FS = 5000.0
OUTPUTS = ("motor_velocity", "arm_acceleration")
N, TRANSIENT, PERIODS = 500, 1, 4
SIGNAL = "/torque_offset"  # see test_ident_nodes.py: the excitation remapped onto the input
TO_SIGNAL = ("-r", f"excitation/signal:={SIGNAL[1:]}")


def _k(msg: Any) -> int:
    ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return round(ns * 1e-9 * FS)


def _qos(depth: int = 100_000, *, latched: bool = False) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _trigger(probe: Probe, service: str) -> Any:
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=20.0), service
    future = client.call_async(Trigger.Request())
    probe.executor.spin_until_future_complete(future, timeout_sec=20.0)
    assert future.done(), f"{service} did not answer"
    return future.result()


def test_online_frf_with_two_extra_full_rate_subscribers_equals_the_offline_frf(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    out_file = tmp_path / "frf.npz"
    joints = probe.record("/joint_states", JointState, _qos())
    accel = probe.record("/accel", Imu, _qos())
    signal = probe.record(SIGNAL, JointState, _qos())
    design_msgs = probe.record("/excitation/design", String, _qos(10, latched=True))
    est_status = probe.record("/frf_estimator/status", String, _qos(1000))

    def last(records: list[tuple[float, Any]]) -> dict[str, Any]:
        return json.loads(records[-1][1].data) if records else {}

    for i in (1, 2):
        procs.start([sys.executable, str(ROOT / "test" / "nodes" / "loop_listener.py"),
                     f"loop_listener_{i}", SIGNAL[1:]], f"listener_{i}")
    procs.start(node_command(
        "frf_estimator", *params(output_file=str(out_file), load_position=0.19,
                                 timing_mode="lock_step"),
        *TO_SIGNAL, params_file=CONFIG / "frf_estimator.yaml"), "frf_estimator")
    procs.start(node_command(
        "excitation",
        *params(period_samples=N, transient_periods=TRANSIENT, periods=PERIODS,
                band_hz="[5.0,500.0]", rms=0.5, timing_mode="lock_step"),
        *TO_SIGNAL, params_file=CONFIG / "excitation.yaml"), "excitation")
    procs.start(node_command(
        "velocity_controller",
        *params(gains__p=0.4, gains__i=0.0, additive_input__synchronous=True,
                timing_mode="lock_step", additive_input__timeout=5.0, watchdog__timeout=0.0,
                state__publish_every=0),
        params_file=CONFIG / "velocity_controller.yaml"), "velocity_controller")
    procs.start(node_command(
        "plant_sim", *params(timing_mode="lock_step", realism__encoder_bits=0,
                             lock_step__timeout=10.0),
        params_file=CONFIG / "plant_sim.yaml"), "plant_sim")
    probe.wait_for_endpoints(
        subscribers={SIGNAL: 5, "/joint_states": 6, "/accel": 4},
        publishers={SIGNAL: 1, "/torque_cmd": 1, "/joint_states": 1},
        timeout=120.0,
    )
    probe.spin_until(lambda: len(signal) > 20 and min(last(est_status).get(
        "received", {"": 0}).values()) > 0, 40.0, "idle samples at the estimator")
    probe.spin_for(1.0)  # the listeners' endpoints matched too
    response = _trigger(probe, "/excitation/start")
    assert response.success, response.message

    def saved() -> bool:
        s = last(est_status)
        if s.get("state") == "failed":
            raise AssertionError(f"frf_estimator failed: {s['error']}; status {s}")
        return bool(s.get("saved"))

    try:
        probe.spin_until(saved, 180.0, "the FRF file of frf_estimator")
    except AssertionError as err:
        raise AssertionError(f"{err}; estimator {last(est_status)}") from None
    data = json.loads(design_msgs[0][1].data)
    design = MultisineDesign.from_dict(data)
    k0, total = data["experiment"]["start_index"], data["experiment"]["total_samples"]
    end = k0 + total + 2
    probe.spin_until(lambda: _k(signal[-1][1]) >= end and _k(joints[-1][1]) >= end
                     and _k(accel[-1][1]) >= end, 20.0, "samples after the experiment")

    # The test process's own record is gap-free too, and the offline FRF of it is the node's.
    joint = {_k(m): m for _, m in joints}
    acc = {_k(m): m.linear_acceleration.y for _, m in accel}
    sig = {_k(m): m.effort[0] for _, m in signal}
    run = np.arange(k0, k0 + total)
    missing = [int(k) for k in run if k not in joint or k + 1 not in joint or k not in acc
               or k not in sig]
    assert not missing, f"the test's own record lacks samples {missing[:10]}"
    u = np.array([joint[int(k) + 1].effort[0] for k in run])
    y = np.vstack([[joint[int(k)].velocity[0] for k in run], [acc[int(k)] for k in run]])
    r = np.array([sig[int(k)] for k in run])
    ref = estimate_frf(u, y, design=design, reference=r, transient_periods=TRANSIENT,
                       output_names=OUTPUTS, input_name="torque", sample_index=run - k0)
    online = load_frf(out_file)
    assert online.periods == PERIODS
    frf_err = np.max(np.abs(online.frf - ref.frf) / np.abs(ref.frf))
    assert frf_err <= 1e-12, frf_err
    np.testing.assert_allclose(online.variance, ref.variance, rtol=1e-9)
    final = last(est_status)
    assert final["dropped_samples"] == [] and final["error"] is None
    for i in (1, 2):
        procs.stop(f"listener_{i}")
        print(f"listener_{i}: {procs.log(f'listener_{i}').strip().splitlines()[-1:]}")
    print(f"estimator received {final['received']}; FRF vs offline {frf_err:.1e}")


def test_a_burst_of_a_whole_experiment_reaches_the_estimator_without_loss(
    procs: Processes, probe: Probe, tmp_path: Path
) -> None:
    out_file = tmp_path / "burst.npz"
    status = probe.record("/frf_estimator/status", String, _qos(1000))
    deep = _qos(200_000)  # the test's writers keep every sample until the reader has it
    pubs = {
        "joint": probe.publisher("/joint_states", JointState, deep),
        "accel": probe.publisher("/accel", Imu, deep),
        "signal": probe.publisher("/excitation/signal", JointState, deep),
    }
    design_pub = probe.publisher("/excitation/design", String, _qos(1, latched=True))
    procs.start(node_command(
        "frf_estimator", *params(output_file=str(out_file), load_position=0.2,
                                 timing_mode="lock_step"),
        params_file=CONFIG / "frf_estimator.yaml"), "frf_estimator")
    for pub in pubs.values():
        probe.wait_matched(pub)
    periods, n_per, start = 80, 64, 1000
    total = (1 + periods) * n_per  # 5184 samples, 15552 messages
    design = design_multisine(sample_rate=FS, band_hz=(100.0, 1000.0), period_samples=n_per,
                              phases="schroeder", rms=0.3)
    data = design.to_dict()
    data["experiment"] = {"run": 1, "injection": "torque", "periods": periods,
                          "transient_periods": 1, "start_index": start,
                          "start_time": start / FS, "total_samples": total, "lead_samples": 1}
    design_pub.publish(String(data=json.dumps(data)))
    probe.spin_until(lambda: status and json.loads(status[-1][1].data)["state"] == "measuring",
                     20.0, "the estimator measuring")
    r = design.samples_at(np.arange(total + 1))
    y = np.convolve(r, [0.5, 0.3, 0.2])[: total + 1]  # a plant: FIR, exactly known FRF
    for n in range(total + 1):  # the whole experiment in one burst, no spinning in between
        js = JointState()
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(round((start + n) * 1e9 / FS),
                                                              1_000_000_000)
        js.name, js.position, js.velocity = ["motor_joint"], [0.0], [float(y[n])]
        js.effort = [float(r[n - 1]) if n else 0.0]
        imu = Imu()
        imu.header.stamp = js.header.stamp
        imu.linear_acceleration.y = float(-y[n])
        ex = JointState()
        ex.header.stamp = js.header.stamp
        ex.name, ex.effort, ex.position = ["excitation"], [float(r[n])], [float(n)]
        pubs["joint"].publish(js)
        pubs["accel"].publish(imu)
        pubs["signal"].publish(ex)

    def last() -> dict[str, Any]:
        return json.loads(status[-1][1].data) if status else {}

    probe.spin_until(lambda: last().get("state") in ("done", "failed") and (
        last()["state"] == "failed" or last().get("saved")), 120.0, "the end of the measurement")
    assert last()["state"] == "done", last()
    probe.spin_for(1.5)  # the 2 Hz status after the last messages
    final = last()
    assert final["dropped_samples"] == [] and final["error"] is None
    assert final["received"] == {"joint_states": total + 1, "accel": total + 1,
                                 "excitation/signal": total + 1}
    got = load_frf(out_file)
    ref = estimate_frf(r[:total], np.vstack([y[:total], -y[:total]]), design=design,
                       reference=r[:total], transient_periods=1)
    assert np.max(np.abs(got.frf - ref.frf) / np.abs(ref.frf)) <= 1e-12
    w = design.omega / FS
    h = 0.5 + 0.3 * np.exp(-1j * w) + 0.2 * np.exp(-2j * w)
    assert np.max(np.abs(got.frf[0] - h) / np.abs(h)) <= 1e-9
    assert got.periods == periods and math.isclose(got.load_position, 0.2)
