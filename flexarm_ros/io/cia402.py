"""A CiA 402 servo drive over CANopen: state-machine driving, unit scaling, limits, watchdogs.

This is everything the ``drive_bridge`` node does apart from ROS. It talks to the drive with the
``canopen`` library (a :class:`canopen.BaseNode402` on a python-can bus: SocketCAN on real
hardware, python-can's ``virtual`` or ``udp_multicast`` interfaces for the emulated drive of
:mod:`flexarm_ros.testing.cia402_emulator`).

Process data (configured by :meth:`DriveBridge.open` through SDO, transmission type 1 = on every
SYNC)::

    TPDO1  0x6041 statusword (16) | 0x6064 position actual value (32) | 0x6077 torque actual (16)
    TPDO2  0x606C velocity actual value (32) | accelerometer object, when configured (32)
    RPDO1  0x6040 controlword (16) | 0x6071 target torque (16, CST) or 0x60FF target velocity (32, CSV)

Cycle (one call of :meth:`DriveBridge.cycle`, CiA 402 synchronous semantics): the RPDO with the
latest limited command and the controlword is sent, then the SYNC. The drive takes the RPDO over
at that SYNC, samples its actual values at the SYNC and answers with the TPDOs; when all TPDOs of
the cycle have arrived the bridge hands one :class:`Sample` to its ``on_sample`` callback. A
command computed from the sample of SYNC ``k`` therefore acts from SYNC ``k+1`` on: the drive adds
exactly one sample of transport delay to the loop (``plant_sim`` in lock-step mode has none).

State machine driving (:func:`controlword_for`) is non-blocking, one controlword per cycle, with
canopen's CiA 402 tables (:class:`canopen.profiles.p402.State402`) for decoding and commands;
fault reset uses the rising edge of controlword bit 7.

Safety decisions, all made in the cycle before anything is sent:

* commands are rejected like ``plant_sim`` does (not finite or ``|u| > command_limit``: counted,
  the last good one held), then clamped to ``limits.torque`` / ``limits.velocity``; in CST a
  torque that would accelerate the motor beyond ``limits.velocity`` is cut to zero;
* :class:`CommandWatchdog`: no command for ``command_timeout`` → zero torque; still none after a
  further ``quick_stop_delay`` → quick stop (the enable request is dropped and must be renewed);
  it is armed by the first command after the drive reached Operation Enabled;
* feedback watchdog: no TPDO within ``feedback_timeout`` of a SYNC → "feedback lost" fault,
  zero torque and quick stop;
* drive faults (statusword) and EMCY messages are reported through ``on_fault``; a fault drops
  the enable request (no automatic reset during operation);
* :meth:`DriveBridge.close` disables the drive (Operation Enabled → Ready to Switch On → Switch
  On Disabled), puts it to NMT pre-operational and disconnects.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import canopen
from canopen.emcy import EmcyError
from canopen.objectdictionary import FLOAT_TYPES, INTEGER_TYPES
from canopen.profiles.p402 import BaseNode402, OperationMode, State402

from flexarm_ros.errors import ConfigError, FlexarmError

__all__ = [
    "CONTROLWORD",
    "DEFAULT_NODE_ID",
    "ERROR_CODE",
    "MAX_TORQUE",
    "MODES_OF_OPERATION",
    "MODES_OF_OPERATION_DISPLAY",
    "POSITION_ACTUAL_VALUE",
    "RATED_TORQUE",
    "STATUSWORD",
    "SUPPORTED_DRIVE_MODES",
    "TARGET_TORQUE",
    "TARGET_VELOCITY",
    "TORQUE_ACTUAL_VALUE",
    "VELOCITY_ACTUAL_VALUE",
    "BridgeConfig",
    "CommandWatchdog",
    "DriveBridge",
    "DriveError",
    "DriveMode",
    "DriveScaling",
    "DriveState",
    "FaultReport",
    "GainMap",
    "Limits",
    "Sample",
    "Target",
    "WatchdogAction",
    "WatchdogConfig",
    "controlword_for",
    "decode_statusword",
    "limit_command",
    "parse_object_address",
]

logger = logging.getLogger(__name__)

# ---------------------------------------------------------------------------- CiA 402 objects
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COMMUNICATION_CYCLE_PERIOD = 0x1006
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL_VALUE = 0x6064
VELOCITY_ACTUAL_VALUE = 0x606C
TARGET_TORQUE = 0x6071
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL_VALUE = 0x6077
TARGET_VELOCITY = 0x60FF
SUPPORTED_DRIVE_MODES = 0x6502
#: Device profile number in the low 16 bits of 0x1000.
PROFILE_402 = 402
DEFAULT_NODE_ID = 1
#: Controlword bit 7, "fault reset" (acts on its rising edge).
CW_FAULT_RESET = 0x0080

_INT16 = (-(2**15), 2**15 - 1)
_INT32 = (-(2**31), 2**31 - 1)


class DriveError(FlexarmError):
    """The drive cannot be reached, configured or enabled."""


class DriveMode(enum.Enum):
    """Mode of operation (0x6060) used by the bridge."""

    CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
    CSV = OperationMode.CYCLIC_SYNCHRONOUS_VELOCITY

    @classmethod
    def parse(cls, name: str) -> DriveMode:
        """``'cst'`` or ``'csv'`` (any case) → the mode; :class:`ConfigError` otherwise."""
        try:
            return cls[str(name).upper()]
        except KeyError:
            msg = f"Drive mode must be 'cst' or 'csv', got {name!r}."
            raise ConfigError(msg) from None

    @property
    def canopen_name(self) -> str:
        """The mode's name in :class:`canopen.profiles.p402.OperationMode`."""
        return OperationMode.CODE2NAME[self.value]


