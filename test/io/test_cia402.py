"""Tests of flexarm_ros.io.cia402: pure decisions, then the whole path on python-can's virtual bus.

The bus tests put the bridge and an emulated drive (flexarm_ros.testing.cia402_emulator, a canopen
LocalNode whose motor is PlantSimulator) on one virtual channel in this process, and step the
loop in lock-step (``cycle`` then ``wait_sample``), so every run is deterministic.

Plant of the loop tests: the rigid-coupling ROM with two flexible modes (281 and 1671 rad/s). The
full ROM's coupling mode at 2640 rad/s lies next to the Nyquist frequency of the 1 kHz loop
(3142 rad/s) and destabilises a bare PI (the paper's notch filter is there for it); the tests are
about the bridge path, not the controller design.
"""

from __future__ import annotations

import math
import time
import uuid

import can
import canopen
import numpy as np
import pytest

from flexarm_ros.errors import ConfigError
from flexarm_ros.io.cia402 import (
    CONTROLWORD,
    MAX_TORQUE,
    MODES_OF_OPERATION_DISPLAY,
    POSITION_ACTUAL_VALUE,
    STATUSWORD,
    TARGET_TORQUE,
    TARGET_VELOCITY,
    TORQUE_ACTUAL_VALUE,
    VELOCITY_ACTUAL_VALUE,
    BridgeConfig,
    CommandWatchdog,
    DriveBridge,
    DriveMode,
    DriveScaling,
    DriveState,
    GainMap,
    Limits,
    Target,
    WatchdogAction,
    WatchdogConfig,
    controlword_for,
    decode_statusword,
    limit_command,
    parse_object_address,
)
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.plant_simulator import PlantSimulator
from flexarm_ros.testing.cia402_emulator import (
    ACCELEROMETER,
    DEFAULT_EDS,
    EmulatedDrive,
    drive_transition,
    statusword_for,
)

T = 1e-3  # loop sample time [s]
S = DriveState

# --------------------------------------------------------------------------- pure decisions


@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x0000, S.NOT_READY_TO_SWITCH_ON),
        (0x0250, S.SWITCH_ON_DISABLED),  # bit 4 (voltage) is not part of the state
        (0x0231, S.READY_TO_SWITCH_ON),
        (0x0233, S.SWITCHED_ON),
        (0x0237, S.OPERATION_ENABLED),
        (0x1637, S.OPERATION_ENABLED),  # bits 9, 10, 12 ignored
        (0x0217, S.QUICK_STOP_ACTIVE),
        (0x021F, S.FAULT_REACTION_ACTIVE),
        (0x0218, S.FAULT),
        (0x0208, S.FAULT),
    ],
)
def test_decode_statusword_follows_cia402_table(statusword: int, state: DriveState) -> None:
    assert decode_statusword(statusword) is state


@pytest.mark.parametrize("state", [s for s in S if s is not S.UNKNOWN])
def test_emulator_statusword_decodes_to_its_state(state: DriveState) -> None:
    assert decode_statusword(statusword_for(state)) is state


@pytest.mark.parametrize(
    ("state", "target", "previous", "expected"),
    [
        (S.FAULT, Target.ENABLED, 0x0080, 0x0000),  # bit 7 was high: low first ...
        (S.FAULT, Target.ENABLED, 0x0000, 0x0080),  # ... then the rising edge
        (S.FAULT, Target.ENABLED, 0x000F, 0x0080),
        (S.SWITCH_ON_DISABLED, Target.ENABLED, 0x0080, 0x0006),
        (S.READY_TO_SWITCH_ON, Target.ENABLED, 0x0006, 0x0007),
        (S.SWITCHED_ON, Target.ENABLED, 0x0007, 0x000F),
        (S.OPERATION_ENABLED, Target.ENABLED, 0x000F, 0x000F),
        (S.QUICK_STOP_ACTIVE, Target.ENABLED, 0x0002, 0x0000),
        (S.OPERATION_ENABLED, Target.DISABLED, 0x000F, 0x0006),
        (S.READY_TO_SWITCH_ON, Target.DISABLED, 0x0006, 0x0000),
        (S.SWITCH_ON_DISABLED, Target.DISABLED, 0x0000, 0x0000),
        (S.OPERATION_ENABLED, Target.QUICK_STOP, 0x000F, 0x0002),
        (S.QUICK_STOP_ACTIVE, Target.QUICK_STOP, 0x0002, 0x0002),
        (S.SWITCHED_ON, Target.QUICK_STOP, 0x0007, 0x0000),
    ],
)
def test_controlword_for_each_state_and_target(
    state: DriveState, target: Target, previous: int, expected: int
) -> None:
    assert controlword_for(state, target, previous) == expected


