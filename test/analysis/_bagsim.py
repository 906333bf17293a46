"""Test helper: a simulated session of the flexarm graph and bags written from it.

The session is the lock-step closed loop of plant_sim + velocity_controller + excitation run
offline with :func:`flexarm_ros.control.simulate_closed_loop` on the family ROM at 190 mm:

* samples 0 .. k0-1: idle (r = 0, d = 0);
* an identification run from k0: the multisine additive torque for (transient + periods) periods;
* optionally a set-point step of ``REF_STEP`` rad/s and, later, an additive-torque step of
  ``DIST_STEP`` N m (both held to the end).

The topics are written as the nodes publish them (see their docstrings):
``joint_states`` (position, velocity, effort = torque applied over the *previous* sample),
``accel`` (linear_acceleration.y), ``excitation/signal`` (effort[0] = value, position[0] = the
experiment index, empty outside), ``excitation/design`` (design JSON + experiment block),
``velocity_controller/state`` (labelled columns) and ``plant_sim/status`` (JSON).

Imported by the test modules of this folder (``from _bagsim import ...``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from rosbags.typesys import Stores, get_typestore

from flexarm_ros.analysis import load_models
from flexarm_ros.control import ClosedLoopResponse, ControllerDesign, simulate_closed_loop
from flexarm_ros.ident import MultisineDesign, design_multisine
from flexarm_ros.io import BagWriter, cdr
from flexarm_ros.model import Plant

FS = 5000.0
DT_NS = 200_000
POSITION = 0.19
K0 = 500
PERIOD = 1000  # samples: 5 Hz lines
TRANSIENT = 2
PERIODS = 6
REF_STEP = 1.0  # rad/s
DIST_STEP = 0.3  # N m
STATE_FIELDS = ("reference", "feedback", "error", "output", "unsaturated_output",
                "additive_torque", "command", "integral_term", "saturated", "held", "kp", "ki")
VEL_NOISE = 1e-4  # rad/s
ACC_NOISE = 1e-3  # m/s^2
TS = get_typestore(Stores.ROS2_JAZZY)
JS = "sensor_msgs/msg/JointState"
IMU = "sensor_msgs/msg/Imu"
STR = "std_msgs/msg/String"


@dataclass
class Session:
    """One simulated session: inputs, the loop's response and the topics' contents."""

    rom: Plant
    design: ControllerDesign
    excitation: MultisineDesign
    k0: int
    total: int
    n: int
    stamps: np.ndarray  # (n,) int64 ns
    reference: np.ndarray  # (n,)
    additive: np.ndarray  # (n,) d = excitation + disturbance step
    excitation_value: np.ndarray  # (n,) excitation/signal effort
    excitation_index: np.ndarray  # (n,) float, NaN outside the experiment
    response: ClosedLoopResponse
    velocity: np.ndarray  # measured (with noise)
    acceleration: np.ndarray  # measured (with noise)
    effort: np.ndarray  # torque applied over the previous sample
    design_json: str
    status: list[tuple[int, str]]
    state: np.ndarray  # (n, 12)
    ref_step: int | None
    dist_step: int | None


def simulate_session(*, steps: bool = True, seed: int = 0, noise: bool = True,
                     excite: bool = True, design: ControllerDesign | None = None) -> Session:
    """Run the session offline (about 0.2 s of CPU).

    ``excite=False`` plays no multisine; ``design`` replaces the configured controller.
    """
    models = load_models()
    rom = models.rom_at(POSITION)
    design = design or models.design()
    exc = design_multisine(sample_rate=FS, band_hz=(5.0, 500.0), period_samples=PERIOD,
                           rms=0.5, phases="schroeder")
    total = (TRANSIENT + PERIODS) * PERIOD
    ref_step = K0 + total + 2500 if steps else None
    dist_step = ref_step + 5000 if steps else None
    n = (dist_step + 5000) if steps else K0 + total + 1000
    nidx = np.full(n, np.nan)
    nidx[K0:K0 + total] = np.arange(total)
    exc_value = np.zeros(n)
    if excite:
        exc_value[K0:K0 + total] = exc.samples_at(np.arange(total))
    ref = np.zeros(n)
    add = exc_value.copy()
    if steps:
        ref[ref_step:] = REF_STEP
        add[dist_step:] += DIST_STEP
    resp = simulate_closed_loop(rom, design, ref, torque=add, torque_limit=models.torque_limit)
    rng = np.random.default_rng(seed)
    scale = 1.0 if noise else 0.0
    vel = resp.output("motor_velocity") + scale * VEL_NOISE * rng.standard_normal(n)
    acc = resp.output("arm_acceleration") + scale * ACC_NOISE * rng.standard_normal(n)
    effort = np.concatenate(([0.0], resp.torque[:-1]))
    data = exc.to_dict()
    data["experiment"] = {"run": 1, "injection": "torque", "periods": PERIODS,
                          "transient_periods": TRANSIENT, "start_index": K0,
                          "start_time": K0 / FS, "total_samples": total, "lead_samples": 1}
    stamps = DT_NS * np.arange(n, dtype=np.int64)
    status = [(int(s), json.dumps({"step": int(s // DT_NS), "time": s / 1e9,
                                   "load_position": POSITION}))
              for s in stamps[::2500]]
    state = np.column_stack([
        ref, vel, ref - vel, resp.controller_output, resp.unsaturated_output, add,
        resp.controller_output + add, resp.integral_term, np.zeros(n), np.zeros(n),
        np.full(n, design.kp), np.full(n, design.ki)])
    return Session(rom, design, exc, K0, total, n, stamps, ref, add, exc_value, nidx, resp, vel,
                   acc, effort, json.dumps(data, separators=(",", ":")), status, state,
                   ref_step, dist_step)


def _metadata(path: Path, files: list[str], counts: dict[str, tuple[str, int]],
              start: int, end: int) -> None:
    meta = {"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": "mcap", "relative_file_paths": files,
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": sum(c for _, c in counts.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": typ, "serialization_format": "cdr",
                                "offered_qos_profiles": [],
                                "type_description_hash": TS.hash_rihs01(typ)},
             "message_count": count} for name, (typ, count) in counts.items()],
        "compression_format": "", "compression_mode": "", "files": [], "custom_data": {},
        "ros_distro": "jazzy"}}
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta))


def write_mcap_ros2_bag(path: Path, s: Session) -> Path:
    """Write the session with the ``mcap`` library's ROS 2 writer, as ``ros2 bag record`` does."""
    from mcap_ros2.writer import Writer  # noqa: PLC0415

    path.mkdir(parents=True)
    file = path / f"{path.name}_0.mcap"
    counts: dict[str, tuple[str, int]] = {}

    def hdr(stamp: int, frame: str = "") -> dict:
        sec, nsec = divmod(int(stamp), 10**9)
        return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}

    def count(topic: str, typ: str) -> None:
        counts[topic] = (typ, counts.get(topic, (typ, 0))[1] + 1)

    with file.open("wb") as fh:
        w = Writer(fh)
        schemas = {t: w.register_msgdef(t, TS.generate_msgdef(t, ros_version=2)[0])
                   for t in (JS, IMU, STR)}
        w.write_message("/excitation/design", schemas[STR], {"data": s.design_json},
                        log_time=int(s.stamps[K0]))
        count("/excitation/design", STR)
        status = iter(s.status)
        nxt = next(status, None)
        for k in range(s.n):
            st = int(s.stamps[k])
            while nxt is not None and nxt[0] <= st:
                w.write_message("/plant_sim/status", schemas[STR], {"data": nxt[1]},
                                log_time=nxt[0])
                count("/plant_sim/status", STR)
                nxt = next(status, None)
            w.write_message("/joint_states", schemas[JS], {
                "header": hdr(st), "name": ["motor_joint"], "position":
                [float(s.response.output("motor_angle")[k])], "velocity": [float(s.velocity[k])],
                "effort": [float(s.effort[k])]}, log_time=st + 3000, publish_time=st)
            count("/joint_states", JS)
            w.write_message("/accel", schemas[IMU], {
                "header": hdr(st, "arm_accelerometer"),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
                "angular_velocity_covariance": [-1.0] + [0.0] * 8,
                "linear_acceleration": {"x": 0.0, "y": float(s.acceleration[k]), "z": 0.0},
                "linear_acceleration_covariance": [-1.0] + [0.0] * 8},
                log_time=st + 4000, publish_time=st)
            count("/accel", IMU)
            idx = s.excitation_index[k]
            w.write_message("/excitation/signal", schemas[JS], {
                "header": hdr(st), "name": ["excitation"],
                "position": [] if np.isnan(idx) else [float(idx)], "velocity": [],
                "effort": [float(s.excitation_value[k])]}, log_time=st + 1000)
            count("/excitation/signal", JS)
            w.write_message("/velocity_controller/state", schemas[JS], {
                "header": hdr(st), "name": list(STATE_FIELDS),
                "position": [float(v) for v in s.state[k]], "velocity": [], "effort": []},
                log_time=st + 5000)
            count("/velocity_controller/state", JS)
        w.finish()
    _metadata(path, [file.name], counts, int(s.stamps[0]), int(s.stamps[-1]) + 5000)
    return path


