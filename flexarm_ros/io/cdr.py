"""Vectorised CDR codecs for the message types of the flexarm graph (no ROS imports).

ROS 2 serialises messages as plain CDR (XCDR1): a 4-byte encapsulation header (``00 01 00 00``
little endian, ``00 00 00 00`` big endian), then the fields in order, each primitive aligned to
its size *relative to the end of the header*; strings are ``uint32`` length (including the NUL)
plus bytes, sequences ``uint32`` count plus elements (an empty sequence is not aligned).

A topic of the graph repeats one layout over and over: a ``sensor_msgs/JointState`` with one
joint and no frame id is 84 bytes, the joint name and all lengths at the same offsets in every
message. :func:`decode_messages` therefore walks the *first* message of a batch of equal-length
messages in Python to find the offsets of the values and of the structural bytes (lengths,
strings), checks with one NumPy comparison that every other message has the same structural
bytes, and reads the values of all messages at once as strided columns. Messages that differ are
decoded on their own (the same walker), so the result is exact for any input; padding bytes,
which Fast-CDR leaves uninitialised, and trailing bytes after the last field (Fast-CDR's
serialised size over-estimates messages with empty sequences by up to 8 bytes) are ignored.

The encoders build (N, L) byte arrays for whole sample sequences the same way; they produce the
bytes of rosbags' and Fast-CDR's serialisers (with zero padding).

Supported types (``fields`` of the decoded result, N messages)
--------------------------------------------------------------
``sensor_msgs/msg/JointState``
    ``stamp`` (N,) int64 ns, ``frame_id`` list of str, ``name`` tuple of the joint names in
    order of first appearance (J), ``position``, ``velocity``, ``effort`` (N, J) float64, NaN
    where a message does not carry the joint or the array is shorter than its name list.
``sensor_msgs/msg/Imu``
    ``stamp``, ``frame_id``, ``orientation`` (N, 4) (x, y, z, w),
    ``orientation_covariance`` (N, 9),
    ``angular_velocity`` (N, 3) [rad/s], ``angular_velocity_covariance`` (N, 9),
    ``linear_acceleration`` (N, 3) [m/s^2], ``linear_acceleration_covariance`` (N, 9).
``std_msgs/msg/String``
    ``data`` list of str.
``std_msgs/msg/Float64MultiArray``
    ``data`` (N, K) float64 (K = the longest message, NaN-padded), ``length`` (N,) int64,
    ``dim`` the layout dimensions of the first message as (label, size, stride) tuples,
    ``data_offset`` (N,) int64.
``rosgraph_msgs/msg/Clock``
    ``stamp`` (N,) int64 ns (the ``clock`` field).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import BagError

__all__ = [
    "SUPPORTED_TYPES",
    "Decoded",
    "decode_messages",
    "decode_parts",
    "encode_clock",
    "encode_float64_multi_array",
    "encode_imu",
    "encode_joint_states",
    "encode_string",
]

U8Array = NDArray[np.uint8]
_HEADER_LE = b"\x00\x01\x00\x00"
_NS = 1_000_000_000


# --------------------------------------------------------------------------- layout walker
class _Walker:
    """Walk one CDR message; record the structural byte spans and the offsets of the values."""

    __slots__ = ("buf", "end", "little", "pos", "spans")

    def __init__(self, buf: bytes) -> None:
        if len(buf) < 4:
            msg = f"A CDR message must hold at least the 4-byte header, found {len(buf)} bytes."
            raise BagError(msg)
        kind = buf[0:2]
        if kind == b"\x00\x01":
            self.little = True
        elif kind == b"\x00\x00":
            self.little = False
        else:
            msg = (
                f"Unsupported CDR encapsulation {kind.hex()!r}: only plain CDR (XCDR1, "
                "'0001' little or '0000' big endian) is decoded."
            )
            raise BagError(msg)
        self.buf = buf
        self.end = len(buf)
        self.pos = 4
        self.spans: list[tuple[int, int]] = [(0, 2)]

    def _need(self, n: int) -> None:
        if n < 0 or self.pos + n > self.end:
            msg = (
                f"CDR message of {self.end} bytes is truncated: {n} more bytes needed at "
                f"offset {self.pos}."
            )
            raise BagError(msg)

    def align(self, size: int) -> None:
        self.pos += (-(self.pos - 4)) % size

    def u32(self) -> int:
        """Read a structural uint32 (a length or count)."""
        self.align(4)
        self._need(4)
        (value,) = struct.unpack_from("<I" if self.little else ">I", self.buf, self.pos)
        self.spans.append((self.pos, self.pos + 4))
        self.pos += 4
        return int(value)

    def values(self, size: int, count: int) -> int:
        """Skip ``count`` values of ``size`` bytes (aligned); return their offset."""
        if count == 0:
            return self.pos
        self.align(size)
        self._need(size * count)
        offset = self.pos
        self.pos += size * count
        return offset

    def string(self) -> str:
        n = self.u32()
        self._need(n)
        raw = self.buf[self.pos : self.pos + n]
        self.spans.append((self.pos, self.pos + n))
        self.pos += n
        return raw[:-1].decode("utf-8", errors="replace") if n else ""

    def f64_sequence(self) -> tuple[int, int]:
        n = self.u32()
        return self.values(8, n), n

    def header(self) -> tuple[int, str]:
        """``std_msgs/Header``: returns (offset of stamp.sec, frame_id)."""
        stamp = self.values(4, 2)
        return stamp, self.string()


# --------------------------------------------------------------------------- layouts
@dataclass(frozen=True)
class _Layout:
    """Where the values of one message are; ``spans`` must match for a batch to share it."""

    little: bool
    spans: tuple[tuple[int, int], ...]
    stamp: int | None = None
    arrays: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> (offset, count)
    info: dict[str, Any] = field(default_factory=dict)


def _layout_joint_state(buf: bytes) -> _Layout:
    w = _Walker(buf)
    stamp, frame_id = w.header()
    names = tuple(w.string() for _ in range(w.u32()))
    arrays = {key: w.f64_sequence() for key in ("position", "velocity", "effort")}
    return _Layout(w.little, tuple(w.spans), stamp, arrays, {"frame_id": frame_id, "name": names})


_IMU_BLOCKS = (
    ("orientation", 4),
    ("orientation_covariance", 9),
    ("angular_velocity", 3),
    ("angular_velocity_covariance", 9),
    ("linear_acceleration", 3),
    ("linear_acceleration_covariance", 9),
)


def _layout_imu(buf: bytes) -> _Layout:
    w = _Walker(buf)
    stamp, frame_id = w.header()
    arrays = {}
    for key, count in _IMU_BLOCKS:
        arrays[key] = (w.values(8, count), count)
    return _Layout(w.little, tuple(w.spans), stamp, arrays, {"frame_id": frame_id})


def _layout_clock(buf: bytes) -> _Layout:
    w = _Walker(buf)
    return _Layout(w.little, tuple(w.spans), w.values(4, 2))


def _layout_string(buf: bytes) -> _Layout:
    w = _Walker(buf)
    data = w.string()  # walk first: the spans must include the string's bytes
    return _Layout(w.little, tuple(w.spans), None, {}, {"data": data})


def _layout_float64_multi_array(buf: bytes) -> _Layout:
    w = _Walker(buf)
    dims = []
    for _ in range(w.u32()):
        label = w.string()
        size = w.u32()
        stride = w.u32()
        dims.append((label, size, stride))
    data_offset = w.u32()
    arrays = {"data": w.f64_sequence()}
    return _Layout(
        w.little, tuple(w.spans), None, arrays, {"dim": tuple(dims), "data_offset": data_offset}
    )


_LAYOUTS: dict[str, Callable[[bytes], _Layout]] = {
    "sensor_msgs/msg/JointState": _layout_joint_state,
    "sensor_msgs/msg/Imu": _layout_imu,
    "rosgraph_msgs/msg/Clock": _layout_clock,
    "std_msgs/msg/String": _layout_string,
    "std_msgs/msg/Float64MultiArray": _layout_float64_multi_array,
}

#: Message types that :func:`decode_messages` decodes.
SUPPORTED_TYPES: tuple[str, ...] = tuple(sorted(_LAYOUTS))


# --------------------------------------------------------------------------- batch decoding
def _columns(rows: U8Array, offset: int, count: int, little: bool) -> NDArray[np.float64]:
    """float64 values ``rows[:, offset : offset + 8 count]`` → (k, count)."""
    block = np.ascontiguousarray(rows[:, offset : offset + 8 * count])
    return block.view("<f8" if little else ">f8").astype(np.float64, copy=False)


def _stamps(rows: U8Array, offset: int, little: bool) -> NDArray[np.int64]:
    block = np.ascontiguousarray(rows[:, offset : offset + 8])
    sec = block[:, :4].copy().view("<i4" if little else ">i4")[:, 0].astype(np.int64)
    nsec = block[:, 4:].copy().view("<u4" if little else ">u4")[:, 0].astype(np.int64)
    return sec * _NS + nsec


def _split_by_layout(
    msgtype: str, rows: U8Array, index: NDArray[np.int64], invalid: dict[int, str]
) -> list[tuple[_Layout, U8Array, NDArray[np.int64]]]:
    """Partition equal-length rows into groups that share the layout of their first row.

    Rows whose walk fails (truncated or unsupported) are entered in ``invalid`` (index → reason).
    """
    walk = _LAYOUTS[msgtype]
    groups: list[tuple[_Layout, U8Array, NDArray[np.int64]]] = []
    while rows.shape[0]:
        try:
            layout = walk(rows[0].tobytes())
        except BagError as err:
            invalid[int(index[0])] = str(err)
            rows, index = rows[1:], index[1:]
            continue
        cols = np.concatenate([np.arange(a, b) for a, b in layout.spans])
        same = np.all(rows[:, cols] == rows[0, cols], axis=1)
        groups.append((layout, rows[same], index[same]))
        rows, index = rows[~same], index[~same]
    return groups


@dataclass(frozen=True)
class Decoded:
    """Result of :func:`decode_messages`.

    Attributes
    ----------
    fields : dict
        The decoded fields (module docstring), one entry per input message; entries of invalid
        messages hold zeros/NaN/empty strings.
    invalid : dict of int to str
        Index of each message that could not be decoded → the reason.
    """

    fields: dict[str, Any]
    invalid: dict[int, str]


def decode_messages(msgtype: str, rows: U8Array | Sequence[bytes]) -> Decoded:
    """Decode a batch of serialised messages of one supported type.

    Parameters
    ----------
    msgtype : str
        ROS 2 type name, one of :data:`SUPPORTED_TYPES` (e.g. ``'sensor_msgs/msg/JointState'``).
    rows : ndarray of uint8, shape (N, L), or sequence of bytes
        The CDR messages including the 4-byte encapsulation header: a 2-D array when all have
        the same length L, else a sequence of ``bytes`` (grouped by length internally).

    Returns
    -------
    Decoded
        The fields listed in the module docstring, in the order of ``rows``, and the messages
        that could not be decoded (truncated, unsupported encapsulation).

    Raises
    ------
    BagError
        For an unsupported type or a malformed ``rows`` argument.
    """
    if isinstance(rows, np.ndarray):
        index = np.arange(rows.shape[0] if rows.ndim else 0)
    else:
        index = np.arange(len(rows))
    fields, invalid = decode_parts(msgtype, index.size, [(index, rows)])
    return Decoded(fields, invalid)


def decode_parts(
    msgtype: str,
    n: int,
    parts: Sequence[tuple[NDArray[np.int64], U8Array | Sequence[bytes]]],
) -> tuple[dict[str, Any], dict[int, str]]:
    """Decode messages given in parts, each placed at its indices in the result of length n.

    Parameters
    ----------
    msgtype : str
        One of :data:`SUPPORTED_TYPES`.
    n : int
        Number of messages in the result.
    parts : sequence of (indices, rows)
        ``indices`` (k,) int positions in the result; ``rows`` a (k, L) uint8 array or k bytes.

    Returns
    -------
    (dict, dict)
        The fields (as :attr:`Decoded.fields`) and the invalid messages (index → reason).
    """
    if msgtype not in _LAYOUTS:
        msg = f"No fast decoder for message type {msgtype!r}; supported: {SUPPORTED_TYPES!r}."
        raise BagError(msg)
    groups: list[tuple[_Layout, U8Array, NDArray[np.int64]]] = []
    invalid: dict[int, str] = {}
    for index, rows in parts:
        index = np.asarray(index, dtype=np.int64)
        if isinstance(rows, np.ndarray):
            if rows.ndim != 2 or rows.dtype != np.uint8 or rows.shape[0] != index.size:
                msg = (
                    f"Message rows must be a 2-D uint8 array with {index.size} rows, found "
                    f"{rows.dtype} {rows.shape}."
                )
                raise BagError(msg)
            if index.size:
                groups.extend(_split_by_layout(msgtype, rows, index, invalid))
            continue
        if len(rows) != index.size:
            msg = f"Expected {index.size} messages in a part, found {len(rows)}."
            raise BagError(msg)
        lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=index.size)
        for length in np.unique(lengths):
            sel = np.flatnonzero(lengths == length)
            block = np.frombuffer(b"".join(bytes(rows[i]) for i in sel), dtype=np.uint8)
            groups.extend(
                _split_by_layout(msgtype, block.reshape(sel.size, int(length)), index[sel],
                                 invalid)
            )
    return _ASSEMBLERS[msgtype](n, groups), invalid


def _objects(n: int, groups: list, key: str) -> list[str]:
    values = np.full(n, "", dtype=object)
    for layout, _, index in groups:
        values[index] = layout.info[key]
    return values.tolist()


def _assemble_joint_state(n: int, groups: list) -> dict[str, Any]:
    names: list[str] = []
    for layout, _, _ in sorted(groups, key=lambda g: int(g[2].min()) if g[2].size else 0):
        names.extend(nm for nm in layout.info["name"] if nm not in names)
    j = len(names)
    out: dict[str, Any] = {
        "stamp": np.zeros(n, dtype=np.int64),
        "frame_id": _objects(n, groups, "frame_id"),
        "name": tuple(names),
    }
    for key in ("position", "velocity", "effort"):
        out[key] = np.full((n, j), np.nan)
    for layout, rows, index in groups:
        out["stamp"][index] = _stamps(rows, layout.stamp, layout.little)
        cols = [names.index(nm) for nm in layout.info["name"]]
        for key in ("position", "velocity", "effort"):
            offset, count = layout.arrays[key]
            k = min(count, len(cols))
            if k:
                values = _columns(rows, offset, k, layout.little)
                out[key][np.ix_(index, cols[:k])] = values
    return out


def _assemble_imu(n: int, groups: list) -> dict[str, Any]:
    out: dict[str, Any] = {
        "stamp": np.zeros(n, dtype=np.int64),
        "frame_id": _objects(n, groups, "frame_id"),
    }
    for key, count in _IMU_BLOCKS:
        out[key] = np.zeros((n, count))
    for layout, rows, index in groups:
        out["stamp"][index] = _stamps(rows, layout.stamp, layout.little)
        for key, count in _IMU_BLOCKS:
            out[key][index] = _columns(rows, layout.arrays[key][0], count, layout.little)
    return out


def _assemble_clock(n: int, groups: list) -> dict[str, Any]:
    stamp = np.zeros(n, dtype=np.int64)
    for layout, rows, index in groups:
        stamp[index] = _stamps(rows, layout.stamp, layout.little)
    return {"stamp": stamp}


def _assemble_string(n: int, groups: list) -> dict[str, Any]:
    return {"data": _objects(n, groups, "data")}


def _assemble_float64_multi_array(n: int, groups: list) -> dict[str, Any]:
    width = max((layout.arrays["data"][1] for layout, _, _ in groups), default=0)
    data = np.full((n, width), np.nan)
    length = np.zeros(n, dtype=np.int64)
    data_offset = np.zeros(n, dtype=np.int64)
    dim: tuple = ()
    first = n
    for layout, rows, index in groups:
        offset, count = layout.arrays["data"]
        if count:
            data[index, :count] = _columns(rows, offset, count, layout.little)
        length[index] = count
        data_offset[index] = layout.info["data_offset"]
        if index.size and int(index[0]) < first:
            first, dim = int(index[0]), layout.info["dim"]
    return {"data": data, "length": length, "dim": dim, "data_offset": data_offset}


_ASSEMBLERS: dict[str, Callable[[int, list], dict[str, Any]]] = {
    "sensor_msgs/msg/JointState": _assemble_joint_state,
    "sensor_msgs/msg/Imu": _assemble_imu,
    "rosgraph_msgs/msg/Clock": _assemble_clock,
    "std_msgs/msg/String": _assemble_string,
    "std_msgs/msg/Float64MultiArray": _assemble_float64_multi_array,
}


# --------------------------------------------------------------------------- encoders
class _Builder:
    """Build the little-endian CDR template of one message; remember where values go."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER_LE)

    def align(self, size: int) -> None:
        self.buf.extend(b"\x00" * ((-(len(self.buf) - 4)) % size))

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf.extend(struct.pack("<I", value))

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\x00"
        self.u32(len(raw))
        self.buf.extend(raw)

    def slot(self, size: int, count: int) -> int:
        """Reserve ``count`` zeroed values of ``size`` bytes; return their offset."""
        if count == 0:
            return len(self.buf)
        self.align(size)
        offset = len(self.buf)
        self.buf.extend(b"\x00" * (size * count))
        return offset

    def rows(self, n: int) -> U8Array:
        return np.tile(np.frombuffer(bytes(self.buf), dtype=np.uint8), (n, 1))


