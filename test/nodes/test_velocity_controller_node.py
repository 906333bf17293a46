"""Tests of the ``velocity_controller`` node (separate processes; DDS isolation: test/conftest.py).

The node runs as ``python -m flexarm_ros.nodes.velocity_controller`` (and ``plant_sim`` as
another process for the closed-loop tests); the test process is a probe (test/nodes/nodeproc.py)
that records ``~/state`` / ``torque_cmd``, plays a fake encoder or excitation, and calls the
parameter services. Reference values are computed here independently: the design from the YAML
values, the ROM family as plant_sim builds it, the offline loop of
:func:`flexarm_ros.control.simulate_closed_loop`.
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

from flexarm_ros.control import (
    ControllerDesign,
    VelocityController,
    closed_loop_poles,
    simulate_closed_loop,
    simulate_step_reference,
)
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import RomFamily, build_family
from flexarm_ros.model.plant import Plant
from flexarm_ros.model.rom import ActuatorModel

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "config" / "velocity_controller.yaml"
PLANT_CONFIG = ROOT / "config" / "plant_sim.yaml"
DT = 2e-4
PERIOD_NS = 200_000
NODE = "velocity_controller"
STATE_TOPIC = f"/{NODE}/state"
# The tests assert every ~/state record and torque_cmd answer of a run: the controller's keep-last
# writers (depth 1000 and 10 by default) drop the oldest samples the probe has not acknowledged (a
# stalled reader loses them), so they get a history that holds a whole run.
STATE_DEPTH = 20_000
HISTORY = tuple(a for topic in (STATE_TOPIC, "/torque_cmd")
                for a in ("-p", f"qos_overrides.{topic}.publisher.depth:={STATE_DEPTH}"))
FIELDS = ("reference", "feedback", "error", "output", "unsaturated_output", "additive_torque",
          "command", "integral_term", "saturated", "held", "kp", "ki")
LOCK_STEP_PLANT = params(timing_mode="lock_step", realism__encoder_bits=0,
                         realism__torque_limit=math.inf)


# ------------------------------------------------------------------ independent references
def _config() -> dict[str, Any]:
    return read_ros_parameters(CONFIG, NODE)


def _design(**changes: float) -> ControllerDesign:
    """The design of config/velocity_controller.yaml, built here field by field."""
    cfg = _config()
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


def _family() -> RomFamily:
    """The ROM family plant_sim builds from config/plant_sim.yaml and config/arm.yaml."""
    model = read_ros_parameters(PLANT_CONFIG, "plant_sim")["model"]
    return build_family(
        load_arm_parameters(ROOT / "config" / "arm.yaml"),
        tuple(model["positions"]),
        n_modes=int(model["n_modes"]),
        cutoff=float(model["cutoff"]),
        damping=float(model["damping"]),
        actuator=ActuatorModel(
            bandwidth=float(model["actuator_bandwidth"]), damping=float(model["actuator_damping"])
        ),
    )


def _simulated_plant() -> Plant:
    load = float(read_ros_parameters(PLANT_CONFIG, "plant_sim")["load_position"])
    return _family().at(load).plant


def _velocity_plant(plant: Plant) -> Plant:
    """torque -> motor_velocity without the rigid angle state (a zero column of A and C)."""
    p = plant.select(outputs=["motor_velocity"])
    keep = [j for j in range(p.n_states) if np.any(p.A[:, j]) or np.any(p.C[:, j])]
    assert len(keep) == p.n_states - 1
    return Plant(p.A[np.ix_(keep, keep)], p.B[keep], p.C[:, keep], p.D,
                 input_names=p.input_names, output_names=p.output_names)


def _rel(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


# ------------------------------------------------------------------------------ fixtures
def _reliable(depth: int = 10_000) -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)


def _start_controller(procs: Processes, **values: object) -> None:
    """Start the node with the YAML, ``joint_states`` reliable (lock-step) and ``values``, and
    ``~/state`` and ``torque_cmd`` histories of STATE_DEPTH samples."""
    values = {"timing_mode": "lock_step", **values}
    procs.start(node_command(NODE, *params(**values), *HISTORY, params_file=CONFIG), NODE)


def _start_plant(procs: Processes, probe: Probe) -> None:
    """Start plant_sim in lock-step once the controller (and probe) are connected."""
    probe.wait_for_endpoints(subscribers={"/joint_states": 1},
                             publishers={"/torque_cmd": 1, STATE_TOPIC: 1})
    probe.wait_subscriptions_matched({STATE_TOPIC: 1})  # the probe gets the first sample's
    procs.start(node_command("plant_sim", *LOCK_STEP_PLANT, params_file=PLANT_CONFIG),
                "plant_sim")


def _rows(records: list[tuple[float, Any]]) -> dict[int, dict[str, float]]:
    """State records by sample index k = stamp / T (sample records only)."""
    out: dict[int, dict[str, float]] = {}
    for _, msg in records:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        k, rest = divmod(ns, PERIOD_NS)
        assert list(msg.name) == list(FIELDS)
        if rest == 0 and not msg.position[FIELDS.index("held")]:
            out[int(k)] = dict(zip(FIELDS, msg.position, strict=True))
    return out


def _wait_samples(probe: Probe, state: list[tuple[float, Any]], last: int, timeout: float) -> None:
    last_ns = last * PERIOD_NS
    held = FIELDS.index("held")

    def done() -> bool:  # (a watchdog record, held = 1, carries the node's clock: not a sample)
        return any(
            m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec >= last_ns
            and not m.position[held]
            for _, m in state[-50:]
        )

    probe.spin_until(lambda: bool(state), 90.0, "the first sample")  # (plant_sim's start-up)
    # (a limit on progress: a loaded machine runs the lock-step loop at 50-100 samples/s)
    probe.spin_while_progressing(done, lambda: len(state), timeout, f"the state of sample {last}")


def _columns(rows: dict[int, dict[str, float]], first: int, last: int) -> dict[str, np.ndarray]:
    # Reliable delivery of every record needs a writer history that holds all unacknowledged
    # ones: STATE_DEPTH, far more than the runs here.
    assert max(rows) < STATE_DEPTH, f"the run outgrew the ~/state history: {max(rows)} samples"
    missing = [k for k in range(first, last + 1) if k not in rows]
    assert not missing, f"samples missing in ~/state: {missing[:10]} ..."
    return {f: np.array([rows[k][f] for k in range(first, last + 1)]) for f in FIELDS}


class _FakeEncoder:
    """``joint_states`` from the probe: sample k has velocity ``y[k]`` and stamp k T."""

    def __init__(self, probe: Probe, y: np.ndarray) -> None:
        self.probe = probe
        self.y = y
        self.pub = probe.publisher("/joint_states", JointState, _reliable(100))
        self.msg = JointState()
        self.msg.name = ["motor_joint"]
        self.sent: dict[int, float] = {}

    def connect(self) -> None:
        self.probe.wait_matched(self.pub)

    def play(self, ks: range, spacing: float) -> None:
        """Publish samples ``ks``, ``spacing`` s of wall time apart (spinning the probe)."""
        import time

        msg = self.msg
        for k in ks:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
            msg.velocity = [float(self.y[k])]
            self.sent[k] = time.monotonic()  # before: the node may get it while publish() runs
            self.pub.publish(msg)
            self.probe.spin_for(spacing)


def _split(commands: list[tuple[float, Any]]) -> tuple[dict[int, int], list[int]]:
    """Positions in ``commands`` of the answers (the first command stamped k T, by k) and of the
    watchdog zeros (later commands repeating the last sample's stamp). One writer, one topic:
    ``commands`` is in publishing order."""
    first: dict[int, int] = {}
    repeats: list[int] = []
    for i, (_, m) in enumerate(commands):
        k = (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) // PERIOD_NS
        if k in first:
            repeats.append(i)
        else:
            first[k] = i
    return first, repeats


# --------------------------------------------------------------------------------- tests
def test_yaml_gains_are_well_inside_the_stable_region_of_the_rom_family() -> None:
    cfg = _config()
    assert cfg["notch"]["frequency"] == 2640.0  # sec. 3.7
    assert cfg["lowpass"]["frequency"] == 4750.0
    design = _design()
    members = _family().members()
    assert len(members) == 5
    # Every pole of the loop on the velocity path (the rigid angle state, which the loop
    # cannot move, removed), with the YAML gains and with both gains doubled.
    plants = [_velocity_plant(rom.plant) for rom in members]
    for scale in (1.0, 2.0):
        d = design.with_gains(scale * design.kp, scale * design.ki)
        for plant in plants:
            radius = np.max(np.abs(closed_loop_poles(plant, d, include_hidden=True)))
            assert radius < 1.0 - 2e-4, (scale, radius)
    # ... and not trivially so: 4 x kp is unstable on every member.
    d = design.with_gains(4.0 * design.kp, design.ki)
    for plant in plants:
        assert np.max(np.abs(closed_loop_poles(plant, d, include_hidden=True))) > 1.0


@pytest.mark.ros
def test_lock_step_step_response_equals_the_offline_closed_loop(
    procs: Processes, probe: Probe
) -> None:
    steps, step_time, amplitude = 2500, 0.01, 10.0
    state = probe.record(STATE_TOPIC, JointState, _reliable(STATE_DEPTH))
    _start_controller(procs, reference__profile="step", reference__step_time=step_time,
                      reference__amplitude=amplitude)
    _start_plant(procs, probe)
    _wait_samples(probe, state, steps, timeout=45.0)
    rows = _rows(state)
    first = min(rows)
    assert first < round(step_time / DT)  # the plant rests (zero state, zero torque) before
    got = _columns(rows, first, steps)

    ref = simulate_step_reference(_simulated_plant(), _design(), amplitude=amplitude,
                                  duration=steps * DT, step_time=step_time)
    k = slice(first, steps + 1)
    np.testing.assert_array_equal(got["reference"], ref.reference[k])
    assert _rel(got["feedback"], ref.measurement[k]) <= 1e-9
    assert _rel(got["output"], ref.controller_output[k]) <= 1e-9
    assert _rel(got["command"], ref.torque[k]) <= 1e-9
    assert _rel(got["integral_term"], ref.integral_term[k]) <= 1e-9
    # The response is a real one: the motor accelerates towards the set-point.
    assert ref.measurement[steps] > 0.5 * amplitude
    assert np.max(np.abs(ref.controller_output)) > 0.5


@pytest.mark.ros
def test_synchronous_additive_input_is_applied_at_its_own_sample(
    procs: Processes, probe: Probe
) -> None:
    steps, quiet = 1500, 200
    rng = np.random.default_rng(3)
    offset = np.where(np.cumsum(rng.random(steps + 1) < 0.05) % 2 == 0, 0.2, -0.2)
    # Zero for the first samples: plant_sim starts when it sees the controller, and this probe
    # may then miss the very first samples (the controller applies 0 after overtaking).
    offset[:quiet] = 0.0
    pub = probe.publisher("/torque_offset", JointState, _reliable(100))
    excitation = JointState()
    excitation.name = ["motor_joint"]

    def on_sample(msg: Any) -> None:  # the excitation for sample k, stamped k, sent on seeing k
        k = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // PERIOD_NS
        if k <= steps:
            excitation.header.stamp = msg.header.stamp
            excitation.effort = [float(offset[k])]
            pub.publish(excitation)

    probe.subscribe("/joint_states", JointState, _reliable(100), on_sample)
    state = probe.record(STATE_TOPIC, JointState, _reliable(STATE_DEPTH))
    _start_controller(procs, reference__profile="step", reference__step_time=0.02,
                      reference__amplitude=5.0, additive_input__synchronous=True,
                      additive_input__timeout=5.0)
    probe.wait_for_endpoints(subscribers={"/torque_offset": 1})
    _start_plant(procs, probe)
    _wait_samples(probe, state, steps, timeout=45.0)
    rows = _rows(state)
    first = min(rows)
    assert first < 100  # before the set-point step at sample 100
    got = _columns(rows, first, steps)
    # Each sample used the excitation stamped with it, not a neighbour's.
    np.testing.assert_array_equal(got["additive_torque"], offset[first:])
    assert np.count_nonzero(np.diff(offset[quiet:])) > 20

    t = np.arange(steps + 1) * DT
    ref = simulate_closed_loop(_simulated_plant(), _design(), np.where(t >= 0.02, 5.0, 0.0),
                               torque=offset)
    k = slice(first, steps + 1)
    assert _rel(got["feedback"], ref.measurement[k]) <= 1e-9
    assert _rel(got["command"], ref.torque[k]) <= 1e-9
    assert _rel(got["output"], ref.controller_output[k]) <= 1e-9
    assert np.max(np.abs(ref.measurement)) > 1.0


@pytest.mark.ros
def test_a_resent_sample_gets_the_same_answer_and_a_late_source_costs_no_wait(
    procs: Processes, probe: Probe
) -> None:
    """The probe is a lock-step plant: it sends sample k + 1 on the answer to sample k, re-sends
    sample DUP once after answering it (as plant_sim re-sends a sample whose command it did not
    get), and is the synchronous torque_offset source, whose first value to arrive is stamped
    FIRST (published before the first sample: the values before it are "lost"). Samples before
    FIRST can never get a value: they are answered at once with 0 (``additive_unsynced``), not
    after a wait and a miss; the re-sent sample is answered with the same command and does not
    update the controller a second time."""
    import time

    n, first_value, dup, timeout = 60, 20, 30, 3.0
    y = 0.2 * np.sin(0.05 * np.arange(n)) + 0.01 * np.arange(n) / n
    offset = np.where(np.arange(n) >= first_value, 0.1 * np.cos(0.3 * np.arange(n)), 0.0)
    joint_pub = probe.publisher("/joint_states", JointState, _reliable(100))
    offset_pub = probe.publisher("/torque_offset", JointState, _reliable(100))
    status = probe.record(f"/{NODE}/status", String, _reliable(100))
    answers: list[tuple[int, float, float]] = []  # (k, command, wall time)
    sent: dict[int, float] = {}

    def send(k: int) -> None:
        msg = JointState()
        msg.name = ["motor_joint"]
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
        msg.velocity = [float(y[k])]
        sent[k] = time.monotonic()
        joint_pub.publish(msg)

    def send_offset(k: int) -> None:
        if first_value <= k < n:
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * PERIOD_NS, 1_000_000_000)
            msg.effort = [float(offset[k])]
            offset_pub.publish(msg)

    def on_command(msg: Any) -> None:
        k = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // PERIOD_NS
        answers.append((k, msg.effort[0], time.monotonic() - sent[k]))
        if k == dup and sum(1 for a in answers if a[0] == dup) == 1:
            send(dup)  # the same sample again
            return
        if k + 1 < n:
            if k + 3 >= first_value + 3:
                send_offset(k + 3)
            send(k + 1)

    probe.subscribe("/torque_cmd", JointState, _reliable(100), on_command)
    _start_controller(procs, additive_input__synchronous=True, additive_input__timeout=timeout,
                      watchdog__timeout=0.0)
    probe.wait_for_endpoints(subscribers={"/torque_offset": 1},
                             publishers={"/torque_cmd": 1, f"/{NODE}/status": 1})
    probe.wait_matched(joint_pub)
    probe.wait_matched(offset_pub)
    for k in range(first_value, first_value + 3):  # the first values, before sample 0
        send_offset(k)
    probe.spin_for(0.5)  # (they arrive before sample 0, which therefore does not wait)
    send(0)
    probe.spin_until(lambda: any(a[0] == n - 1 for a in answers), 60.0, "the last answer")
    probe.spin_until(lambda: bool(status) and json.loads(status[-1][1].data)["samples"] == n,
                     5.0, "the status after the last sample")
    final = json.loads(status[-1][1].data)

    ks = [a[0] for a in answers]
    assert ks == [*range(dup + 1), dup, *range(dup + 1, n)]
    commands = np.array([a[1] for a in answers])
    once = np.delete(commands, dup + 1)  # the answer to the re-sent sample removed
    expected = VelocityController(_design()).run(0.0 - y) + offset
    np.testing.assert_allclose(once, expected, rtol=1e-12, atol=1e-15)
    assert commands[dup + 1] == commands[dup]  # the same answer again
    assert np.count_nonzero(offset[first_value:]) == n - first_value  # the offsets show
    # No sample waited for a value that could not come (each wait would cost the timeout).
    assert max(a[2] for a in answers) < timeout / 2, max(a[2] for a in answers)
    assert final["additive_unsynced"] == first_value
    assert final["additive_misses"] == 0 and final["duplicate_samples"] == 1
    assert final["samples"] == n and final["stamp_resets"] == 0


@pytest.mark.ros
def test_live_atomic_gain_change_is_bumpless_and_takes_effect_on_one_sample(
    procs: Processes, probe: Probe
) -> None:
    steps, change_after = 2000, 700
    new = {"gains.p": 0.3, "gains.i": 2.0}
    state = probe.record(STATE_TOPIC, JointState, _reliable(STATE_DEPTH))
    _start_controller(procs, reference__profile="step", reference__step_time=0.01,
                      reference__amplitude=10.0)
    _start_plant(procs, probe)
    _wait_samples(probe, state, change_after, timeout=40.0)
    result = probe.set_parameters(NODE, new, atomic=True)
    assert result.successful, result.reason
    _wait_samples(probe, state, steps, timeout=40.0)
    rows = _rows(state)
    first = min(rows)
    got = _columns(rows, first, steps)

    # P and I switch on the same sample k_c.
    switched = np.flatnonzero(got["kp"] == new["gains.p"])
    assert switched.size
    c = int(switched[0])
    assert c > change_after - first
    assert np.all(got["kp"][:c] == _design().kp) and np.all(got["kp"][c:] == new["gains.p"])
    assert np.all(got["ki"][:c] == _design().ki) and np.all(got["ki"][c:] == new["gains.i"])

    # The node's controller equals the core's, run on the node's own errors with the same switch.
    e = got["error"]
    old_design = _design()
    new_design = old_design.with_gains(new["gains.p"], new["gains.i"])
    ctrl, cont = VelocityController(old_design), VelocityController(old_design)
    naive = VelocityController(old_design)
    before = np.array([ctrl.update(v) for v in e[:c]])
    cont.run(e[:c])
    naive.run(e[:c])
    assert _rel(got["output"][:c], before) <= 1e-12
    ctrl.set_design(new_design, bumpless=True)
    naive.set_design(new_design, bumpless=False)
    u_new, u_old, u_naive = ctrl.update(e[c]), cont.update(e[c]), naive.update(e[c])
    after = np.concatenate([[u_new], ctrl.run(e[c + 1:])])
    assert _rel(got["output"][c:], after) <= 1e-12

    # The jump against continuing with the old gains obeys the bound of the core's docstring:
    # |du| <= |f0 (dkp (e[k] - e[k-1]) + dki T/2 (e[k] + e[k-1]))|.
    f0 = new_design.fixed_feedthrough
    dkp, dki = new_design.kp - old_design.kp, new_design.ki - old_design.ki
    bound = abs(f0 * (dkp * (e[c] - e[c - 1]) + dki * DT / 2 * (e[c] + e[c - 1])))
    jump = abs(got["output"][c] - u_old)
    assert jump <= bound * (1 + 1e-9) + 1e-15
    assert abs(e[c]) > 1.0  # the change happened with a large error ...
    assert abs(u_naive - u_old) > 20.0 * bound  # ... where a plain switch would jump


@pytest.mark.ros
def test_watchdog_commands_zero_within_its_timeout_and_resumes_from_the_held_state(
    procs: Processes, probe: Probe
) -> None:
    timeout = 0.5  # (a loaded 2-core machine stalls processes for a few 100 ms)
    commands = probe.record("/torque_cmd", JointState, _reliable())
    state = probe.record(STATE_TOPIC, JointState, _reliable(STATE_DEPTH))
    y = 0.2 * np.sin(0.05 * np.arange(250))
    encoder = _FakeEncoder(probe, y)
    _start_controller(procs, reference__profile="step", reference__amplitude=1.0,
                      watchdog__timeout=timeout)
    probe.wait_for_endpoints(publishers={"/torque_cmd": 1, STATE_TOPIC: 1})
    encoder.connect()

    # The encoder runs (about 300 Hz), then stops.
    encoder.play(range(150), 0.003)
    probe.spin_until(lambda: bool(_split(commands)[1]), 10.0, "the watchdog's zero torque")
    answers, trip = _split(commands)
    t_zero = commands[trip[0]][0]
    last = max(answers)
    # (DDS may drop the first samples while the endpoints finish matching: all checks use the
    # samples the controller answered.)
    assert len(answers) >= 100 and last >= 145
    assert max(answers.values()) < trip[0]  # no zero while the encoder ran
    delay = t_zero - encoder.sent[last]  # last answered sample -> arrival of the zero
    assert timeout <= delay <= 1.1 * timeout + 0.25, delay
    probe.spin_for(0.2)  # it keeps commanding zero while tripped (every timeout/10)
    trip = _split(commands)[1]
    assert len(trip) >= 3
    assert all(list(commands[i][1].effort) == [0.0]
               and commands[i][1].header.stamp.nanosec == last * PERIOD_NS for i in trip)
    held = [m for _, m in state if m.position[FIELDS.index("held")] == 1.0]
    assert len(held) == 1 and held[0].position[FIELDS.index("command")] == 0.0

    # The encoder comes back: the controller resumes from the state frozen at the trip.
    encoder.play(range(150, 250), 0.003)
    _wait_samples(probe, state, 249, timeout=5.0)
    answers, repeats = _split(commands)
    again = [i for i in repeats if i > trip[-1]]
    # No zero between the first answer after the resume and the last one (the stream ran).
    resumed = [answers[k] for k in answers if k >= 150]
    assert len(resumed) >= 90
    assert not [i for i in again if min(resumed) < i < max(resumed)]
    rows = _rows(state)
    done = sorted(rows)
    assert sorted(answers) == done
    assert all(rows[k]["held"] == 0.0 for k in done)
    # One uninterrupted controller run over the samples it got: the hold cut nothing else out.
    expected = VelocityController(_design()).run(1.0 - y[done])
    np.testing.assert_allclose([rows[k]["output"] for k in done], expected, rtol=1e-12, atol=0)
    np.testing.assert_allclose([commands[answers[k]][1].effort[0] for k in done], expected,
                               rtol=1e-12, atol=0.0)
    # (Continuing differs from restarting: a fresh controller at the resume would not match.)
    resume = done.index(min(k for k in done if k >= 150))
    fresh = VelocityController(_design()).run(1.0 - y[done[resume:]])
    assert abs(fresh[0] - expected[resume]) > 1e-3


@pytest.mark.ros
def test_timer_mode_updates_at_its_own_rate_with_the_latest_sample(
    procs: Processes, probe: Probe
) -> None:
    import time

    rate, timeout = 200.0, 0.3
    commands = probe.record("/torque_cmd", JointState, _reliable())
    state = probe.record(STATE_TOPIC, JointState, _reliable(STATE_DEPTH))
    y = 0.1 * np.arange(40)
    encoder = _FakeEncoder(probe, y)
    _start_controller(procs, timer_rate=rate, reference__profile="step",
                      reference__amplitude=1.0, watchdog__timeout=timeout)
    probe.wait_for_endpoints(publishers={"/torque_cmd": 1, STATE_TOPIC: 1})
    encoder.connect()
    encoder.play(range(len(y)), 0.02)  # about 50 Hz
    t_end = time.monotonic()
    probe.spin_until(lambda: any(m.position[FIELDS.index("held")] for _, m in state[-5:]),
                     5.0, "the watchdog (the timer alone is no encoder)")
    samples = [(t, m) for t, m in state if not m.position[FIELDS.index("held")]]
    # About rate updates per second while samples came, several per sample, each with the
    # latest sample's feedback.
    span = samples[-1][0] - samples[0][0]
    assert 0.6 * rate <= (len(samples) - 1) / span <= 1.4 * rate, (len(samples), span)
    ks = [m.header.stamp.nanosec // PERIOD_NS for _, m in samples]
    assert ks == sorted(ks) and len(set(ks)) >= 25 and len(ks) >= 2.5 * len(set(ks))
    for (_, m), k in zip(samples, ks, strict=True):
        assert m.position[FIELDS.index("feedback")] == y[k]
    # The controller ran once per timer tick, on the error of the latest sample.
    errors = np.array([m.position[FIELDS.index("error")] for _, m in samples])
    np.testing.assert_array_equal(errors, 1.0 - y[ks])
    expected = VelocityController(_design()).run(errors)
    np.testing.assert_allclose([m.position[FIELDS.index("output")] for _, m in samples],
                               expected, rtol=1e-12, atol=0.0)
    # After the last sample the ticks reuse it until the watchdog trips, then stop.
    last_tick = max(t for t, _ in samples)
    assert last_tick - t_end < timeout + 0.25
    assert len(commands) >= len(samples)


@pytest.mark.ros
def test_invalid_parameter_requests_are_rejected_with_a_reason_and_change_nothing(
    procs: Processes, probe: Probe
) -> None:
    commands = probe.record("/torque_cmd", JointState, _reliable())
    y = 0.1 * np.cos(0.02 * np.arange(120))
    encoder = _FakeEncoder(probe, y)
    _start_controller(procs, reference__profile="step", reference__amplitude=2.0,
                      stability__model="family")
    probe.wait_for_endpoints(publishers={"/torque_cmd": 1})
    encoder.connect()
    names = ["gains.p", "gains.i", "gains.u_clamp_min", "notch.frequency", "lowpass.frequency",
             "watchdog.timeout"]
    before = probe.get_parameters(NODE, names)
    cases: list[tuple[dict[str, Any], tuple[str, ...]]] = [
        ({"gains.p": math.nan}, ("gains.p = nan", "kp", "finite")),
        ({"gains.p": -0.1}, ("gains.p = -0.1", "kp", ">= 0.0")),
        ({"gains.i": -1.0}, ("gains.i = -1.0", "ki", ">= 0.0")),
        ({"notch.frequency": 20000.0}, ("notch.frequency = 20000.0", "Nyquist")),
        ({"lowpass.frequency": math.inf}, ("lowpass.frequency = inf", "finite")),
        ({"gains.u_clamp_min": 20.0}, ("u_clamp_min < u_clamp_max",)),
        ({"gains.p": 0.8, "gains.i": 1.0}, ("unstable", "load position", "|z| = ")),
        ({"gains.p": 0.6}, ("unstable",)),
        ({"watchdog.timeout": -1.0}, ("watchdog.timeout", ">= 0")),
    ]
    for request, words in cases:
        result = probe.set_parameters(NODE, request, atomic=True)
        assert not result.successful, request
        for word in words:
            assert word in result.reason, (request, result.reason)
    assert probe.get_parameters(NODE, names) == before

    # The running controller is the original one.
    encoder.play(range(len(y)), 0.002)
    probe.spin_until(lambda: len(y) - 1 in _split(commands)[0], 10.0, "the last answer")
    answers = _split(commands)[0]
    done = sorted(answers)
    assert len(done) >= 80
    expected = VelocityController(_design()).run(2.0 - y[done])
    np.testing.assert_allclose([commands[answers[k]][1].effort[0] for k in done], expected,
                               rtol=1e-12, atol=0.0)

    # The check is the stability boundary, not a blanket refusal: just inside is accepted.
    result = probe.set_parameters(NODE, {"gains.p": 0.5, "gains.i": 1.0}, atomic=True)
    assert result.successful, result.reason
    assert probe.get_parameters(NODE, ["gains.p", "gains.i"]) == {"gains.p": 0.5, "gains.i": 1.0}
    results = probe.set_parameters(NODE, {"gains.i": 2}, atomic=False)  # an integer is accepted
    assert results[0].successful, results[0].reason
    value = probe.get_parameters(NODE, ["gains.i"])["gains.i"]
    assert type(value) is float and value == 2.0


@pytest.mark.ros
@pytest.mark.parametrize(
    ("values", "words"),
    [
        ({"gains__p": -1.0}, ("Invalid controller parameters", "kp")),
        ({"stability__model": "family", "gains__p": 0.8}, ("unstable", "|z| = ")),
        ({"stability__model": "/nonexistent/plant.npz"}, ("/nonexistent/plant.npz",)),
        ({"reference__profile": "ramp"}, ("reference.profile", "'ramp'")),
    ],
)
def test_invalid_start_up_parameters_stop_the_node(
    procs: Processes, values: dict[str, object], words: tuple[str, ...]
) -> None:
    proc = procs.start(node_command(NODE, *params(**values), params_file=CONFIG), NODE)
    assert proc.wait(timeout=90.0) == 2  # (start-up takes long on a loaded machine)
    log = procs.log(NODE)
    assert "ERROR: velocity_controller cannot start" in log
    for word in words:
        assert word in log, log