@pytest.mark.parametrize(
    ("start", "steps"),
    [(S.FAULT, 5), (S.NOT_READY_TO_SWITCH_ON, 4), (S.SWITCH_ON_DISABLED, 3), (S.QUICK_STOP_ACTIVE, 4)],
)
def test_master_and_drive_state_machines_reach_operation_enabled(start: DriveState, steps: int) -> None:
    # From Fault with bit 7 high: 0x0000, 0x0080 (edge), 0x0006, 0x0007, 0x000F = 5 cycles.
    state, cw = start, 0x0080 if start is S.FAULT else 0x0000
    for k in range(1, 10):
        new_cw = controlword_for(state, Target.ENABLED, cw)
        state, cw = drive_transition(state, new_cw, cw), new_cw
        if state is S.OPERATION_ENABLED:
            break
    assert state is S.OPERATION_ENABLED
    assert k == steps


def test_drive_transition_disable_and_quick_stop_commands() -> None:
    assert drive_transition(S.OPERATION_ENABLED, 0x0006, 0x000F) is S.READY_TO_SWITCH_ON  # 8
    assert drive_transition(S.READY_TO_SWITCH_ON, 0x0000, 0x0006) is S.SWITCH_ON_DISABLED  # 7
    assert drive_transition(S.OPERATION_ENABLED, 0x0002, 0x000F) is S.QUICK_STOP_ACTIVE  # 11
    assert drive_transition(S.OPERATION_ENABLED, 0x0007, 0x000F) is S.SWITCHED_ON  # 5
    assert drive_transition(S.FAULT, 0x0080, 0x0080) is S.FAULT  # no edge, no reset
    assert drive_transition(S.FAULT_REACTION_ACTIVE, 0x000F, 0x000F) is S.FAULT  # 14


def test_scaling_conversions_and_quanta() -> None:
    s = DriveScaling(counts_per_rev=2**20, velocity_unit=1e-3, rated_torque=4.8, accel_unit=1e-3)
    assert s.position_quantum == pytest.approx(2 * math.pi / 2**20, rel=1e-15)
    assert s.position(2**20) == pytest.approx(2 * math.pi, rel=1e-15)
    assert s.position_raw(math.pi) == 2**19
    assert s.position_raw(-0.6 * s.position_quantum) == -1
    # INTEGER32 counter wraps like the drive's
    assert s.position_raw(2**31 * s.position_quantum) == -(2**31)
    assert s.velocity_raw(1.2346) == 1235 and s.velocity(1235) == pytest.approx(1.235, rel=1e-15)
    assert s.torque_quantum == pytest.approx(4.8e-3, rel=1e-15)
    assert s.torque_raw(14.4) == 3000 and s.torque(-3000) == pytest.approx(-14.4, rel=1e-15)
    assert s.torque_raw(1e6) == 2**15 - 1 and s.torque_raw(-1e6) == -(2**15)
    assert s.acceleration_raw(math.nan) == 0 and s.acceleration(-9807) == pytest.approx(-9.807)