def _as_stamps(stamp_ns: ArrayLike, what: str) -> NDArray[np.int64]:
    s = np.asarray(stamp_ns)
    if s.ndim != 1 or not np.issubdtype(s.dtype, np.integer):
        msg = f"{what} must be a 1-D integer array of nanoseconds, found {s.dtype} {s.shape}."
        raise BagError(msg)
    s = s.astype(np.int64)
    if s.size and (s.min() < 0 or s.max() >= (2**31) * _NS):
        msg = f"{what} must lie in [0, 2**31) s, found {s.min()!r} .. {s.max()!r} ns."
        raise BagError(msg)
    return s


def _put_stamps(rows: U8Array, offset: int, stamp: NDArray[np.int64]) -> None:
    sec, nsec = np.divmod(stamp, _NS)
    rows[:, offset : offset + 4] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, offset + 4 : offset + 8] = nsec.astype("<u4").view(np.uint8).reshape(-1, 4)


def _put_f64(rows: U8Array, offset: int, values: NDArray[np.float64]) -> None:
    k = values.shape[1]
    rows[:, offset : offset + 8 * k] = (
        np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(-1, 8 * k)
    )


def _as_matrix(values: ArrayLike | None, n: int, width: int, what: str) -> NDArray[np.float64]:
    if values is None:
        return np.zeros((n, 0))
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1 and width == 1:
        v = v[:, None]
    if v.shape != (n, width):
        msg = f"{what} expected shape ({n}, {width}) but found {np.shape(values)}."
        raise BagError(msg)
    return v