class DriveState(enum.Enum):
    """States of the CiA 402 drive state machine (names as in canopen's ``State402``)."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"
    UNKNOWN = "UNKNOWN"

    @property
    def faulted(self) -> bool:
        """True in Fault and Fault Reaction Active."""
        return self in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE)


def decode_statusword(statusword: int) -> DriveState:
    """The drive state coded in a statusword (0x6041), with canopen's CiA 402 bit masks."""
    for name, (mask, bits) in State402.SW_MASK.items():
        if int(statusword) & mask == bits:
            return DriveState(name)
    return DriveState.UNKNOWN


class Target(enum.Enum):
    """Where the bridge wants the drive state machine to go."""

    ENABLED = "enabled"
    DISABLED = "disabled"
    QUICK_STOP = "quick_stop"


def controlword_for(state: DriveState, target: Target, previous: int) -> int:
    """The controlword to send this cycle to move the drive from ``state`` towards ``target``.

    One transition per cycle (the drive answers each with a new statusword):

    * ``ENABLED``: Fault → fault reset (bit 7 rising edge: 0x0000, then 0x0080) → Switch On
      Disabled → shutdown 0x0006 → Ready to Switch On → switch on 0x0007 → Switched On →
      enable operation 0x000F → Operation Enabled (held with 0x000F). From Quick Stop Active,
      disable voltage first (the quick stop option code of 2 ends in Switch On Disabled anyway).
    * ``DISABLED``: Operation Enabled / Switched On → shutdown 0x0006 (transitions 8, 6) → Ready to
      Switch On → disable voltage 0x0000 (transition 7) → Switch On Disabled.
    * ``QUICK_STOP``: Operation Enabled → quick stop 0x0002 (transition 11), held while the drive
      brakes; from any other state disable voltage 0x0000.

    Parameters
    ----------
    state : DriveState
        The state decoded from the latest statusword.
    target : Target
        Desired end state.
    previous : int
        The controlword sent in the previous cycle (for the fault-reset edge).
    """
    cw_disable = State402.CW_DISABLE_VOLTAGE
    if target is Target.ENABLED:
        if state is DriveState.FAULT:
            return cw_disable if previous & CW_FAULT_RESET else CW_FAULT_RESET
        if state is DriveState.SWITCH_ON_DISABLED:
            return State402.CW_SHUTDOWN
        if state is DriveState.READY_TO_SWITCH_ON:
            return State402.CW_SWITCH_ON
        if state in (DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
            return State402.CW_OPERATION_ENABLED
        return cw_disable
    if target is Target.QUICK_STOP:
        if state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE):
            return State402.CW_QUICK_STOP
        return cw_disable
    if state in (DriveState.OPERATION_ENABLED, DriveState.SWITCHED_ON):
        return State402.CW_SHUTDOWN
    return cw_disable


def parse_object_address(text: str) -> tuple[int, int]:
    """``'0x2000:01'`` (index:subindex, hexadecimal) → ``(0x2000, 1)``; ``'0x2100'`` → sub 0."""
    raw = str(text).strip()
    try:
        index_text, colon, sub_text = raw.partition(":")
        index = int(index_text, 16)
        subindex = int(sub_text, 16) if colon else 0
    except ValueError:
        index, subindex = -1, -1
    if not (0 < index <= 0xFFFF and 0 <= subindex <= 0xFF):
        msg = f"An object address must look like '0x2000:01' (hex index:subindex), got {text!r}."
        raise ConfigError(msg)
    return index, subindex


def _clamp_int(value: float, bounds: tuple[int, int]) -> int:
    return int(min(max(round(value), bounds[0]), bounds[1]))