@pytest.mark.parametrize(
    ("mode", "command", "velocity", "expected", "reason"),
    [
        (DriveMode.CST, 5.0, 0.0, 5.0, None),
        (DriveMode.CST, 20.0, 0.0, 14.4, "clamped"),
        (DriveMode.CST, -20.0, math.nan, -14.4, "clamped"),
        (DriveMode.CST, 5.0, 301.0, 0.0, "overspeed"),  # would accelerate further
        (DriveMode.CST, -5.0, 301.0, -5.0, None),  # brakes: allowed
        (DriveMode.CST, -5.0, -301.0, 0.0, "overspeed"),
        (DriveMode.CSV, 400.0, 0.0, 300.0, "clamped"),
        (DriveMode.CSV, -12.5, 0.0, -12.5, None),
    ],
)
def test_limit_command(mode: DriveMode, command: float, velocity: float, expected: float, reason: str | None) -> None:
    value, why = limit_command(command, mode=mode, limits=Limits(torque=14.4, velocity=300.0), velocity=velocity)
    assert value == expected
    assert why == reason


def test_command_watchdog_zero_torque_then_quick_stop() -> None:
    wd = CommandWatchdog(WatchdogConfig(command_timeout=0.05, quick_stop_delay=0.1))
    assert wd.action(100.0) is WatchdogAction.NONE  # not armed before the first command
    wd.feed(10.0)
    assert wd.action(10.049) is WatchdogAction.NONE
    assert wd.action(10.051) is WatchdogAction.ZERO_TORQUE
    assert wd.action(10.149) is WatchdogAction.ZERO_TORQUE
    assert wd.action(10.151) is WatchdogAction.QUICK_STOP
    wd.feed(10.2)
    assert wd.action(10.21) is WatchdogAction.NONE
    wd.disarm()
    assert wd.action(99.0) is WatchdogAction.NONE


@pytest.mark.parametrize(("text", "address"), [("0x2000:01", (0x2000, 1)), ("2100", (0x2100, 0)), (" 0x60FF:00 ", (0x60FF, 0))])
def test_parse_object_address(text: str, address: tuple[int, int]) -> None:
    assert parse_object_address(text) == address


@pytest.mark.parametrize("text", ["", "0x2000:", "zz", "0x12345:1", "0x2000:100", "0x0000"])
def test_parse_object_address_rejects(text: str) -> None:
    with pytest.raises(ConfigError, match="object address"):
        parse_object_address(text)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="EDS file"):
        BridgeConfig(eds_file="/nonexistent.eds")
    with pytest.raises(ConfigError, match="node id"):
        BridgeConfig(eds_file=DEFAULT_EDS, node_id=0)
    with pytest.raises(ConfigError, match="rated_torque"):
        DriveScaling(rated_torque=0.0)
    with pytest.raises(ConfigError, match="'cst' or 'csv'"):
        DriveMode.parse("csp")
    with pytest.raises(ConfigError, match="torque"):
        Limits(torque=-1.0)


# ------------------------------------------------------------------------ whole path, virtual bus

UNITS = DriveScaling(
    counts_per_rev=2**20,
    velocity_unit=2.0 * math.pi / 60.0 * 0.01,  # 0.01 rpm: coarse enough to matter
    rated_torque=4.8,
    accel_unit=1e-3,
)


@pytest.fixture(scope="module")
def plant():  # noqa: ANN201 - a Plant
    params = load_arm_parameters(str(DEFAULT_EDS.parent / "arm.yaml"))
    family = build_family(
        params.replace(coupling_stiffness=math.inf),
        (0.19,),
        n_modes=2,
        damping=0.015,
        actuator=ActuatorModel(bandwidth=2.0 * math.pi * 800.0, damping=0.7),
    )
    return family.at(0.19).plant