def encode_joint_states(
    stamp_ns: ArrayLike,
    *,
    names: Sequence[str],
    position: ArrayLike | None = None,
    velocity: ArrayLike | None = None,
    effort: ArrayLike | None = None,
    frame_id: str = "",
) -> U8Array:
    """Serialise N ``sensor_msgs/JointState`` messages at once.

    Parameters
    ----------
    stamp_ns : array_like of int, shape (N,)
        Header stamps [ns].
    names : sequence of str
        Joint names (J).
    position, velocity, effort : array_like, shape (N, J) or (N,) for J = 1, optional
        Values [rad], [rad/s], [N m]; an omitted array is sent empty.
    frame_id : str
        Header frame id.

    Returns
    -------
    ndarray of uint8, shape (N, L)
        One CDR message per row.
    """
    stamp = _as_stamps(stamp_ns, "stamp_ns")
    n, j = stamp.size, len(names)
    arrays = {
        "position": _as_matrix(position, n, j, "position"),
        "velocity": _as_matrix(velocity, n, j, "velocity"),
        "effort": _as_matrix(effort, n, j, "effort"),
    }
    b = _Builder()
    stamp_at = b.slot(4, 2)
    b.string(frame_id)
    b.u32(j)
    for nm in names:
        b.string(nm)
    offsets = {}
    for key, values in arrays.items():
        b.u32(values.shape[1])
        offsets[key] = b.slot(8, values.shape[1])
    rows = b.rows(n)
    _put_stamps(rows, stamp_at, stamp)
    for key, values in arrays.items():
        if values.shape[1]:
            _put_f64(rows, offsets[key], values)
    return rows