@dataclass(frozen=True)
class DriveScaling:
    """Conversion between the drive's units and SI units.

    Parameters
    ----------
    counts_per_rev : float
        Encoder counts of 0x6064 per motor revolution (2**20 for the paper's 20-bit encoder).
    velocity_unit : float
        Velocity of one unit of 0x606C / 0x60FF [rad/s] (default one count per second).
    rated_torque : float
        Motor rated torque [N m], the 1000 per mille of 0x6071 / 0x6077 (0x6076 in mN m).
    accel_unit : float
        Acceleration of one unit of the accelerometer object [m/s^2] (default mm/s^2).
    """

    counts_per_rev: float = float(2**20)
    velocity_unit: float = 2.0 * math.pi / 2**20
    rated_torque: float = 4.8
    accel_unit: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("counts_per_rev", "velocity_unit", "rated_torque", "accel_unit"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                msg = f"Drive scaling {name} must be a positive finite number, got {value!r}."
                raise ConfigError(msg)

    @property
    def position_quantum(self) -> float:
        """One encoder count [rad]."""
        return 2.0 * math.pi / self.counts_per_rev

    @property
    def torque_quantum(self) -> float:
        """One per mille of the rated torque [N m]."""
        return self.rated_torque / 1000.0

    def position(self, counts: int) -> float:
        """Encoder counts → motor angle [rad]."""
        return counts * self.position_quantum

    def position_raw(self, angle: float) -> int:
        """Motor angle [rad] → INTEGER32 counts (rounded, wrapping like a 32-bit counter)."""
        counts = math.floor(angle / self.position_quantum + 0.5)
        return (counts + 2**31) % 2**32 - 2**31

    def velocity(self, raw: int) -> float:
        """Velocity units → [rad/s]."""
        return raw * self.velocity_unit

    def velocity_raw(self, velocity: float) -> int:
        """[rad/s] → INTEGER32 velocity units (rounded, saturated)."""
        return _clamp_int(velocity / self.velocity_unit, _INT32)

    def torque(self, raw: int) -> float:
        """Per mille of the rated torque → [N m]."""
        return raw * self.torque_quantum

    def torque_raw(self, torque: float) -> int:
        """[N m] → INTEGER16 per mille of the rated torque (rounded, saturated)."""
        return _clamp_int(torque / self.torque_quantum, _INT16)

    def acceleration(self, raw: int) -> float:
        """Accelerometer units → [m/s^2]."""
        return raw * self.accel_unit

    def acceleration_raw(self, accel: float) -> int:
        """[m/s^2] → INTEGER32 accelerometer units (0 for NaN)."""
        return _clamp_int(accel / self.accel_unit, _INT32) if math.isfinite(accel) else 0


@dataclass(frozen=True)
class Limits:
    """Command limits enforced by the bridge before anything is sent.

    Parameters
    ----------
    command_limit : float
        Torque commands with ``|u|`` above this [N m] are rejected (as ``plant_sim`` does).
    torque : float
        Sent torque is clamped to ``±torque`` [N m]; also written to the drive's 0x6072.
    velocity : float
        CSV target velocity is clamped to ``±velocity`` [rad/s]; in CST a torque that would
        accelerate the motor beyond it is cut to zero.
    """

    command_limit: float = 28.8
    torque: float = 14.4
    velocity: float = 300.0

    def __post_init__(self) -> None:
        for name in ("command_limit", "torque", "velocity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0.0) or math.isnan(value):
                msg = f"Limit {name} must be a positive number (inf for none), got {value!r}."
                raise ConfigError(msg)


def limit_command(
    command: float, *, mode: DriveMode, limits: Limits, velocity: float
) -> tuple[float, str | None]:
    """Apply the bridge's limits to one command.

    Parameters
    ----------
    command : float
        Torque [N m] (CST) or velocity [rad/s] (CSV) requested.
    mode : DriveMode
        What ``command`` is.
    limits : Limits
        The limits.
    velocity : float
        Latest measured motor velocity [rad/s] (for the CST overspeed cut; NaN = unknown).

    Returns
    -------
    value : float
        The value to send (SI).
    reason : str or None
        Why the command was changed (``"clamped"``, ``"overspeed"``), or None.
    """
    if mode is DriveMode.CSV:
        value = min(max(command, -limits.velocity), limits.velocity)
        return value, ("clamped" if value != command else None)
    value = min(max(command, -limits.torque), limits.torque)
    reason = "clamped" if value != command else None
    if math.isfinite(velocity) and abs(velocity) > limits.velocity and value * velocity > 0.0:
        return 0.0, "overspeed"
    return value, reason


@dataclass(frozen=True)
class WatchdogConfig:
    """Timeouts of the bridge's watchdogs [s].

    Parameters
    ----------
    command_timeout : float
        No command for this long → zero torque.
    quick_stop_delay : float
        Still no command this long after zero torque → quick stop.
    feedback_timeout : float
        No TPDO for this long after a SYNC → feedback lost (zero torque, quick stop).
    """

    command_timeout: float = 0.05
    quick_stop_delay: float = 0.1
    feedback_timeout: float = 0.05

    def __post_init__(self) -> None:
        for name in ("command_timeout", "quick_stop_delay", "feedback_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value >= 0.0) or math.isnan(value):
                msg = f"Watchdog {name} must be a number of seconds >= 0, got {value!r}."
                raise ConfigError(msg)


class WatchdogAction(enum.Enum):
    """What the command watchdog asks for."""

    NONE = "none"
    ZERO_TORQUE = "zero_torque"
    QUICK_STOP = "quick_stop"


class CommandWatchdog:
    """Command watchdog: zero torque after ``command_timeout``, quick stop after a further delay.

    Times are passed explicitly (seconds of any monotonic clock) so the decisions are testable.
    """

    def __init__(self, config: WatchdogConfig) -> None:
        self.config = config
        self._last: float | None = None

    @property
    def armed(self) -> bool:
        """True once :meth:`feed` was called since the last :meth:`disarm`."""
        return self._last is not None

    def feed(self, now: float) -> None:
        """A command arrived at ``now``; arms the watchdog."""
        self._last = float(now)

    def disarm(self) -> None:
        """Stop watching (drive disabled)."""
        self._last = None

    def action(self, now: float) -> WatchdogAction:
        """The action due at ``now``."""
        if self._last is None:
            return WatchdogAction.NONE
        silent = now - self._last
        if silent > self.config.command_timeout + self.config.quick_stop_delay:
            return WatchdogAction.QUICK_STOP
        if silent > self.config.command_timeout:
            return WatchdogAction.ZERO_TORQUE
        return WatchdogAction.NONE


@dataclass(frozen=True)
class GainMap:
    """Where the drive keeps its velocity-loop PI gains and in which units (CSV mode).

    ``raw = gain * scale``: ``p_scale`` drive units per N m s/rad, ``i_scale`` per N m/rad
    (the drive's loop is ``u = kp e + ki ∫ e dt``).
    """

    p_object: tuple[int, int] = (0x2000, 1)
    i_object: tuple[int, int] = (0x2000, 2)
    p_scale: float = 1e4
    i_scale: float = 1e3

    def __post_init__(self) -> None:
        for name in ("p_scale", "i_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f"Gain map {name} must be a positive finite number, got {value!r}."
                raise ConfigError(msg)


@dataclass(frozen=True)
class BridgeConfig:
    """Everything :class:`DriveBridge` needs (SI units).

    Parameters
    ----------
    eds_file : str or Path
        EDS file of the drive (object dictionary).
    interface, channel : str
        python-can interface and channel (``'socketcan'``, ``'can0'`` on real hardware).
    bitrate : int
        Bus bit rate [bit/s]; 0 = leave to the interface.
    bus_options : dict
        Further keyword arguments of :class:`can.Bus` (e.g. ``{'port': 43113}``).
    node_id : int
        CANopen node id of the drive (1-127).
    mode : DriveMode
        CST (torque commands) or CSV (velocity commands, the drive's PI loop).
    sample_rate : float
        SYNC / loop rate [Hz].
    scaling : DriveScaling
        Unit conversion; see ``read_rated_torque``.
    read_rated_torque : bool
        Replace ``scaling.rated_torque`` by the drive's 0x6076 at start-up.
    limits : Limits
        Command limits.
    watchdog : WatchdogConfig
        Watchdog timeouts.
    accel_object : tuple of int or None
        (index, subindex) of an accelerometer object to map into TPDO2; None = no accelerometer.
    gain_map : GainMap
        Object map of the drive's velocity-loop gains.
    gains : tuple of float or None
        (kp, ki) to write at start-up in CSV mode; None = keep (and read) the drive's values.
    boot_timeout : float
        Wait for the boot-up message after NMT reset communication [s].
    """

    eds_file: str | Path
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 0
    bus_options: dict[str, Any] = field(default_factory=dict)
    node_id: int = DEFAULT_NODE_ID
    mode: DriveMode = DriveMode.CST
    sample_rate: float = 1000.0
    scaling: DriveScaling = field(default_factory=DriveScaling)
    read_rated_torque: bool = False
    limits: Limits = field(default_factory=Limits)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    accel_object: tuple[int, int] | None = None
    gain_map: GainMap = field(default_factory=GainMap)
    gains: tuple[float, float] | None = None
    boot_timeout: float = 2.0

    def __post_init__(self) -> None:
        if not Path(self.eds_file).is_file():
            msg = f"EDS file {str(self.eds_file)!r} does not exist."
            raise ConfigError(msg)
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 127):
            msg = f"CANopen node id must be an integer in 1..127, got {self.node_id!r}."
            raise ConfigError(msg)
        if not (math.isfinite(self.sample_rate) and 1.0 <= self.sample_rate <= 1e5):
            msg = f"Sample rate must be in [1, 1e5] Hz, got {self.sample_rate!r}."
            raise ConfigError(msg)
        if not isinstance(self.mode, DriveMode):
            msg = f"Mode must be a DriveMode, got {self.mode!r}."
            raise ConfigError(msg)
        if self.gains is not None and not all(
            math.isfinite(g) and g >= 0.0 for g in self.gains
        ):
            msg = f"Velocity-loop gains must be finite and >= 0, got {self.gains!r}."
            raise ConfigError(msg)

    @property
    def sample_time(self) -> float:
        """SYNC period [s]."""
        return 1.0 / self.sample_rate


@dataclass(frozen=True)
class Sample:
    """One cycle's actual values (SI) as received in the TPDOs after SYNC ``cycle``."""

    cycle: int
    sync_time_ns: int  # clock() at the SYNC [ns]
    position: float  # motor angle [rad] (multi-turn, unwrapped)
    velocity: float  # motor velocity [rad/s]
    effort: float  # torque actual value [N m]
    acceleration: float  # accelerometer [m/s^2]; NaN without an accelerometer object
    statusword: int
    state: DriveState
    latency: float  # SYNC sent → last TPDO received [s]


@dataclass(frozen=True)
class FaultReport:
    """A fault seen by the bridge.

    ``source``: ``"emcy"`` (an EMCY message; ``code`` 0 = error reset), ``"drive"`` (the
    statusword entered Fault), ``"watchdog"`` (no command), ``"feedback"`` (no TPDO).
    """

    source: Literal["emcy", "drive", "watchdog", "feedback"]
    code: int
    register: int
    description: str
    time_ns: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {
            "source": self.source,
            "code": f"0x{self.code:04X}",
            "register": f"0x{self.register:02X}",
            "description": self.description,
            "time_ns": self.time_ns,
        }


class DriveBridge:
    """A CiA 402 drive on a CAN bus, driven cycle by cycle.

    Parameters
    ----------
    config : BridgeConfig
        Bus, node and limits.
    on_sample : callable, optional
        Called with each :class:`Sample` (from the CAN receive thread).
    on_fault : callable, optional
        Called with each :class:`FaultReport` (from the CAN receive or the cycle thread).
    clock : callable, optional
        Nanosecond clock for :attr:`Sample.sync_time_ns` and fault times (default
        :func:`time.time_ns`; the node passes its ROS clock).
    network : canopen.Network, optional
        An existing network (e.g. connected to a test bus); otherwise one is created and
        connected with ``config.interface`` / ``channel`` by :meth:`open`.

    Notes
    -----
    Usage: :meth:`open` (NMT, SDO configuration, NMT start), then either :meth:`start` (a
    real-time thread calls :meth:`cycle` at the sample rate) or call :meth:`cycle` yourself
    (lock-step). :meth:`request_enable` / :meth:`request_disable` choose the target state;
    :meth:`command` sets the torque or velocity; :meth:`close` disables and disconnects.
    """

    def __init__(
        self,
        config: BridgeConfig,
        *,
        on_sample: Callable[[Sample], None] | None = None,
        on_fault: Callable[[FaultReport], None] | None = None,
        clock: Callable[[], int] = time.time_ns,
        network: canopen.Network | None = None,
    ) -> None:
        self.config = config
        self.scaling = config.scaling
        self.limits = config.limits
        self.on_sample = on_sample
        self.on_fault = on_fault
        self._clock = clock
        self._network = network
        self._own_network = network is None
        self.node: BaseNode402 | None = None
        self.watchdog = CommandWatchdog(config.watchdog)
        self._lock = threading.RLock()
        self._sample_cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._tpdo_maps: list[Any] = []
        self._rpdo_map: Any = None
        self._rpdo_cw: Any = None
        self._rpdo_target: Any = None
        self._pending: dict[int, dict[int, int]] = {}
        # cycle state
        self.cycle_index = -1
        self._sync_time_ns = 0
        self._sync_mono = 0.0
        self._unanswered_since: float | None = None
        self._last_cw = 0
        self._enable_requested = False
        self._tripped: str | None = None
        self._command = 0.0
        self._command_sent = 0.0
        self._last_raw_position: int | None = None
        self._turn_offset = 0
        self.last_sample: Sample | None = None
        self.state = DriveState.UNKNOWN
        self.gains: tuple[float, float] | None = None
        # counters
        self.samples_received = 0
        self.commands_received = 0
        self.rejected_commands = 0
        self.clamped_commands = 0
        self.overspeed_cuts = 0
        self.missed_samples = 0
        self.cycle_overruns = 0
        self.faults: list[FaultReport] = []
        self.sync_intervals: list[float] = []
        self.latencies: list[float] = []
        self.record_timing = False

    # ------------------------------------------------------------------ set-up
    def open(self) -> None:
        """Connect, reset communication, configure mode, scaling, PDOs and gains, start NMT.

        Raises
        ------
        DriveError
            If the drive does not boot, is not a CiA 402 drive, lacks the mode, or refuses the
            configuration.
        """
        cfg = self.config
        try:
            if self._network is None:
                self._network = canopen.Network()
                kwargs = dict(cfg.bus_options)
                if cfg.bitrate:
                    kwargs["bitrate"] = int(cfg.bitrate)
                self._network.connect(interface=cfg.interface, channel=cfg.channel, **kwargs)
            node = BaseNode402(cfg.node_id, str(cfg.eds_file))
            self._network.add_node(node)
            self.node = node
            node.emcy.add_callback(self._on_emcy)
            self._boot(node)
            self._configure(node)
            node.nmt.state = "OPERATIONAL"
        except FlexarmError:
            self._disconnect()
            raise
        except Exception as err:  # canopen / python-can errors of any kind
            self._disconnect()
            msg = f"The drive at node {cfg.node_id!r} cannot be set up: {err}"
            raise DriveError(msg) from err

    def _boot(self, node: BaseNode402) -> None:
        booted = threading.Event()
        node.nmt.add_heartbeat_callback(lambda state: booted.set() if state == 0 else None)
        node.nmt.state = "RESET COMMUNICATION"
        if not booted.wait(self.config.boot_timeout):
            msg = (
                f"No boot-up message from node {self.config.node_id!r} within "
                f"{self.config.boot_timeout!r} s after NMT reset communication."
            )
            raise DriveError(msg)
        node.nmt.state = "PRE-OPERATIONAL"
        device_type = int(node.sdo[DEVICE_TYPE].raw)
        if device_type & 0xFFFF != PROFILE_402:
            msg = f"Node {self.config.node_id!r} is not a CiA 402 drive (device type 0x{device_type:08X})."
            raise DriveError(msg)

    def _configure(self, node: BaseNode402) -> None:
        cfg = self.config
        mode = cfg.mode
        if not node.is_op_mode_supported(mode.canopen_name):
            msg = f"The drive does not support {mode.canopen_name.lower()} (0x6502 = 0x{node._op_mode_support:04X})."
            raise DriveError(msg)
        node.sdo[MODES_OF_OPERATION].raw = mode.value
        shown = int(node.sdo[MODES_OF_OPERATION_DISPLAY].raw)
        if shown != mode.value:
            msg = f"The drive shows mode {shown!r} after 0x6060 was set to {mode.value!r}."
            raise DriveError(msg)
        if cfg.read_rated_torque:
            rated = int(node.sdo[RATED_TORQUE].raw) / 1000.0  # mN m → N m
            self.scaling = replace(self.scaling, rated_torque=rated)
        if math.isfinite(cfg.limits.torque) and MAX_TORQUE in node.object_dictionary:
            permille = min(round(cfg.limits.torque / self.scaling.torque_quantum), 0xFFFF)
            node.sdo[MAX_TORQUE].raw = int(permille)
        if COMMUNICATION_CYCLE_PERIOD in node.object_dictionary:
            node.sdo[COMMUNICATION_CYCLE_PERIOD].raw = round(1e6 * cfg.sample_time)
        self._configure_pdos(node)
        if mode is DriveMode.CSV:
            if cfg.gains is not None:
                self.set_gains(*cfg.gains)
            else:
                self.gains = self.read_gains()

    def _configure_pdos(self, node: BaseNode402) -> None:
        cfg = self.config
        node.tpdo.read()
        node.rpdo.read()
        tp1, tp2 = node.tpdo[1], node.tpdo[2]
        tp1.clear()
        tp1.add_variable(STATUSWORD)
        tp1.add_variable(POSITION_ACTUAL_VALUE)
        tp1.add_variable(TORQUE_ACTUAL_VALUE)
        tp2.clear()
        tp2.add_variable(VELOCITY_ACTUAL_VALUE)
        if cfg.accel_object is not None:
            index, sub = cfg.accel_object
            if index not in node.object_dictionary:
                msg = f"The accelerometer object 0x{index:04X}:{sub:02X} is not in the EDS."
                raise DriveError(msg)
            if tp2.add_variable(index, sub) is None:
                msg = f"The accelerometer object 0x{index:04X}:{sub:02X} cannot be mapped."
                raise DriveError(msg)
        rp1 = node.rpdo[1]
        rp1.clear()
        self._rpdo_cw = rp1.add_variable(CONTROLWORD)
        target = TARGET_TORQUE if cfg.mode is DriveMode.CST else TARGET_VELOCITY
        self._rpdo_target = rp1.add_variable(target)
        for pdo_map in (tp1, tp2, rp1):
            pdo_map.trans_type = 1
            pdo_map.enabled = True
        for maps, used in ((node.tpdo, (1, 2)), (node.rpdo, (1,))):
            for number, pdo_map in maps.map.items():
                if number not in used:
                    pdo_map.enabled = False
        node.pdo.save()
        node.setup_pdos(upload=False)
        # The bridge never receives its own RPDO; on a bus that echoes (udp_multicast) the echo
        # would overwrite the map's data between setting a value and sending it.
        for pdo_map in node.rpdo.map.values():
            if pdo_map.enabled and pdo_map.cob_id in self._network.subscribers:
                self._network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
        self._rpdo_map = rp1
        self._tpdo_maps = [tp1, tp2]
        for number, pdo_map in ((1, tp1), (2, tp2)):
            pdo_map.add_callback(self._make_tpdo_callback(number))

    # ------------------------------------------------------------------- gains
    def _gain_var(self, address: tuple[int, int]) -> Any:
        assert self.node is not None
        index, sub = address
        entry = self.node.sdo[index]
        return entry[sub] if sub or not hasattr(entry, "raw") else entry

    def _encode_gain(self, address: tuple[int, int], value: float) -> int | float:
        var = self._gain_var(address)
        if var.od.data_type in FLOAT_TYPES:
            return float(value)
        if var.od.data_type in INTEGER_TYPES:
            return round(value)
        msg = f"Gain object 0x{address[0]:04X}:{address[1]:02X} is not numeric."
        raise ConfigError(msg)

    def read_gains(self) -> tuple[float, float]:
        """The drive's velocity-loop gains ``(kp [N m s/rad], ki [N m/rad])`` (SDO)."""
        gm = self.config.gain_map
        kp = float(self._gain_var(gm.p_object).raw) / gm.p_scale
        ki = float(self._gain_var(gm.i_object).raw) / gm.i_scale
        self.gains = (kp, ki)
        return kp, ki

    def set_gains(self, kp: float, ki: float) -> tuple[float, float]:
        """Write the drive's velocity-loop gains (SDO); both or, on failure, neither.

        Returns the gains as the drive holds them (after the drive-unit rounding).

        Raises
        ------
        ConfigError
            For negative or non-finite gains.
        DriveError
            If the drive refuses a write (the previous gains are restored).
        """
        if not (math.isfinite(kp) and math.isfinite(ki) and kp >= 0.0 and ki >= 0.0):
            msg = f"Velocity-loop gains must be finite and >= 0, got kp={kp!r}, ki={ki!r}."
            raise ConfigError(msg)
        gm = self.config.gain_map
        p_var, i_var = self._gain_var(gm.p_object), self._gain_var(gm.i_object)
        old = (p_var.raw, i_var.raw)
        new = (self._encode_gain(gm.p_object, kp * gm.p_scale), self._encode_gain(gm.i_object, ki * gm.i_scale))
        try:
            p_var.raw = new[0]
            i_var.raw = new[1]
        except Exception as err:
            try:
                p_var.raw, i_var.raw = old
            except Exception:  # noqa: BLE001 - the original error is the one to report
                logger.exception("restoring the velocity-loop gains failed")
            msg = f"The drive refused the velocity-loop gains kp={kp!r}, ki={ki!r}: {err}"
            raise DriveError(msg) from err
        return self.read_gains()

    # ---------------------------------------------------------------- commands
    def request_enable(self) -> None:
        """Drive the state machine to Operation Enabled (resets a fault; clears a trip)."""
        with self._lock:
            self._enable_requested = True
            self._tripped = None
            self.watchdog.disarm()
            self._command = 0.0

    def request_disable(self) -> None:
        """Drive the state machine to Switch On Disabled (zero command first)."""
        with self._lock:
            self._enable_requested = False
            self._command = 0.0
            self.watchdog.disarm()

    def command(self, value: float, now: float | None = None) -> str | None:
        """Set the torque [N m] (CST) or velocity [rad/s] (CSV) command.

        The command is validated like ``plant_sim`` does (a rejected one is counted and the last
        good one held) and feeds the command watchdog. Limits are applied in :meth:`cycle`.

        Returns
        -------
        str or None
            Why the command was rejected, or None when accepted.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            self.commands_received += 1
            if self.state is DriveState.OPERATION_ENABLED:
                self.watchdog.feed(now)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                self.rejected_commands += 1
                return f"command {value!r} is not a finite number"
            if self.config.mode is DriveMode.CST and abs(value) > self.limits.command_limit:
                self.rejected_commands += 1
                return f"torque command {value!r} N m exceeds the limit {self.limits.command_limit!r} N m"
            self._command = float(value)
            return None

    def set_command_limit(self, limit: float) -> None:
        """Change the rejection limit of torque commands [N m] (live)."""
        self.limits = replace(self.limits, command_limit=float(limit))

    # -------------------------------------------------------------------- cycle
    @property
    def enabled(self) -> bool:
        """True when the drive reports Operation Enabled."""
        return self.state is DriveState.OPERATION_ENABLED

    @property
    def tripped(self) -> str | None:
        """Why a watchdog stopped the drive (``"watchdog"``/``"feedback"``), or None."""
        return self._tripped

    def _report(self, report: FaultReport) -> None:
        self.faults.append(report)
        if report.source == "emcy" and report.code == 0:
            logger.info("drive error reset: %s", report.to_dict())
        else:
            logger.warning("drive fault: %s", report.to_dict())
        if self.on_fault is not None:
            try:
                self.on_fault(report)
            except Exception:  # noqa: BLE001 - a reporting failure must not stop the drive logic
                logger.exception("fault callback failed")

    def _trip(self, source: Literal["watchdog", "feedback"], description: str) -> None:
        if self._tripped is None:
            self._tripped = source
            self._enable_requested = False
            self._command = 0.0
            self._report(FaultReport(source, 0, 0, description, self._clock()))

    def poll(self, now: float | None = None) -> None:
        """Check the feedback watchdog (also done by every :meth:`cycle`)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            since = self._unanswered_since
            if since is not None and now - since > self.config.watchdog.feedback_timeout:
                self._trip(
                    "feedback",
                    f"no TPDO from node {self.config.node_id} for {now - since:.3f} s after a SYNC",
                )

    def _target(self, now: float) -> tuple[Target, bool]:
        """Target state and whether the output must be zero."""
        state = self.state
        if self._tripped is not None:
            return (Target.QUICK_STOP if state in (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE)
                    else Target.DISABLED), True
        if not self._enable_requested:
            return Target.DISABLED, True
        if state is not DriveState.OPERATION_ENABLED:
            return Target.ENABLED, True
        action = self.watchdog.action(now)
        if action is WatchdogAction.QUICK_STOP:
            self._trip("watchdog", f"no command for {now - (self.watchdog._last or now):.3f} s")
            return Target.QUICK_STOP, True
        return Target.ENABLED, action is WatchdogAction.ZERO_TORQUE

    def cycle(self) -> int:
        """One loop cycle: RPDO (controlword + limited command), then SYNC.

        Returns
        -------
        int
            The index of the SYNC sent (the :attr:`Sample.cycle` of its answer).
        """
        if self._rpdo_map is None or self.node is None:
            raise DriveError("The bridge is not open; call open() first.")
        now = time.monotonic()
        with self._lock:
            if self._unanswered_since is not None:
                self.missed_samples += 1
            self.poll(now)
            target, zero = self._target(now)
            cw = controlword_for(self.state, target, self._last_cw)
            velocity = self.last_sample.velocity if self.last_sample is not None else math.nan
            if zero:
                value = 0.0
            else:
                value, why = limit_command(self._command, mode=self.config.mode, limits=self.limits, velocity=velocity)
                if why == "clamped":
                    self.clamped_commands += 1
                elif why == "overspeed":
                    self.overspeed_cuts += 1
            self._command_sent = value
            self._rpdo_cw.raw = cw
            if self.config.mode is DriveMode.CST:
                self._rpdo_target.raw = self.scaling.torque_raw(value)
            else:
                self._rpdo_target.raw = self.scaling.velocity_raw(value)
            self._last_cw = cw
            self.cycle_index += 1
            self._pending.clear()
            mono = time.monotonic()
            if self.record_timing and self._sync_mono:
                self.sync_intervals.append(mono - self._sync_mono)
            self._sync_mono = mono
            self._sync_time_ns = self._clock()
            if self._unanswered_since is None:
                self._unanswered_since = mono
            self._rpdo_map.transmit()
            self._network.sync.transmit()
            return self.cycle_index

    def wait_sample(self, cycle: int, timeout: float) -> Sample | None:
        """Block until the sample of ``cycle`` arrived (or ``timeout`` seconds passed)."""
        deadline = time.monotonic() + timeout
        with self._sample_cond:
            while self.last_sample is None or self.last_sample.cycle < cycle:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None
                self._sample_cond.wait(left)
            return self.last_sample

    def _make_tpdo_callback(self, number: int) -> Callable[[Any], None]:
        def callback(pdo_map: Any) -> None:
            self._on_tpdo(number, {var.index: var.raw for var in pdo_map})

        return callback

    def _on_tpdo(self, number: int, values: dict[int, int]) -> None:
        with self._lock:
            self._pending[number] = values
            if len(self._pending) < len(self._tpdo_maps):
                return
            merged: dict[int, int] = {}
            for part in self._pending.values():
                merged.update(part)
            self._pending.clear()
            sample = self._decode(merged)
            self._unanswered_since = None
            self.samples_received += 1
            self.last_sample = sample
            self._on_state(sample)
        with self._sample_cond:
            self._sample_cond.notify_all()
        if self.record_timing:
            self.latencies.append(sample.latency)
        if self.on_sample is not None:
            self.on_sample(sample)

    def _decode(self, raw: dict[int, int]) -> Sample:
        s = self.scaling
        counts = int(raw[POSITION_ACTUAL_VALUE])
        if self._last_raw_position is not None:
            step = counts - self._last_raw_position
            if step > 2**31:
                self._turn_offset -= 2**32
            elif step < -(2**31):
                self._turn_offset += 2**32
        self._last_raw_position = counts
        accel = math.nan
        if self.config.accel_object is not None:
            accel = s.acceleration(int(raw[self.config.accel_object[0]]))
        statusword = int(raw[STATUSWORD])
        return Sample(
            cycle=self.cycle_index,
            sync_time_ns=self._sync_time_ns,
            position=s.position(counts + self._turn_offset),
            velocity=s.velocity(int(raw[VELOCITY_ACTUAL_VALUE])),
            effort=s.torque(int(raw[TORQUE_ACTUAL_VALUE])),
            acceleration=accel,
            statusword=statusword,
            state=decode_statusword(statusword),
            latency=time.monotonic() - self._sync_mono,
        )

    def _on_state(self, sample: Sample) -> None:
        previous, self.state = self.state, sample.state
        if sample.state.faulted and not previous.faulted:
            # A fault during operation drops the enable request (no automatic reset); one found
            # at start-up (previous state unknown) is reset by the pending enable request.
            if previous is not DriveState.UNKNOWN:
                self._enable_requested = False
            self._command = 0.0
            self.watchdog.disarm()
            self._report(
                FaultReport(
                    "drive",
                    self._last_emcy_code(),
                    0,
                    f"drive entered {sample.state.value.lower()} (was {previous.value.lower()})",
                    self._clock(),
                )
            )
        elif sample.state is not DriveState.OPERATION_ENABLED and previous is DriveState.OPERATION_ENABLED:
            self.watchdog.disarm()

    def _last_emcy_code(self) -> int:
        if self.node is None or not self.node.emcy.active:
            return 0
        return int(self.node.emcy.active[-1].code)

    def _on_emcy(self, entry: EmcyError) -> None:
        description = entry.get_desc() or "emergency"
        self._report(FaultReport("emcy", int(entry.code), int(entry.register), description, self._clock()))

    # -------------------------------------------------------- real-time thread
    def start(self) -> None:
        """Run :meth:`cycle` at the sample rate in a background thread."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="cia402-cycle", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the background cycle thread (the drive keeps its last command)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None

    def _run(self) -> None:
        period = self.config.sample_time
        deadline = time.perf_counter()
        while not self._stop.is_set():
            try:
                self.cycle()
            except Exception:  # noqa: BLE001 - keep cycling; the feedback watchdog reports
                logger.exception("cycle failed")
            deadline += period
            delay = deadline - time.perf_counter()
            if delay > 0.0:
                time.sleep(delay)
            elif delay < -period:
                self.cycle_overruns += 1
                deadline = time.perf_counter()

    # ----------------------------------------------------------------- shutdown
    def close(self, timeout: float = 1.0) -> DriveState:
        """Disable the drive cleanly, NMT pre-operational, disconnect.

        Returns the last drive state seen (Switch On Disabled after a clean disable).
        """
        if self.node is None:
            return self.state
        self.request_disable()
        running = self._thread is not None
        deadline = time.monotonic() + timeout
        try:
            if self.node is not None and self._rpdo_map is not None:
                while time.monotonic() < deadline:
                    if self.state in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT, DriveState.UNKNOWN) and self.cycle_index >= 0:
                        break
                    if running:
                        time.sleep(self.config.sample_time)
                    else:
                        k = self.cycle()
                        self.wait_sample(k, min(0.05, max(deadline - time.monotonic(), 0.0)))
                if running:
                    self.stop()
                else:
                    # one more cycle so that the drive holds the disable-voltage controlword
                    self.cycle()
                self.node.nmt.state = "PRE-OPERATIONAL"
        except Exception:  # noqa: BLE001 - disconnect in any case
            logger.exception("clean disable failed")
        finally:
            self.stop()
            self._disconnect()
        return self.state

    def _disconnect(self) -> None:
        if self._network is not None and self._own_network:
            try:
                self._network.disconnect()
            except Exception:  # noqa: BLE001
                logger.exception("disconnect failed")
        elif self._network is not None and self.node is not None and self.node.id in self._network:
            for pdo_map in self._tpdo_maps:
                if pdo_map.on_message in self._network.subscribers.get(pdo_map.cob_id, []):
                    self._network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)
            del self._network[self.node.id]
        self._network = None if self._own_network else self._network
        self._rpdo_map = None
        self.node = None

    # ------------------------------------------------------------------- status
    def status(self) -> dict[str, Any]:
        """Counters and state (JSON-ready)."""
        return {
            "state": self.state.value,
            "mode": self.config.mode.name.lower(),
            "enable_requested": self._enable_requested,
            "tripped": self._tripped,
            "cycle": self.cycle_index,
            "samples_received": self.samples_received,
            "missed_samples": self.missed_samples,
            "commands_received": self.commands_received,
            "rejected_commands": self.rejected_commands,
            "clamped_commands": self.clamped_commands,
            "overspeed_cuts": self.overspeed_cuts,
            "cycle_overruns": self.cycle_overruns,
            "command_sent": self._command_sent,
            "faults": len(self.faults),
            "gains": list(self.gains) if self.gains is not None else None,
        }