class Rig:
    """Bridge + emulated drive on one virtual channel."""

    def __init__(self, plant, *, mode: DriveMode = DriveMode.CST, gains=None, watchdog=None, accel=True) -> None:  # noqa: ANN001
        self.channel = f"cia402-{uuid.uuid4().hex}"
        self.drive_net = canopen.Network().connect(interface="virtual", channel=self.channel)
        self.sim = PlantSimulator(plant, T)
        self.drive = EmulatedDrive(self.sim, self.drive_net, units=UNITS)
        self.monitor = can.Bus(interface="virtual", channel=self.channel)
        self.bridge_net = canopen.Network().connect(interface="virtual", channel=self.channel)
        self.faults: list = []
        self.config = BridgeConfig(
            eds_file=DEFAULT_EDS,
            mode=mode,
            sample_rate=1.0 / T,
            scaling=DriveScaling(UNITS.counts_per_rev, UNITS.velocity_unit, 1.0, UNITS.accel_unit),
            read_rated_torque=True,  # 0x6076 = 4800 mN m from the drive
            accel_object=(ACCELEROMETER, 0) if accel else None,
            watchdog=watchdog or WatchdogConfig(command_timeout=10.0, quick_stop_delay=10.0, feedback_timeout=10.0),
            gains=gains,
            gain_map=GainMap(p_scale=1e4, i_scale=1e3),
        )
        self.bridge = DriveBridge(self.config, network=self.bridge_net, on_fault=self.faults.append)
        self.bridge.open()

    def step(self):  # noqa: ANN201
        k = self.bridge.cycle()
        sample = self.bridge.wait_sample(k, 1.0)
        assert sample is not None and sample.cycle == k
        return sample

    def enable(self) -> int:
        self.bridge.request_enable()
        for n in range(1, 20):
            if self.step().state is S.OPERATION_ENABLED:
                return n
        raise AssertionError("drive not enabled")

    def frames(self, cob_id: int) -> list[can.Message]:
        out = []
        while (msg := self.monitor.recv(0.0)) is not None:
            if msg.arbitration_id == cob_id:
                out.append(msg)
        return out

    def close(self) -> None:
        self.bridge.close()
        self.monitor.shutdown()
        self.drive_net.disconnect()
        self.bridge_net.disconnect()


@pytest.fixture
def rig(plant):  # noqa: ANN001, ANN201
    r = Rig(plant)
    yield r
    r.close()


def test_open_configures_mode_pdos_and_limits(rig: Rig) -> None:
    d = rig.drive
    assert rig.bridge.scaling.rated_torque == pytest.approx(4.8, rel=1e-15)
    assert int(d.get(MAX_TORQUE)) == 3000  # 14.4 N m / 4.8 mN m
    assert int(d.get(0x1006)) == 1000  # SYNC period [us]
    assert int(d.get(MODES_OF_OPERATION_DISPLAY)) == 10  # CST
    rig.step()  # the NMT start is asynchronous; it precedes the first SYNC on the bus
    assert d.node.nmt.state == "OPERATIONAL"

    def mapping(index: int) -> list[int]:
        return [int(d.get(index, s)) >> 16 for s in range(1, int(d.get(index, 0)) + 1)]

    assert mapping(0x1A00) == [STATUSWORD, POSITION_ACTUAL_VALUE, TORQUE_ACTUAL_VALUE]
    assert mapping(0x1A01) == [VELOCITY_ACTUAL_VALUE, ACCELEROMETER]
    assert mapping(0x1600) == [CONTROLWORD, TARGET_TORQUE]
    assert int(d.get(0x1401, 1)) & (1 << 31)  # RPDO2 disabled
    assert [int(d.get(i, 2)) for i in (0x1400, 0x1800, 0x1801)] == [1, 1, 1]  # on every SYNC


def test_enable_reaches_operation_enabled_and_disable_goes_back(rig: Rig) -> None:
    # NOT READY → SOD (automatic at the first SYNC), then 0x06, 0x07, 0x0F: the fourth sample.
    assert rig.enable() == 4
    assert rig.drive.state is S.OPERATION_ENABLED
    rig.bridge.request_disable()
    states = [rig.step().state for _ in range(3)]
    assert states[:2] == [S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED]
    cws = [r.controlword for r in list(rig.drive.history)[-3:]]
    assert cws[:2] == [0x0006, 0x0000]
    assert rig.bridge.close() is S.SWITCH_ON_DISABLED
    deadline = time.monotonic() + 1.0
    while rig.drive.node.nmt.state != "PRE-OPERATIONAL" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rig.drive.node.nmt.state == "PRE-OPERATIONAL"