def encode_imu(
    stamp_ns: ArrayLike,
    *,
    linear_acceleration: ArrayLike,
    angular_velocity: ArrayLike | None = None,
    orientation: ArrayLike | None = None,
    linear_acceleration_covariance: ArrayLike | None = None,
    frame_id: str = "",
) -> U8Array:
    """Serialise N ``sensor_msgs/Imu`` messages at once.

    Parameters
    ----------
    stamp_ns : array_like of int, shape (N,)
        Header stamps [ns].
    linear_acceleration : array_like, shape (N, 3)
        Accelerations [m/s^2].
    angular_velocity : array_like, shape (N, 3), optional
        Angular velocities [rad/s]; when omitted the field is zero and its covariance[0] = -1
        (REP 145: "not provided").
    orientation : array_like, shape (N, 4), optional
        Quaternions (x, y, z, w); when omitted zero with covariance[0] = -1.
    linear_acceleration_covariance : array_like, shape (9,) or (N, 9), optional
        Row-major covariance [(m/s^2)^2]; zero ("unknown") by default.
    frame_id : str
        Header frame id.

    Returns
    -------
    ndarray of uint8, shape (N, L)
    """
    stamp = _as_stamps(stamp_ns, "stamp_ns")
    n = stamp.size
    values = {
        "linear_acceleration": _as_matrix(linear_acceleration, n, 3, "linear_acceleration"),
        "angular_velocity": _as_matrix(
            np.zeros((n, 3)) if angular_velocity is None else angular_velocity,
            n, 3, "angular_velocity",
        ),
        "orientation": _as_matrix(
            np.zeros((n, 4)) if orientation is None else orientation, n, 4, "orientation"
        ),
        "orientation_covariance": np.zeros((n, 9)),
        "angular_velocity_covariance": np.zeros((n, 9)),
        "linear_acceleration_covariance": np.zeros((n, 9)),
    }
    if orientation is None:
        values["orientation_covariance"][:, 0] = -1.0
    if angular_velocity is None:
        values["angular_velocity_covariance"][:, 0] = -1.0
    if linear_acceleration_covariance is not None:
        cov = np.asarray(linear_acceleration_covariance, dtype=float)
        values["linear_acceleration_covariance"][:] = _as_matrix(
            np.broadcast_to(cov, (n, 9)), n, 9, "linear_acceleration_covariance"
        )
    b = _Builder()
    stamp_at = b.slot(4, 2)
    b.string(frame_id)
    block = b.slot(8, 37)
    rows = b.rows(n)
    _put_stamps(rows, stamp_at, stamp)
    offset = block
    for key, count in _IMU_BLOCKS:
        _put_f64(rows, offset, values[key])
        offset += 8 * count
    return rows


