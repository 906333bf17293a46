"""Test support: an emulated CiA 402 servo drive whose motor is the ROM simulator.

Never used by the nodes. A :class:`canopen.LocalNode` with the object dictionary of
``config/cia402_drive.eds`` answers SDO and NMT like a real drive; :class:`EmulatedDrive` adds
what ``canopen`` leaves to the application: the CiA 402 state machine, the synchronous PDOs and
the motor, a :class:`flexarm_ros.sim.PlantSimulator` stepped one sample per SYNC.

Per SYNC (NMT operational only), CiA 402 synchronous semantics:

1. take over the RPDOs received since the previous SYNC (controlword, target torque/velocity);
2. advance the state machine by the controlword (one transition; fault reset on the rising edge
   of bit 7; quick stop with option code 2: brake, then Switch On Disabled);
3. measure the simulator's sample ``y[k]`` and send the TPDOs with it in drive units;
4. apply the drive's torque over the coming sample and advance the simulator:
   CST (mode 10, Operation Enabled): target torque, clamped to 0x6072;
   CSV (mode 9, Operation Enabled): the drive's PI velocity loop (gains 0x2000:01/02);
   Quick Stop Active: braking torque ``-kp v`` (clamped); otherwise zero.

The drive's units are given by a :class:`flexarm_ros.io.cia402.DriveScaling`. The velocity loop
per sample, with ``kp = raw01 · 1e-4`` N m s/rad and ``ki = raw02 · 1e-3`` N m/rad::

    e = r − v[k];  u = clamp(kp e + i, ±τmax);  i += ki T e  unless u is clamped and e pushes on

Run as a process (a drive on a shared bus, e.g. ``udp_multicast`` for tests across processes)::

    python -m flexarm_ros.testing.cia402_emulator --interface udp_multicast \
        --channel 239.74.163.2 --port 43200 --plant-file plant.npz

It prints ``READY`` and then obeys lines on standard input: ``fault 0x2310`` (inject a drive
fault), ``silence`` / ``resume`` (stop / restart answering, a lost drive), ``status`` (one JSON
line), ``quit``.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import canopen

from flexarm_ros.io.cia402 import (
    CONTROLWORD,
    CW_FAULT_RESET,
    ERROR_CODE,
    ERROR_REGISTER,
    MAX_TORQUE,
    MODES_OF_OPERATION,
    MODES_OF_OPERATION_DISPLAY,
    POSITION_ACTUAL_VALUE,
    RATED_TORQUE,
    STATUSWORD,
    TARGET_TORQUE,
    TARGET_VELOCITY,
    TORQUE_ACTUAL_VALUE,
    VELOCITY_ACTUAL_VALUE,
    DriveMode,
    DriveScaling,
    DriveState,
)
from flexarm_ros.sim.plant_simulator import PlantSimulator

__all__ = [
    "ACCELEROMETER",
    "DEFAULT_EDS",
    "GAIN_I_UNIT",
    "GAIN_P_UNIT",
    "VELOCITY_GAINS",
    "EmulatedDrive",
    "SyncRecord",
    "drive_transition",
    "main",
    "statusword_for",
]

logger = logging.getLogger(__name__)



def _default_eds() -> Path:
    from flexarm_ros.cli.paths import default_config_path
    from flexarm_ros.errors import ConfigError

    try:
        return default_config_path("cia402_drive.eds")
    except ConfigError:
        return Path(__file__).resolve().parents[2] / "config" / "cia402_drive.eds"


#: The shipped EDS of the emulated drive (``config/cia402_drive.eds``).
DEFAULT_EDS = _default_eds()
#: Manufacturer-specific record of the velocity-loop gains (sub 1: P, sub 2: I).
VELOCITY_GAINS = 0x2000
#: Manufacturer-specific accelerometer object (INTEGER32, accelerometer units).
ACCELEROMETER = 0x2100
#: Units of the gain objects: kp [N m s/rad] per unit of 0x2000:01, ki [N m/rad] per unit of :02.
GAIN_P_UNIT = 1e-4
GAIN_I_UNIT = 1e-3

_STATE_BITS = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}
_REMOTE = 0x0200
_VOLTAGE_ENABLED = 0x0010
_FOLLOWING = 0x1000


def statusword_for(state: DriveState) -> int:
    """Statusword of a drive in ``state``: state bits, voltage enabled when powered, remote."""
    word = _STATE_BITS[state] | _REMOTE
    if state in (DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE):
        word |= _VOLTAGE_ENABLED
    return word


def drive_transition(state: DriveState, controlword: int, previous: int) -> DriveState:
    """The drive-side CiA 402 state machine: the state after one controlword.

    Device control commands (CiA 402, bits 7, 3, 2, 1, 0): shutdown ``0xxx x110``, switch on
    ``0xxx 0111``, enable operation ``0xxx 1111``, disable voltage ``0xxx xx0x``, quick stop
    ``0xxx x01x``, disable operation ``0xxx 0111``, fault reset = rising edge of bit 7.
    Fault Reaction Active → Fault and Not Ready → Switch On Disabled happen by themselves.
    """
    cw = controlword
    voltage = bool(cw & 0x2)
    quick_stop = voltage and not (cw & 0x4)  # bit 2 is active low
    shutdown = cw & 0x87 == 0x06
    switch_on = cw & 0x8F == 0x07
    enable = cw & 0x8F == 0x0F
    S = DriveState
    if state is S.NOT_READY_TO_SWITCH_ON:
        return S.SWITCH_ON_DISABLED  # transition 1
    if state is S.FAULT_REACTION_ACTIVE:
        return S.FAULT  # transition 14
    if state is S.FAULT:
        return S.SWITCH_ON_DISABLED if cw & CW_FAULT_RESET and not previous & CW_FAULT_RESET else S.FAULT
    if state is S.SWITCH_ON_DISABLED:
        return S.READY_TO_SWITCH_ON if shutdown else state  # 2
    if not voltage:
        return S.SWITCH_ON_DISABLED  # 7, 9, 10, 12
    if state is S.READY_TO_SWITCH_ON:
        if quick_stop:
            return S.SWITCH_ON_DISABLED  # 7
        return S.SWITCHED_ON if (switch_on or enable) else state  # 3
    if state is S.SWITCHED_ON:
        if quick_stop:
            return S.SWITCH_ON_DISABLED  # 10
        if shutdown:
            return S.READY_TO_SWITCH_ON  # 6
        return S.OPERATION_ENABLED if enable else state  # 4
    if state is S.OPERATION_ENABLED:
        if quick_stop:
            return S.QUICK_STOP_ACTIVE  # 11
        if shutdown:
            return S.READY_TO_SWITCH_ON  # 8
        return S.SWITCHED_ON if switch_on else state  # 5
    return state  # Quick Stop Active ends by itself (option code 2) or with disable voltage


@dataclass(frozen=True)
class SyncRecord:
    """What the drive did at one SYNC (for tests)."""

    sync: int  # SYNCs processed before this one
    state: DriveState  # state after the controlword of this SYNC
    controlword: int
    target: int  # latched raw target (torque per mille in CST, velocity units in CSV)
    torque: float  # torque applied over the coming sample [N m]
    fresh: bool  # an RPDO arrived since the previous SYNC


class EmulatedDrive:
    """A CiA 402 servo drive on a canopen network, with a :class:`PlantSimulator` as motor.

    Parameters
    ----------
    simulator : PlantSimulator
        The motor and arm; stepped once per SYNC (its sample time should be the SYNC period).
    network : canopen.Network
        A connected network (the emulator adds its node to it).
    node_id : int
        CANopen node id.
    eds_file : str or Path, optional
        Object dictionary (default :data:`DEFAULT_EDS`).
    units : DriveScaling
        The drive's units (encoder counts per rev, velocity unit, rated torque — also written to
        0x6076 — and accelerometer unit).
    quick_stop_velocity : float
        Quick stop ends (→ Switch On Disabled) below this speed [rad/s] or after
        ``quick_stop_time`` seconds of simulated time.
    quick_stop_time : float
        See ``quick_stop_velocity`` [s].
    history : int
        Number of :class:`SyncRecord` kept in :attr:`history`.
    """

    def __init__(
        self,
        simulator: PlantSimulator,
        network: canopen.Network,
        *,
        node_id: int = 1,
        eds_file: str | Path = DEFAULT_EDS,
        units: DriveScaling | None = None,
        quick_stop_velocity: float = 0.05,
        quick_stop_time: float = 2.0,
        history: int = 200_000,
    ) -> None:
        self.sim = simulator
        self.units = units or DriveScaling()
        self.network = network
        self.node = canopen.LocalNode(node_id, str(eds_file))
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0, self._on_nmt)
        network.subscribe(0x80, self._on_sync)
        self._lock = threading.RLock()
        self.quick_stop_velocity = float(quick_stop_velocity)
        self.quick_stop_time = float(quick_stop_time)
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.active = True
        self.syncs = 0
        self.history: collections.deque[SyncRecord] = collections.deque(maxlen=history)
        self._pdo_dirty = True
        self._received: dict[int, int] = {}  # RPDO map → receptions
        self._latched: dict[int, int] = {}
        self._previous_cw = 0
        self._integral = 0.0
        self._quick_stop_steps = 0
        self._pending_fault: tuple[int, int] | None = None
        self.applied_torque = 0.0
        self._set(RATED_TORQUE, 0, round(self.units.rated_torque * 1000.0))

    # ------------------------------------------------------------- OD access
    def _od(self, index: int, subindex: int = 0) -> Any:
        return self.node._find_object(index, subindex)

    def get(self, index: int, subindex: int = 0) -> Any:
        """Current value of an object (decoded)."""
        return self._od(index, subindex).decode_raw(self.node.get_data(index, subindex))

    def _set(self, index: int, subindex: int, value: Any) -> None:
        self.node.data_store.setdefault(index, {})[subindex] = self._od(index, subindex).encode_raw(value)

    def _on_read(self, index: int, subindex: int, od: Any) -> Any:
        if index == STATUSWORD:
            return statusword_for(self.state)
        if index == MODES_OF_OPERATION_DISPLAY:
            return self.get(MODES_OF_OPERATION)
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if 0x1400 <= index <= 0x1BFF:
            self._pdo_dirty = True

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        # canopen's NmtSlave only records a reset; a real node then boots (boot-up message,
        # pre-operational) and, on reset communication, restores its PDO configuration.
        if self.active and self.node.nmt.state == "INITIALISING":
            if data[0] == 130:
                for index in list(self.node.data_store):
                    if 0x1400 <= index <= 0x1BFF:
                        del self.node.data_store[index]
                self._pdo_dirty = True
            self.node.nmt.send_command(130)  # boot-up message
            self.node.nmt.send_command(128)  # → pre-operational

    def _reload_pdos(self) -> None:
        self.node.rpdo.read()
        self.node.tpdo.read()
        for pdo_map in self.node.tpdo.map.values():
            # a bus that echoes (udp_multicast) must not feed the drive its own TPDOs
            if pdo_map.enabled and pdo_map.on_message in self.network.subscribers.get(pdo_map.cob_id, []):
                self.network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
        for pdo_map in self.node.rpdo.map.values():
            if self._on_rpdo not in pdo_map.callbacks:
                pdo_map.add_callback(self._on_rpdo)
        self._received.clear()
        self._pdo_dirty = False

    def _on_rpdo(self, pdo_map: Any) -> None:
        self._received[id(pdo_map)] = self._received.get(id(pdo_map), 0) + 1

    # -------------------------------------------------------------- controls
    def inject_fault(self, code: int = 0x2310, register: int = 0x03) -> None:
        """Raise a drive fault at the next SYNC (Fault Reaction Active → Fault, EMCY sent)."""
        with self._lock:
            self._pending_fault = (int(code), int(register))

    def silence(self) -> None:
        """Stop answering anything (a drive that dropped off the bus)."""
        self.active = False

    def resume(self) -> None:
        """Answer again after :meth:`silence`."""
        self.active = True

    @property
    def mode(self) -> DriveMode | None:
        """The mode of operation (0x6060), None for modes the emulator does not run."""
        try:
            return DriveMode(int(self.get(MODES_OF_OPERATION)))
        except ValueError:
            return None

    def status(self) -> dict[str, Any]:
        """JSON-ready state and counters."""
        fresh = sum(1 for r in self.history if r.fresh)
        return {
            "state": self.state.value,
            "nmt": self.node.nmt.state,
            "syncs": self.syncs,
            "fresh_rpdos": fresh,
            "applied_torque": self.applied_torque,
            "error_code": f"0x{int(self.get(ERROR_CODE)):04X}",
            "step": self.sim.step_index,
        }

    # ------------------------------------------------------------------ SYNC
    def _latch_rpdos(self) -> bool:
        """Copy the RPDOs received so far into the OD; True if one arrived since the last SYNC."""
        fresh = False
        for pdo_map in self.node.rpdo.map.values():
            count = self._received.get(id(pdo_map), 0)
            if not pdo_map.enabled or count == 0:
                continue
            if count != self._latched.get(id(pdo_map)):
                self._latched[id(pdo_map)] = count
                fresh = True
            for var in pdo_map:
                self.node.data_store.setdefault(var.index, {})[var.subindex] = bytes(var.get_data())
        return fresh

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        if not self.active or self.node.nmt.state != "OPERATIONAL":
            return
        with self._lock:
            if self._pdo_dirty:
                self._reload_pdos()
            fresh = self._latch_rpdos()
            cw = int(self.get(CONTROLWORD))
            self._advance_state(cw)
            measurement = self.sim.measure()
            torque, target = self._drive_torque(measurement.velocity)
            u = self.units
            self._set(POSITION_ACTUAL_VALUE, 0, u.position_raw(measurement.position))
            self._set(VELOCITY_ACTUAL_VALUE, 0, u.velocity_raw(measurement.velocity))
            self._set(TORQUE_ACTUAL_VALUE, 0, u.torque_raw(measurement.effort))
            self._set(ACCELEROMETER, 0, u.acceleration_raw(measurement.acceleration))
            self._set(STATUSWORD, 0, statusword_for(self.state))
            self._set(MODES_OF_OPERATION_DISPLAY, 0, int(self.get(MODES_OF_OPERATION)))
            tpdos = [m for m in self.node.tpdo.map.values() if m.enabled]
            for pdo_map in tpdos:
                for var in pdo_map:
                    var.set_data(self.node.get_data(var.index, var.subindex))
            # book-keeping first, so that whoever reacts to the TPDOs sees a consistent drive
            self.sim.apply(torque)
            self.sim.advance()
            self.applied_torque = torque
            self.history.append(SyncRecord(self.syncs, self.state, cw, target, torque, fresh))
            self.syncs += 1
            for pdo_map in tpdos:
                pdo_map.transmit()

    def _advance_state(self, cw: int) -> None:
        previous_state = self.state
        if self._pending_fault is not None and not self.state.faulted:
            code, register = self._pending_fault
            self._pending_fault = None
            self.state = DriveState.FAULT_REACTION_ACTIVE
            self._set(ERROR_CODE, 0, code)
            self._set(ERROR_REGISTER, 0, register)
            self.node.emcy.send(code, register)
        else:
            self.state = drive_transition(self.state, cw, self._previous_cw)
        if previous_state is DriveState.FAULT and self.state is DriveState.SWITCH_ON_DISABLED:
            self._set(ERROR_CODE, 0, 0)
            self._set(ERROR_REGISTER, 0, 0)
            self.node.emcy.reset()
        if self.state is DriveState.OPERATION_ENABLED and previous_state is not DriveState.OPERATION_ENABLED:
            self._integral = 0.0
        if self.state is DriveState.QUICK_STOP_ACTIVE:
            self._quick_stop_steps += 1
        else:
            self._quick_stop_steps = 0
        self._previous_cw = cw

    def _torque_limit(self) -> float:
        return int(self.get(MAX_TORQUE)) * self.units.torque_quantum

    def _gains(self) -> tuple[float, float]:
        return (
            int(self.get(VELOCITY_GAINS, 1)) * GAIN_P_UNIT,
            int(self.get(VELOCITY_GAINS, 2)) * GAIN_I_UNIT,
        )

    def _drive_torque(self, velocity: float) -> tuple[float, int]:
        """Torque for the coming sample [N m] and the latched raw target."""
        limit = self._torque_limit()
        mode = self.mode
        if mode is DriveMode.CSV:
            target = int(self.get(TARGET_VELOCITY))
        else:
            target = int(self.get(TARGET_TORQUE))
        if self.state is DriveState.QUICK_STOP_ACTIVE:
            kp = self._gains()[0] or 1.0
            if abs(velocity) < self.quick_stop_velocity or (
                self._quick_stop_steps * self.sim.sample_time > self.quick_stop_time
            ):
                self.state = DriveState.SWITCH_ON_DISABLED
                return 0.0, target
            return min(max(-kp * velocity, -limit), limit), target
        if self.state is not DriveState.OPERATION_ENABLED:
            return 0.0, target
        if mode is DriveMode.CST:
            return min(max(self.units.torque(target), -limit), limit), target
        if mode is DriveMode.CSV:
            kp, ki = self._gains()
            error = self.units.velocity(target) - velocity
            unclamped = kp * error + self._integral
            torque = min(max(unclamped, -limit), limit)
            if torque == unclamped or (unclamped - torque) * error < 0.0:
                self._integral += ki * self.sim.sample_time * error
            return torque, target
        return 0.0, target


def _build_simulator(args: argparse.Namespace) -> PlantSimulator:
    from flexarm_ros.model.plant import load_plant
    from flexarm_ros.sim.plant_simulator import Realism

    sample_time = 1.0 / args.sample_rate
    # Sensor noise of the emulated drive (before its quantisation to drive units); the drive's
    # encoder resolution is its position unit, so the simulator's own encoder model stays off.
    realism = Realism(velocity_noise_std=args.velocity_noise_std,
                      accel_noise_std=args.accel_noise_std, seed=args.seed)
    if args.plant_file:
        return PlantSimulator(load_plant(args.plant_file), sample_time, realism=realism)
    from flexarm_ros.cli.paths import default_config_path
    from flexarm_ros.model.arm import load_arm_parameters
    from flexarm_ros.model.family import build_family
    from flexarm_ros.model.rom import ActuatorModel

    params = load_arm_parameters(args.arm_file or str(default_config_path("arm.yaml")))
    family = build_family(
        params,
        (0.18, 0.185, 0.19, 0.195, 0.2),
        n_modes=11,
        damping=0.015,
        actuator=ActuatorModel(bandwidth=2.0 * math.pi * 800.0, damping=0.7),
    )
    return PlantSimulator(family, sample_time, load_position=args.load_position, realism=realism)


def main(argv: list[str] | None = None) -> int:
    """Run an emulated drive on a python-can bus until ``quit`` or end of input."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--interface", default="udp_multicast")
    parser.add_argument("--channel", default="239.74.163.2")
    parser.add_argument("--port", type=int, default=0, help="udp_multicast port (0 = default)")
    parser.add_argument("--node-id", type=int, default=1)
    parser.add_argument("--eds", default=str(DEFAULT_EDS))
    parser.add_argument("--sample-rate", type=float, default=1000.0, help="[Hz]")
    parser.add_argument("--plant-file", default="", help="NPZ plant instead of the ROM family")
    parser.add_argument("--arm-file", default="")
    parser.add_argument("--load-position", type=float, default=0.19, help="[m]")
    parser.add_argument("--counts-per-rev", type=float, default=DriveScaling.counts_per_rev)
    parser.add_argument("--velocity-unit", type=float, default=DriveScaling.velocity_unit, help="[rad/s]")
    parser.add_argument("--rated-torque", type=float, default=DriveScaling.rated_torque, help="[N m]")
    parser.add_argument("--accel-unit", type=float, default=DriveScaling.accel_unit, help="[m/s^2]")
    parser.add_argument("--velocity-noise-std", type=float, default=0.0, help="[rad/s]")
    parser.add_argument("--accel-noise-std", type=float, default=0.0, help="[m/s^2]")
    parser.add_argument("--seed", type=int, default=0, help="noise seed")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    units = DriveScaling(args.counts_per_rev, args.velocity_unit, args.rated_torque, args.accel_unit)
    network = canopen.Network()
    options: dict[str, Any] = {"port": args.port} if args.port else {}
    network.connect(interface=args.interface, channel=args.channel, **options)
    drive = EmulatedDrive(_build_simulator(args), network, node_id=args.node_id, eds_file=args.eds, units=units)
    print("READY", flush=True)
    try:
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            if words[0] == "fault":
                drive.inject_fault(int(words[1], 0) if len(words) > 1 else 0x2310)
            elif words[0] == "silence":
                drive.silence()
            elif words[0] == "resume":
                drive.resume()
            elif words[0] == "status":
                print(json.dumps(drive.status()), flush=True)
            elif words[0] == "quit":
                break
    except KeyboardInterrupt:
        pass
    finally:
        network.disconnect()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