def test_scaling_through_the_path(rig: Rig) -> None:
    rig.enable()
    for _ in range(200):
        rig.bridge.command(0.31)
        sample = rig.step()
    # The sample of the last SYNC is the simulator's state after all torques applied before it:
    # replay them through a fresh simulator (an independent run) and compare in drive quanta.
    replay = PlantSimulator(rig.sim.plant, T)
    applied = [r.torque for r in rig.drive.history]
    for u in applied[:-1]:
        replay.apply(u)
        replay.advance()
    m = replay.measure()
    assert sample.position == pytest.approx(m.position, abs=UNITS.position_quantum / 2 + 1e-12)
    assert sample.velocity == pytest.approx(m.velocity, abs=UNITS.velocity_unit / 2 + 1e-12)
    assert sample.effort == pytest.approx(m.effort, abs=UNITS.torque_quantum / 2 + 1e-12)
    assert sample.acceleration == pytest.approx(m.acceleration, abs=UNITS.accel_unit / 2 + 1e-12)
    # the commanded 0.31 N m is 64.58 per mille: sent as 65, i.e. 0.312 N m applied
    assert applied[-1] == pytest.approx(0.312, rel=1e-12)
    assert m.effort == pytest.approx(0.312, rel=1e-12)
    assert abs(m.position) > 100 * UNITS.position_quantum  # the motor moved


def _pi_loop(plant, reference, kp, ki, *, delay, meas_noise=None, torque_noise=None):  # noqa: ANN001, ANN202
    """The reference experiment on PlantSimulator: PI on the velocity, command delayed ``delay``."""
    n = len(reference)
    nm = np.zeros(n) if meas_noise is None else meas_noise
    nt = np.zeros(n) if torque_noise is None else torque_noise
    sim = PlantSimulator(plant, T)
    integral, pending, v_out, u_out = 0.0, [0.0] * delay, np.zeros(n), np.zeros(n)
    for k in range(n):
        v = sim.measure().velocity
        v_out[k] = v
        e = reference[k] - (v + nm[k])
        integral += ki * T * e
        u = kp * e + integral
        u_out[k] = u
        pending.append(u)
        sim.apply(pending.pop(0) + nt[k])
        sim.advance()
    return v_out, u_out


def test_cst_velocity_step_matches_plant_simulator_within_quantisation(rig: Rig, plant) -> None:  # noqa: ANN001
    """A PI velocity loop closed through the bridge equals the PlantSimulator experiment.

    The loop runs in this process on the bridge's samples (the velocity_controller node does not
    exist yet). The drive applies the command computed from the sample of SYNC k from SYNC k+1 on,
    so the reference has a one-sample command delay. Differences come from the drive units only:
    the velocity reading is rounded (|n_v| ≤ q_v/2) and the torque target too (|n_τ| ≤ q_τ/2).
    The loop being linear, the reported velocity differs from the reference by at most

        B = q_v/2 (1 + Σ|h_v|) + q_τ/2 Σ|h_τ|

    with h_v, h_τ the loop's responses (velocity) to a unit pulse added to the measurement and
    to the applied torque, summed over the experiment's horizon (exact for zero initial state).
    """
    kp, ki, n = 1.0, 10.0, 400
    reference = np.r_[np.zeros(20), 2.0 * np.ones(n - 20)]
    rig.enable()
    sample = rig.step()
    v_bridge, integral = np.zeros(n), 0.0
    for k in range(n):
        v_bridge[k] = sample.velocity
        e = reference[k] - sample.velocity
        integral += ki * T * e
        assert rig.bridge.command(kp * e + integral) is None
        sample = rig.step()
    assert rig.bridge.missed_samples == 0
    assert all(r.fresh for r in list(rig.drive.history)[-n:])  # every SYNC had its command

    v_ref, u_ref = _pi_loop(plant, reference, kp, ki, delay=1)
    pulse = np.zeros(n)
    pulse[0] = 1.0
    h_v, _ = _pi_loop(plant, np.zeros(n), kp, ki, delay=1, meas_noise=pulse)
    h_t, _ = _pi_loop(plant, np.zeros(n), kp, ki, delay=1, torque_noise=pulse)
    bound = UNITS.velocity_unit / 2 * (1 + np.abs(h_v).sum()) + UNITS.torque_quantum / 2 * np.abs(h_t).sum()
    error = np.abs(v_bridge - v_ref).max()
    assert np.abs(u_ref).max() < 14.4  # linear: no clamp active
    assert v_ref[-1] == pytest.approx(2.0, abs=0.05)  # the step was followed
    assert error <= bound
    assert error > 0.02 * bound  # the units really quantise (the test can see a wrong scaling)
    # without the one-sample delay the difference is far larger than the quantisation bound
    v_nodelay, _ = _pi_loop(plant, reference, kp, ki, delay=0)
    assert np.abs(v_bridge - v_nodelay).max() > 3 * bound