def encode_clock(stamp_ns: ArrayLike) -> U8Array:
    """Serialise N ``rosgraph_msgs/Clock`` messages; ``stamp_ns`` (N,) [ns] → (N, 12) uint8."""
    stamp = _as_stamps(stamp_ns, "stamp_ns")
    b = _Builder()
    at = b.slot(4, 2)
    rows = b.rows(stamp.size)
    _put_stamps(rows, at, stamp)
    return rows


def encode_string(text: str) -> bytes:
    """Serialise one ``std_msgs/String``."""
    b = _Builder()
    b.string(text)
    return bytes(b.buf)


def encode_float64_multi_array(
    data: ArrayLike, *, labels: Sequence[str] = (), data_offset: int = 0
) -> U8Array:
    """Serialise N ``std_msgs/Float64MultiArray`` messages of K values each.

    Parameters
    ----------
    data : array_like, shape (N, K)
        One row per message.
    labels : sequence of str
        Optional: one layout dimension per label; the first has size K (stride K), others 1.
    data_offset : int
        ``layout.data_offset``.

    Returns
    -------
    ndarray of uint8, shape (N, L)
    """
    values = np.asarray(data, dtype=np.float64)
    if values.ndim != 2:
        msg = f"data expected shape (N, K) but found {values.shape}."
        raise BagError(msg)
    n, k = values.shape
    b = _Builder()
    b.u32(len(labels))
    for i, label in enumerate(labels):
        b.string(label)
        b.u32(k if i == 0 else 1)
        b.u32(k if i == 0 else 1)
    b.u32(data_offset)
    b.u32(k)
    at = b.slot(8, k)
    rows = b.rows(n)
    if k:
        _put_f64(rows, at, values)
    return rows