def write_flexarm_bag(path: Path, s: Session, *, topics: set[str] | None = None,
                      drop: dict[str, np.ndarray] | None = None,
                      swap: dict[str, np.ndarray] | None = None, design: bool = True,
                      chunk_size: int = 1 << 20,
                      extra: tuple[tuple[str, str, int, bytes], ...] = (),
                      log_offset: int = 0) -> Path:
    """Write the session with :class:`~flexarm_ros.io.BagWriter`, messages interleaved in time.

    ``topics`` limits the topics written (names without the leading slash); ``drop`` removes
    the samples at the given indices from a topic; ``swap`` exchanges the payloads of samples
    ``k`` and ``k + 1`` of a topic (header stamps out of order, log times in order);
    ``design=False`` leaves the design out; ``extra`` adds messages ``(topic, type, log time,
    CDR bytes)``; ``log_offset`` [ns] is added to every log time (a recorder's wall clock).
    """
    drop = drop or {}
    swap = swap or {}
    want = topics or {"joint_states", "accel", "excitation/signal", "excitation/design",
                      "velocity_controller/state", "plant_sim/status"}
    k = np.arange(s.n)
    inside = np.isfinite(s.excitation_index)
    acc = np.zeros((s.n, 3))
    acc[:, 1] = s.acceleration
    # per topic: (type, log times (N,), payload rows)
    streams: dict[str, tuple[str, np.ndarray, list[bytes]]] = {}

    def rows_of(block: np.ndarray) -> list[bytes]:
        return [r.tobytes() for r in block]

    if "joint_states" in want:
        streams["joint_states"] = (JS, s.stamps + 3000, rows_of(cdr.encode_joint_states(
            s.stamps, names=["motor_joint"], position=s.response.output("motor_angle"),
            velocity=s.velocity, effort=s.effort)))
    if "accel" in want:
        streams["accel"] = (IMU, s.stamps + 4000, rows_of(cdr.encode_imu(
            s.stamps, linear_acceleration=acc, frame_id="arm_accelerometer")))
    if "excitation/signal" in want:
        with_pos = cdr.encode_joint_states(s.stamps, names=["excitation"],
                                           position=np.nan_to_num(s.excitation_index),
                                           effort=s.excitation_value)
        without = cdr.encode_joint_states(s.stamps, names=["excitation"],
                                          effort=s.excitation_value)
        streams["excitation/signal"] = (JS, s.stamps + 1000, [
            (with_pos[i] if inside[i] else without[i]).tobytes() for i in k])
    if "velocity_controller/state" in want:
        streams["velocity_controller/state"] = (JS, s.stamps + 5000, rows_of(
            cdr.encode_joint_states(s.stamps, names=list(STATE_FIELDS), position=s.state)))
    for topic, idx in drop.items():
        typ, times, rows = streams[topic]
        keep = np.ones(len(rows), dtype=bool)
        keep[idx] = False
        streams[topic] = (typ, times[keep], [r for r, m in zip(rows, keep) if m])
    for topic, idx in swap.items():
        rows = streams[topic][2]
        for i in idx:
            rows[i], rows[i + 1] = rows[i + 1], rows[i]
    events: list[tuple[int, str, bytes]] = []
    for topic, (_, times, rows) in streams.items():
        events.extend(zip(times.tolist(), [topic] * len(rows), rows))
    if "excitation/design" in want and design:
        events.append((int(s.stamps[K0]), "excitation/design", cdr.encode_string(s.design_json)))
    if "plant_sim/status" in want:
        events.extend((t, "plant_sim/status", cdr.encode_string(txt)) for t, txt in s.status)
    events.extend((t, topic, data) for topic, _, t, data in extra)
    events.sort(key=lambda e: e[0])
    types = {name: typ for name, (typ, _, _) in streams.items()}
    types.update({"excitation/design": STR, "plant_sim/status": STR})
    types.update({topic: typ for topic, typ, _, _ in extra})
    with BagWriter(path, chunk_size=chunk_size) as w:
        ids = {name: w.add_topic("/" + name, types[name]) for name in {e[1] for e in events}}
        for t, name, data in events:
            w.write(ids[name], int(t) + log_offset, data)
    return path


def parameter_event(node: str, stamp_ns: int, values: dict[str, float]) -> bytes:
    """CDR bytes of an ``rcl_interfaces/msg/ParameterEvent`` changing double parameters."""
    t = TS.types
    msg = t["rcl_interfaces/msg/ParameterEvent"](
        stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        node=node, new_parameters=[],
        changed_parameters=[t["rcl_interfaces/msg/Parameter"](
            name=name, value=t["rcl_interfaces/msg/ParameterValue"](
                type=3, bool_value=False, integer_value=0, double_value=float(v),
                string_value="", byte_array_value=np.zeros(0, np.uint8),
                bool_array_value=np.zeros(0, bool),
                integer_array_value=np.zeros(0, np.int64),
                double_array_value=np.zeros(0), string_array_value=[]))
            for name, v in values.items()],
        deleted_parameters=[])
    return bytes(TS.serialize_cdr(msg, "rcl_interfaces/msg/ParameterEvent"))