def test_csv_gains_written_and_drive_loop_matches_reference(plant) -> None:  # noqa: ANN001
    rig = Rig(plant, mode=DriveMode.CSV, gains=(0.5, 5.0))
    try:
        d = rig.drive
        assert (int(d.get(0x2000, 1)), int(d.get(0x2000, 2))) == (5000, 5000)
        assert rig.bridge.gains == pytest.approx((0.5, 5.0), rel=1e-12)
        assert [int(d.get(0x1600, s)) >> 16 for s in (1, 2)] == [CONTROLWORD, TARGET_VELOCITY]
        assert int(d.get(MODES_OF_OPERATION_DISPLAY)) == 9
        # the tuner's change: both gains at once
        assert rig.bridge.set_gains(1.0, 10.0) == pytest.approx((1.0, 10.0), rel=1e-12)
        assert (int(d.get(0x2000, 1)), int(d.get(0x2000, 2))) == (10000, 10000)
        rig.enable()
        n, r = 300, 1.5
        v = np.zeros(n)
        for k in range(n):
            rig.bridge.command(r)
            v[k] = rig.step().velocity
        # reference: the drive's PI (documented law) on PlantSimulator, target in drive units,
        # no transport delay inside the drive; the target sent with SYNC k acts from SYNC k on.
        r_q = round(r / UNITS.velocity_unit) * UNITS.velocity_unit
        sim, integral, v_ref = PlantSimulator(plant, T), 0.0, np.zeros(n)
        for k in range(n):
            m = sim.measure()
            v_ref[k] = m.velocity
            e = r_q - m.velocity
            sim.apply(1.0 * e + integral)
            integral += 10.0 * T * e
            sim.advance()
        np.testing.assert_allclose(v, v_ref, atol=UNITS.velocity_unit / 2 + 1e-9)
        assert v[-1] == pytest.approx(r, abs=0.1)  # the drive loop follows (still settling)
    finally:
        rig.close()


def test_injected_fault_stops_torque_and_is_reported(rig: Rig) -> None:
    rig.enable()
    for _ in range(20):
        rig.bridge.command(1.0)
        rig.step()
    assert rig.drive.applied_torque == pytest.approx(1.0, abs=UNITS.torque_quantum)
    rig.drive.inject_fault(0x2310, 0x03)
    rig.frames(0x201)
    states = []
    for _ in range(10):
        rig.bridge.command(1.0)  # the controller keeps asking: must not reach the motor
        states.append(rig.step().state)
    assert states[0] is S.FAULT_REACTION_ACTIVE and states[-1] is S.FAULT  # no automatic reset
    history = list(rig.drive.history)[-10:]
    assert all(h.torque == 0.0 for h in history)
    # the bridge sent zero torque from the cycle after it saw the fault
    rpdos = rig.frames(0x201)
    assert [int.from_bytes(f.data[2:4], "little", signed=True) for f in rpdos[1:]] == [0] * 9
    sources = [(f.source, f.code) for f in rig.faults]
    assert ("emcy", 0x2310) in sources and ("drive", 0x2310) in sources
    assert rig.bridge.state is S.FAULT
    # a new enable request resets the fault (0x0080 edge after the 0x0000 held in Fault,
    # then 0x06, 0x07, 0x0F)
    assert rig.enable() == 4
    assert ("emcy", 0x0000) in [(f.source, f.code) for f in rig.faults]  # EMCY error reset


def test_command_watchdog_zeroes_torque_then_quick_stops(plant) -> None:  # noqa: ANN001
    rig = Rig(plant, watchdog=WatchdogConfig(command_timeout=0.3, quick_stop_delay=0.5, feedback_timeout=1.0))
    try:
        rig.enable()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.02:
            rig.bridge.command(0.5)
            rig.step()
        last_command = time.monotonic()
        records = []
        while time.monotonic() - last_command < 1.2:
            before = time.monotonic() - last_command
            sample = rig.step()  # the bridge decides between ``before`` and ``after``
            after = time.monotonic() - last_command
            records.append((before, after, sample.state, rig.bridge._command_sent, rig.bridge._last_cw))
            time.sleep(0.002)
        # timeout 0.3 s: the held 0.5 N m is sent before, zero after; quick stop after 0.8 s
        # (wall-clock windows wide enough for a loaded 2-core machine)
        assert all(sent == 0.5 for _, after, _, sent, _ in records if after < 0.3)
        assert all(sent == 0.0 for before, _, _, sent, _ in records if before > 0.3)
        assert any(cw == 0x0002 for before, _, _, _, cw in records if before > 0.8)
        assert all(cw != 0x0002 for _, after, _, _, cw in records if after < 0.8)
        assert sum(1 for _, after, _, _, _ in records if after < 0.3) >= 3  # the test saw each phase
        assert sum(1 for before, after, *_ in records if 0.03 < before and after < 0.8) >= 3
        assert S.QUICK_STOP_ACTIVE in [r[2] for r in records]
        # the drive brakes (quick stop option 2) and ends in Switch On Disabled by itself
        for _ in range(2000):
            if rig.step().state is S.SWITCH_ON_DISABLED:
                break
        assert rig.bridge.state is S.SWITCH_ON_DISABLED
        assert abs(rig.bridge.last_sample.velocity) < 0.06
        assert rig.bridge.tripped == "watchdog"
        assert [f.source for f in rig.faults] == ["watchdog"]
        # stays down (no re-enable without a request) even if commands come back
        for _ in range(5):
            rig.bridge.command(0.5)
            assert rig.step().state is S.SWITCH_ON_DISABLED
    finally:
        rig.close()


def test_lost_drive_triggers_feedback_watchdog(plant) -> None:  # noqa: ANN001
    rig = Rig(plant, watchdog=WatchdogConfig(command_timeout=1.0, quick_stop_delay=1.0, feedback_timeout=0.02))
    try:
        rig.enable()
        for _ in range(10):
            rig.bridge.command(0.5)
            rig.step()
        rig.drive.silence()
        rig.frames(0x201)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.1:
            rig.bridge.command(0.5)
            rig.bridge.cycle()
            time.sleep(0.002)
        assert rig.bridge.tripped == "feedback"
        assert [f.source for f in rig.faults] == ["feedback"]
        assert rig.bridge.missed_samples >= 10
        last = rig.frames(0x201)[-1]  # what is still sent to the (maybe deaf) drive
        assert int.from_bytes(last.data[0:2], "little") == 0x0002  # quick stop
        assert int.from_bytes(last.data[2:4], "little", signed=True) == 0
    finally:
        rig.close()


def test_real_time_thread_cycles_at_the_sample_rate(plant) -> None:  # noqa: ANN001
    rig = Rig(plant)
    try:
        rig.bridge.record_timing = True
        rig.bridge.request_enable()
        rig.bridge.start()
        time.sleep(0.5)
        rig.bridge.stop()
        intervals = np.array(rig.bridge.sync_intervals)
        assert rig.bridge.state is S.OPERATION_ENABLED
        assert np.median(intervals) == pytest.approx(T, rel=0.3)
        assert rig.bridge.samples_received >= 0.5 * len(intervals)
    finally:
        rig.close()


def test_bridge_refuses_a_missing_drive() -> None:
    channel = f"cia402-{uuid.uuid4().hex}"
    net = canopen.Network().connect(interface="virtual", channel=channel)
    try:
        bridge = DriveBridge(BridgeConfig(eds_file=DEFAULT_EDS, boot_timeout=0.2), network=net)
        with pytest.raises(Exception, match="No boot-up message from node 1"):
            bridge.open()
    finally:
        net.disconnect()
