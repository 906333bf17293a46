"""rosbag2 bags: a crash-safe writer, a fast reader with a data-quality report, and recovery.

No ROS imports: rosbags provides the message definitions (Jazzy typestore) and the QoS
records, the ``mcap`` library writes MCAP files, :mod:`sqlite3` the ``.db3`` storage, and
:mod:`flexarm_ros.io.cdr` decodes the fixed-layout messages of the graph with NumPy.

Bag layout (rosbag2, metadata version 9 as written by ``ros2 bag record`` on Jazzy)
----------------------------------------------------------------------------------
A directory ``NAME/`` with ``metadata.yaml`` and one or more storage files ``NAME_0.mcap``,
``NAME_1.mcap`` … (or ``.db3``), one per split. MCAP files use the ``ros2`` profile: schemas
``ros2msg`` with the full message definition (dependencies after ``=====`` separators), channels
``cdr`` with the metadata ``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01), and a
``rosbag2`` metadata record holding the bag information.

Crash safety
------------
:meth:`BagWriter.flush` makes every message written so far durable against the death of the
process and leaves a bag that opens as it stands: MCAP finishes the open chunk, writes it with
its message indexes and a live summary section and footer behind them (the file ends in a valid
footer at every instant, see :class:`_McapFile`); sqlite3 commits (WAL journal); and an interim
``metadata.yaml`` (marked ``custom_data: {flexarm_ros.writer: recording}``) lists the files and
counts flushed so far. So rosbags and ``ros2 bag`` read a killed bag up to its last flush without
any repair. The recorder node flushes every ``flush_period`` (0.1 s by default). :func:`recover`
(``flexarm bag recover BAG``) turns such a bag into a closed one: it scans each MCAP file
linearly up to the end of its data, cuts off an incomplete record and the live tail, appends the
summary section and footer, and rebuilds ``metadata.yaml`` (also for a bag whose
``metadata.yaml`` is missing, e.g. from another writer). :func:`read_bag` calls it
automatically. Messages written after the last flush are lost. While a writer has a storage file
open it holds an exclusive ``flock`` on it, so that recovery never touches a bag that is still
being recorded (the reader then reads what was flushed, without repairing).

Reading
-------
:func:`read_bag` returns per topic the log times, publish times and header stamps (int64 ns) and
the decoded fields as NumPy arrays (see :mod:`flexarm_ros.io.cdr`); other types are decoded with
rosbags (``fields['messages']``). MCAP files are always read by a linear scan of the data
section (summary or not), so a bag from any writer (``ros2 bag record``, rosbags, the ``mcap``
library) and a bare ``.mcap`` file read the same way. The report lists what is missing or odd:
missing or empty topics, truncated files, message-count mismatches, undecodable messages, header
stamps out of order or repeated, and gaps (stamp steps above 1.5 times the median step).
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import json
import math
import os
import re
import sqlite3
import struct
import sys
import time
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from numpy.typing import ArrayLike, NDArray
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from flexarm_ros.errors import BagError
from flexarm_ros.io import cdr

__all__ = [
    "BAG_VERSION",
    "RELIABLE_QOS",
    "SENSOR_QOS",
    "BagData",
    "BagIssue",
    "BagWriter",
    "WRITER_STATE_KEY",
    "TopicData",
    "find_msgdef",
    "make_qos",
    "read_bag",
    "recover",
    "recover_with_notes",
]

#: rosbag2 metadata version written (Jazzy).
BAG_VERSION = 9
Storage = Literal["mcap", "sqlite3"]
Compression = Literal["none", "zstd", "lz4"]
IssueKind = Literal[
    "missing_topic",
    "empty_topic",
    "missing_file",
    "truncated",
    "recovered",
    "recording",
    "count_mismatch",
    "corrupt",
    "undecodable",
    "unknown_type",
    "log_time_order",
    "out_of_order",
    "duplicate_stamps",
    "gaps",
]
Int64Array = NDArray[np.int64]

_NS = 1_000_000_000
_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE as rosbag2 writes it
#: ``custom_data`` key of ``metadata.yaml`` that marks a bag whose writer has not closed it.
WRITER_STATE_KEY = "flexarm_ros.writer"
_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END = 7, 0x0C, 0x0F
_REC = struct.Struct("<BQ")
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
_FOOTER_SIZE = 9 + 20 + 8  # footer record + closing magic
_PAGE = 4096
_LIVE_GUARD = 64  # zero bytes between the data and the live summary slots
_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_STAMPED = ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu", "rosgraph_msgs/msg/Clock")


# ============================================================================ QoS and types
def make_qos(
    *, reliable: bool, depth: int = 10, transient_local: bool = False, keep_all: bool = False
) -> Qos:
    """An offered QoS profile as recorded in a bag (rosbags :class:`~rosbags.interfaces.Qos`).

    Parameters
    ----------
    reliable : bool
        Reliable (True) or best effort (False).
    depth : int
        History depth.
    transient_local : bool
        Transient-local durability (latched) instead of volatile.
    keep_all : bool
        Keep-all history instead of keep-last.

    Returns
    -------
    Qos
        Deadline, lifespan and liveliness lease infinite, liveliness automatic.
    """
    return Qos(
        QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        int(depth),
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        _INFINITE,
        _INFINITE,
        QosLiveliness.AUTOMATIC,
        _INFINITE,
        False,  # noqa: FBT003 - positional NamedTuple field avoid_ros_namespace_conventions
    )


#: ``qos_profile_sensor_data``: best effort, keep last 5, volatile.
SENSOR_QOS = make_qos(reliable=False, depth=5)
#: Reliable, keep last 10, volatile (the default profile).
RELIABLE_QOS = make_qos(reliable=True, depth=10)


@functools.cache
def _jazzy() -> Any:  # noqa: ANN401 - rosbags Typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _qos_yaml(qos: Sequence[Qos]) -> str:
    """offered_qos_profiles as the YAML string of MCAP channel metadata / sqlite3 topics."""
    if not qos:
        return ""
    dumped = dump_qos_v9(list(qos))
    return yaml.safe_dump(dumped, default_flow_style=False, sort_keys=False).strip()


def _parse_qos_yaml(text: Any) -> list[dict[str, Any]]:  # noqa: ANN401 - YAML content
    if isinstance(text, list):
        return text
    if not text:
        return []
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}


def _share_dirs(extra: Iterable[str | Path] = ()) -> list[Path]:
    dirs = [Path(p) for p in extra]
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / "share")
    dirs.append(Path(sys.prefix) / "share")
    return dirs


def find_msgdef(
    msgtype: str, *, search_paths: Iterable[str | Path] = ()
) -> tuple[str, str]:
    """Message definition and RIHS01 hash of a ROS 2 message type.

    Looks the type up in rosbags' Jazzy typestore, else reads ``share/<pkg>/msg/<Type>.msg``
    (and its dependencies) from ``search_paths``, ``AMENT_PREFIX_PATH`` and the interpreter's
    prefix, the way installed interface packages ship them.

    Parameters
    ----------
    msgtype : str
        Type name such as ``'sensor_msgs/msg/JointState'``.
    search_paths : iterable of path
        Additional ``share`` directories to search first.

    Returns
    -------
    (str, str)
        The concatenated ``ros2msg`` definition (as ``ros2 bag record`` embeds it) and the
        ``RIHS01_…`` type hash.

    Raises
    ------
    BagError
        If the type or one of its dependencies is found nowhere.
    """
    store = _jazzy()
    if msgtype in store.fielddefs:
        text, _ = store.generate_msgdef(msgtype, ros_version=2)
        return text, store.hash_rihs01(msgtype)
    store = get_typestore(Stores.ROS2_JAZZY)  # a private copy: registering mutates it
    dirs = _share_dirs(search_paths)
    pending = [msgtype]
    while pending:
        name = pending.pop()
        if name in store.fielddefs:
            continue
        pkg, _, base = name.partition("/msg/")
        path = next((d / pkg / "msg" / f"{base}.msg" for d in dirs
                     if (d / pkg / "msg" / f"{base}.msg").is_file()), None)
        if path is None:
            msg = (
                f"Message type {name!r} is neither in the Jazzy typestore nor installed as "
                f"share/{pkg}/msg/{base}.msg under {[str(d) for d in dirs]!r}."
            )
            raise BagError(msg)
        text = path.read_text(encoding="utf-8")
        store.register(get_types_from_msg(text, name))
        for line in text.splitlines():
            token = line.split("#", 1)[0].split()
            if len(token) < 2 or "=" in token[1]:
                continue
            typ = re.sub(r"(\[.*\]|<=\d+)$", "", token[0])
            if typ in _PRIMITIVES or typ.startswith(("string<", "wstring<")):
                continue
            if typ == "Header":
                typ = "std_msgs/Header"
            if "/" not in typ:
                typ = f"{pkg}/{typ}"
            dep = typ if "/msg/" in typ else typ.replace("/", "/msg/", 1)
            if dep not in store.fielddefs:
                pending.append(dep)
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)


# ============================================================================ storage writers
def _lock(fh: Any) -> None:  # noqa: ANN401 - a file object
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as err:
        msg = f"Storage file {fh.name!r} is locked by another writer."
        raise BagError(msg) from err


def _in_use(path: Path) -> bool:
    """True if a live writer holds the lock of storage file ``path``."""
    try:
        with path.open("rb") as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


@dataclass
class _Topic:
    id: int
    name: str
    msgtype: str
    msgdef: str
    rihs01: str
    qos: tuple[Qos, ...]
    count: int = 0  # in the current file
    total: int = 0


def _rec(opcode: int, body: bytes | bytearray) -> bytes:
    return _REC.pack(opcode, len(body)) + bytes(body)


def _pstr(text: str) -> bytes:
    raw = text.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _pmap(values: Mapping[str, str]) -> bytes:
    body = b"".join(_pstr(k) + _pstr(v) for k, v in sorted(values.items()))
    return struct.pack("<I", len(body)) + body


class _McapFile:
    """One MCAP storage file (``ros2`` profile), written record by record.

    The per-message path appends one packed record to a ``bytearray`` chunk (about 1.5 µs per
    message here, against about 25 µs through ``mcap.writer.Writer.add_message``, which matters
    for a recorder at 15 000 messages/s on two cores). Schemas and channels are written as
    records of the data section, outside chunks; each chunk is followed by its message
    indexes; :func:`_summary_bytes` builds the summary section with ``mcap.records``.

    Live summary (crash safety)
    ---------------------------
    Every :meth:`flush` leaves a complete MCAP file behind, so that a reader that needs the
    summary and footer (rosbags, ``ros2 bag``) opens a bag whose writer was killed, up to the
    last flush, without :func:`recover`. While the file is open its layout is::

        magic, header, data records (contiguous) | zeros | slot A | slot B | footer + magic

    The file end is a fixed, page-aligned offset (``eof``) that holds the footer. Data records
    are written below the zero gap; each flush writes DataEnd + summary section of everything
    flushed so far into the slot not in use, then rewrites the 37-byte footer so that its
    summary offset points to that slot. The footer never straddles a page, so the kernel
    writes it whole or not at all (a fatal signal is only acted on between pages): at every
    instant the file ends in a valid footer pointing to a complete summary. When the data
    would reach the slots, the file grows: the footer is first written at the new end (still
    pointing to the committed summary), then the committed state is summarised into a slot at
    the new end, and only then may data overwrite the old slots. Readers that walk the data
    section (:func:`_scan_mcap`) stop at the zero gap. :meth:`close` cuts the file at the end
    of its data and writes the final metadata record, summary and footer there, so a finished
    file has no gap and no stale summaries (a kill during close leaves a file for
    :func:`recover`).
    """

    suffix = ".mcap"

    def __init__(self, path: Path, compression: Compression, chunk_size: int) -> None:
        self.path = path
        self.fh = path.open("xb", buffering=0)
        _lock(self.fh)
        self.fd = self.fh.fileno()
        self.compression = "" if compression == "none" else compression
        self.chunk_size = chunk_size
        self.data_pos = 0  # end of the data records
        self.eof = 0  # live layout: offset of the file end (0: no live summary written yet)
        self.slot_size = 0
        self.slot = 0  # the slot the next live summary goes to
        self.footer = b""  # the footer in force (live layout)
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.schema_of: dict[str, int] = {}
        self.channels: dict[int, tuple[str, int, str, dict[str, str]]] = {}
        self.counts: dict[int, int] = {}
        self.t_min: dict[int, int] = {}
        self.t_max: dict[int, int] = {}
        self.chunks: list[_ChunkInfo] = []
        self.chunk_indexes = bytearray()  # their ChunkIndex records, for the summaries
        self.metadata: list[tuple[int, int, str]] = []
        self._append(_MAGIC + _rec(_OP_HEADER, _pstr("ros2") + _pstr("flexarm_ros BagWriter")))
        self._reset_chunk()

    # ------------------------------------------------------------------ raw writes
    def _pwrite(self, data: bytes | bytearray | memoryview, offset: int) -> None:
        view = memoryview(data)
        while view.nbytes:
            done = os.pwrite(self.fd, view, offset)
            view, offset = view[done:], offset + done

    def _tail_start(self) -> int:
        """Lowest offset that data records may not reach (the guard below the slots)."""
        return self.eof - _FOOTER_SIZE - 2 * self.slot_size - _LIVE_GUARD

    def _append(self, data: bytes | bytearray) -> int:
        """Write data records at the end of the data section; returns their offset."""
        start = self.data_pos
        if self.eof and start + len(data) > self._tail_start():
            self._grow(start + len(data), self.slot_size)
        self._pwrite(data, start)
        self.data_pos = start + len(data)
        return start

    def _summary(self, base: int, metadata: Sequence[tuple[int, int, str]]) -> bytes:
        """DataEnd, summary section, footer and magic as they would stand at offset ``base``."""
        return _summary_bytes(base, self.schemas, self.channels, self.chunks, self.counts,
                              self.t_min, self.t_max, metadata, self.chunk_indexes)

    def _slot_offset(self, slot: int) -> int:
        return self.eof - _FOOTER_SIZE - (2 - slot) * self.slot_size

    def _commit(self) -> None:
        """Summarise everything written into the free slot, then point the footer to it."""
        while True:
            offset = self._slot_offset(self.slot) if self.eof else 0
            blob = self._summary(offset, self.metadata)
            if self.eof and len(blob) - _FOOTER_SIZE <= self.slot_size:
                break
            self._grow(self.data_pos, len(blob))
        self._pwrite(blob[:-_FOOTER_SIZE], offset)
        self.footer = blob[-_FOOTER_SIZE:]
        self._pwrite(self.footer, self.eof - _FOOTER_SIZE)
        self.slot ^= 1

    def _grow(self, data_end: int, summary_size: int) -> None:
        """Move the live tail up so that data up to ``data_end`` and a summary of
        ``summary_size`` bytes fit below it."""
        slot = max(self.slot_size, -(-2 * (summary_size + 4096) // _PAGE) * _PAGE)
        room = max(2 * self.chunk_size, data_end)  # geometric growth of the data area
        eof = -(-(data_end + room + _LIVE_GUARD + 2 * slot + _FOOTER_SIZE) // _PAGE) * _PAGE
        committed = bool(self.footer)
        old_tail, old_eof = (self._tail_start(), self.eof) if self.eof else (0, 0)
        if committed:
            # 1. the footer at the new end, still pointing to the committed summary (which lies
            #    below the new end and is not touched until step 2 has replaced it)
            self._pwrite(self.footer, eof - _FOOTER_SIZE)
        self.eof, self.slot_size, self.slot = eof, slot, 0
        if committed:
            # 2. the committed state summarised into a slot at the new end; from now on data
            #    may overwrite the old slots
            self._commit()
        if old_eof:
            # 3. the old slots and footer zeroed: the data section stays followed by zeros, so
            #    a linear scan of a killed file stops at the end of the data
            self._pwrite(bytes(old_eof - old_tail), old_tail)

    # ------------------------------------------------------------------ records
    def _reset_chunk(self) -> None:
        self.chunk = bytearray()
        self.index: dict[int, list[int]] = {}
        self.c_min = 2**63 - 1
        self.c_max = 0

    def add_topic(self, topic: _Topic) -> None:
        if topic.msgtype not in self.schema_of:
            sid = len(self.schemas) + 1
            self.schema_of[topic.msgtype] = sid
            self.schemas[sid] = (topic.msgtype, "ros2msg", topic.msgdef.encode("utf-8"))
            data = self.schemas[sid][2]
            self._append(_rec(_OP_SCHEMA, struct.pack("<H", sid) + _pstr(topic.msgtype)
                              + _pstr("ros2msg") + struct.pack("<I", len(data)) + data))
        sid = self.schema_of[topic.msgtype]
        meta = {"offered_qos_profiles": _qos_yaml(topic.qos), "topic_type_hash": topic.rihs01}
        self.channels[topic.id] = (topic.name, sid, "cdr", meta)
        self.counts[topic.id] = 0
        self._append(_rec(_OP_CHANNEL, struct.pack("<HH", topic.id, sid) + _pstr(topic.name)
                          + _pstr("cdr") + _pmap(meta)))

    def write(self, topic: _Topic, log_time: int, data: bytes, publish_time: int) -> None:
        chunk = self.chunk
        cid = topic.id
        offset = len(chunk)
        chunk += _MSG.pack(_OP_MESSAGE, 22 + len(data), cid, topic.count & 0xFFFFFFFF,
                           log_time, publish_time)
        chunk += data
        entry = self.index.get(cid)
        if entry is None:
            entry = self.index[cid] = []
        entry.append(log_time)
        entry.append(offset)
        self.c_min = min(self.c_min, log_time)
        self.c_max = max(self.c_max, log_time)
        if len(chunk) >= self.chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        if not self.index:
            return
        raw = bytes(self.chunk)
        packed = raw
        if self.compression == "zstd":
            import zstandard  # noqa: PLC0415

            packed = zstandard.ZstdCompressor().compress(raw)
        elif self.compression == "lz4":
            import lz4.frame  # noqa: PLC0415

            packed = lz4.frame.compress(raw)
        body = (struct.pack("<QQQI", self.c_min, self.c_max, len(raw), zlib.crc32(raw))
                + _pstr(self.compression) + struct.pack("<Q", len(packed)))
        out = bytearray(_REC.pack(_OP_CHUNK, len(body) + len(packed)))
        out += body
        out += packed
        chunk_length = len(out)
        index_offsets: dict[int, int] = {}
        stats: list[tuple[int, int, int, int]] = []
        for cid, pairs in self.index.items():
            index_offsets[cid] = len(out)
            arr = np.asarray(pairs, dtype=np.uint64)
            out += _rec(_OP_MESSAGE_INDEX, struct.pack("<HI", cid, arr.nbytes)
                        + arr.astype("<u8").tobytes())
            times = arr[0::2].astype(np.int64)
            stats.append((cid, arr.size // 2, int(times.min()), int(times.max())))
        start = self._append(out)
        info = _ChunkInfo(start, chunk_length, self.c_min, self.c_max,
                          self.compression, len(packed), len(raw))
        info.index_offsets = {cid: start + at for cid, at in index_offsets.items()}
        info.index_length = len(out) - chunk_length
        for cid, n, lo, hi in stats:
            self.counts[cid] = self.counts.get(cid, 0) + n
            self.t_min[cid] = min(self.t_min.get(cid, lo), lo)
            self.t_max[cid] = max(self.t_max.get(cid, hi), hi)
        self.chunks.append(info)
        self.chunk_indexes += _chunk_index(info)
        self._reset_chunk()

    def stats(self) -> list[tuple[int, int, int]]:
        """(count, first, last log time) per channel, the open chunk included."""
        self._finish_chunk()
        return [(n, self.t_min[c], self.t_max[c]) for c, n in self.counts.items() if n]

    def flush(self, *, fsync: bool) -> None:
        self._finish_chunk()
        self._commit()
        if fsync:
            os.fsync(self.fd)

    def close(self, metadata_text: str) -> None:
        self._finish_chunk()
        # the live tail (zero gap, slots, footer) is cut off: the finished file ends in its
        # data, the metadata record, the summary and the footer
        self.fh.truncate(self.data_pos)
        self.eof = 0
        start = self._append(_rec(_OP_METADATA, _pstr("rosbag2")
                                  + _pmap({"serialized_metadata": metadata_text})))
        self.metadata.append((start, self.data_pos - start, "rosbag2"))
        self._pwrite(self._summary(self.data_pos, self.metadata), self.data_pos)
        os.fsync(self.fd)
        self.fh.close()


class _Sqlite3File:
    """One rosbag2 sqlite3 storage file (schema version 4, as Iron/Jazzy write it)."""

    suffix = ".db3"
    DDL = """
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
    CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
      metadata TEXT NOT NULL);
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
      serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
      type_description_hash TEXT NOT NULL);
    CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
      encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL,
      type_description_hash TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
      timestamp INTEGER NOT NULL, data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    INSERT INTO schema(schema_version, ros_distro) VALUES (4, 'jazzy');
    """

    def __init__(self, path: Path, compression: Compression, chunk_size: int) -> None:
        del chunk_size
        if compression != "none":
            msg = f"The sqlite3 storage does not compress; compression={compression!r}."
            raise BagError(msg)
        self.path = path
        self.fh = path.open("xb")  # the lock holder (sqlite uses POSIX locks, not flock)
        _lock(self.fh)
        self.conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
        self.conn.execute("PRAGMA journal_mode=WAL")
        self.conn.execute("PRAGMA synchronous=NORMAL")
        self.conn.executescript(self.DDL)
        self.types: set[str] = set()
        self.conn.execute("BEGIN")

    def add_topic(self, topic: _Topic) -> None:
        if topic.msgtype not in self.types:
            self.types.add(topic.msgtype)
            self.conn.execute(
                "INSERT INTO message_definitions (topic_type, encoding, "
                "encoded_message_definition, type_description_hash) VALUES (?, ?, ?, ?)",
                (topic.msgtype, "ros2msg", topic.msgdef, topic.rihs01),
            )
        self.conn.execute(
            "INSERT INTO topics VALUES (?, ?, ?, ?, ?, ?)",
            (topic.id, topic.name, topic.msgtype, "cdr", _qos_yaml(topic.qos), topic.rihs01),
        )

    def write(self, topic: _Topic, log_time: int, data: bytes, publish_time: int) -> None:
        del publish_time
        self.conn.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
            (topic.id, log_time, data),
        )

    def stats(self) -> list[tuple[int, int, int]]:
        """(count, first, last log time) per topic."""
        return [(int(n), int(lo), int(hi)) for n, lo, hi in self.conn.execute(
            "SELECT COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id")]

    def flush(self, *, fsync: bool) -> None:
        self.conn.execute("COMMIT")
        # Copy the committed WAL frames into the database file: rosbags opens .db3 files with
        # ``immutable=1``, which ignores the WAL, so without this a killed bag has no tables
        # for it. (SQLite itself and ``ros2 bag`` read the WAL; a kill during the checkpoint
        # can leave the database file mid-copy for an immutable reader: `flexarm bag recover`.)
        self.conn.execute("PRAGMA wal_checkpoint(FULL)" if fsync else
                          "PRAGMA wal_checkpoint(PASSIVE)")
        self.conn.execute("BEGIN")

    def close(self, metadata_text: str) -> None:
        self.conn.execute(
            "INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)",
            (BAG_VERSION, metadata_text),
        )
        self.conn.execute("COMMIT")
        self.conn.execute("PRAGMA journal_mode=DELETE")
        self.conn.close()
        self.fh.close()


# ============================================================================ metadata.yaml
@dataclass
class _FileStats:
    path: str
    start: int = 2**63 - 1
    end: int = 0
    count: int = 0

    def add(self, t_min: int, t_max: int, count: int) -> None:
        if count:
            self.start = min(self.start, t_min)
            self.end = max(self.end, t_max)
            self.count += count


def _bag_info(
    *,
    storage: str,
    files: Sequence[_FileStats],
    topics: Sequence[tuple[str, str, Sequence[Qos] | list[dict[str, Any]], str, int]],
    compression: str = "",
    custom_data: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (metadata version 9)."""
    counted = [f for f in files if f.count]
    start = min((f.start for f in counted), default=0)
    end = max((f.end for f in counted), default=0)

    def qos_list(q: Sequence[Qos] | list[dict[str, Any]]) -> list[dict[str, Any]]:
        if q and isinstance(q[0], dict):
            return list(q)  # type: ignore[arg-type]
        return dump_qos_v9(list(q))  # type: ignore[arg-type]

    return {
        "version": BAG_VERSION,
        "storage_identifier": storage,
        "duration": {"nanoseconds": max(0, end - start)},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(f.count for f in files),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": name,
                    "type": msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": qos_list(qos),
                    "type_description_hash": rihs01,
                },
                "message_count": count,
            }
            for name, msgtype, qos, rihs01, count in topics
        ],
        "compression_format": compression,
        "compression_mode": "" if not compression else "message",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start if f.count else 0},
                "duration": {"nanoseconds": max(0, f.end - f.start) if f.count else 0},
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": dict(custom_data or {}),
        "ros_distro": "jazzy",
    }


def _write_metadata(directory: Path, info: dict[str, Any]) -> Path:
    path = directory / "metadata.yaml"
    tmp = directory / "metadata.yaml.tmp"
    text = yaml.dump(  # the C emitter: metadata.yaml is rewritten at every flush
        {"rosbag2_bagfile_information": info}, Dumper=_YAML_DUMPER, default_flow_style=False,
        sort_keys=False,
    )
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


def _info_text(info: dict[str, Any]) -> str:
    return yaml.safe_dump(info, default_flow_style=False, sort_keys=False).strip()


# ============================================================================ BagWriter
class BagWriter:
    """Write a rosbag2 bag (MCAP or sqlite3) that ``ros2 bag`` on Jazzy reads.

    Parameters
    ----------
    path : path
        Bag directory to create; it must not exist.
    storage : {'mcap', 'sqlite3'}
        Storage plugin (MCAP by default, like ``ros2 bag record`` on Jazzy).
    compression : {'none', 'zstd', 'lz4'}
        MCAP chunk compression.
    chunk_size : int
        MCAP chunk size [bytes]; a chunk is also finished by every :meth:`flush`.
    fsync : bool
        Also ``fsync`` at each flush (durability against power loss, not only process death).
    metadata_period : float
        Wall time [s] between rewrites of the interim ``metadata.yaml`` by :meth:`flush` (a new
        topic or file rewrites it at the next flush anyway).

    Notes
    -----
    Use as a context manager or call :meth:`open` and :meth:`close`. Topics are registered with
    :meth:`add_topic` (message definition and type hash from rosbags' Jazzy typestore or the
    installed ``.msg`` files), messages written as CDR bytes with :meth:`write`, or from NumPy
    arrays with :meth:`write_joint_states`, :meth:`write_imu`, :meth:`write_clock`,
    :meth:`write_strings`, :meth:`write_float64_multi_array`. :meth:`flush` is the crash-safety
    point, :meth:`split` starts the next storage file, :meth:`close` writes the MCAP summary and
    ``metadata.yaml``.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: Storage = "mcap",
        compression: Compression = "none",
        chunk_size: int = 1 << 20,
        fsync: bool = False,
        metadata_period: float = 1.0,
    ) -> None:
        if storage not in ("mcap", "sqlite3"):
            msg = f"storage must be 'mcap' or 'sqlite3', got {storage!r}."
            raise BagError(msg)
        if compression not in ("none", "zstd", "lz4"):
            msg = f"compression must be 'none', 'zstd' or 'lz4', got {compression!r}."
            raise BagError(msg)
        if not (isinstance(chunk_size, int) and chunk_size > 0):
            msg = f"chunk_size must be a positive number of bytes, got {chunk_size!r}."
            raise BagError(msg)
        self.path = Path(path)
        self.storage: Storage = storage
        self.compression: Compression = compression
        self.chunk_size = chunk_size
        self.fsync = fsync
        self.metadata_period = float(metadata_period)
        self._meta_layout: tuple[int, int] = (0, 0)
        self._meta_time = -math.inf
        self._topics: dict[str, _Topic] = {}
        self._by_id: dict[int, _Topic] = {}
        self._file: _McapFile | _Sqlite3File | None = None
        self._files: list[_FileStats] = []
        self._closed = False
        self._flushed = 0
        self._written = 0
        #: Extra ``custom_data`` entries (str → str) written into ``metadata.yaml``.
        self.custom_data: dict[str, str] = {}

    # ------------------------------------------------------------------ life cycle
    def open(self) -> BagWriter:
        """Create the bag directory and the first storage file; returns ``self``."""
        if self._file is not None or self._closed:
            msg = f"Bag {str(self.path)!r} was already opened."
            raise BagError(msg)
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError as err:
            msg = f"Bag directory {str(self.path)!r} exists already; not overwriting it."
            raise BagError(msg) from err
        self._open_file()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self.close()

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`."""
        return self._file is not None

    @property
    def current_file(self) -> Path:
        """The storage file being written."""
        return self._require().path

    @property
    def files(self) -> tuple[Path, ...]:
        """All storage files of the bag so far."""
        return tuple(self.path / f.path for f in self._files)

    @property
    def message_count(self) -> int:
        """Messages written so far (all files)."""
        return self._written

    @property
    def flushed_count(self) -> int:
        """Messages made durable by the last :meth:`flush` (or close/split)."""
        return self._flushed

    def topic_counts(self) -> dict[str, int]:
        """Messages written per topic (all files)."""
        return {name: t.total for name, t in self._topics.items()}

    def _require(self) -> _McapFile | _Sqlite3File:
        if self._file is None:
            msg = f"Bag {str(self.path)!r} is not open for writing."
            raise BagError(msg)
        return self._file

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self._files)}"
        cls = _McapFile if self.storage == "mcap" else _Sqlite3File
        file = cls(self.path / f"{name}{cls.suffix}", self.compression, self.chunk_size)
        self._file = file
        self._files.append(_FileStats(file.path.name))
        for topic in self._topics.values():
            topic.count = 0
            file.add_topic(topic)

    def _finish_file(self) -> None:
        file = self._require()
        stats = self._files[-1]
        stats.count, stats.start, stats.end = 0, 2**63 - 1, 0
        for n, lo, hi in file.stats():
            stats.add(lo, hi, n)
        file.close(_info_text(self._info()))
        self._flushed = self._written
        self._file = None

    def _info(self) -> dict[str, Any]:
        return _bag_info(
            storage=self.storage,
            files=self._files,
            topics=[(t.name, t.msgtype, t.qos, t.rihs01, t.total) for t in self._topics.values()],
            custom_data=self.custom_data,
        )

    def split(self) -> Path:
        """Close the current storage file and continue in a new one; returns the new file."""
        self._require()
        self._finish_file()
        self._open_file()
        return self.current_file

    def close(self) -> Path:
        """Finish the storage file (MCAP summary) and write ``metadata.yaml``; returns the bag."""
        if self._file is None:
            if self._closed:
                return self.path
            msg = f"Bag {str(self.path)!r} was never opened."
            raise BagError(msg)
        self._finish_file()
        _write_metadata(self.path, self._info())
        self._closed = True
        return self.path

    def flush(self) -> int:
        """Make every message written so far durable; returns their number.

        After a flush the bag is readable as it stands if the process dies: an MCAP storage
        file ends in a summary and footer of everything flushed (see :class:`_McapFile`), an
        sqlite3 file has committed, and ``metadata.yaml`` lists the files and topics so far,
        marked ``custom_data: {flexarm_ros.writer: recording}`` (:data:`WRITER_STATE_KEY`)
        until :meth:`close` replaces it. ``metadata.yaml`` is rewritten at the first flush after
        a topic or a file was added, else at most every ``metadata_period`` (its message counts
        may lag that much; readers take the messages from the storage files).
        """
        file = self._require()
        file.flush(fsync=self.fsync)
        self._flushed = self._written
        layout = (len(self._files), len(self._topics))
        now = time.monotonic()
        if layout == self._meta_layout and now - self._meta_time < self.metadata_period:
            return self._flushed
        self._meta_layout, self._meta_time = layout, now
        current = _FileStats(file.path.name)
        for n, lo, hi in file.stats():
            current.add(lo, hi, n)
        info = _bag_info(
            storage=self.storage,
            files=[*self._files[:-1], current],
            topics=[(t.name, t.msgtype, t.qos, t.rihs01, t.total) for t in self._topics.values()],
            custom_data={**self.custom_data, WRITER_STATE_KEY: "recording"},
        )
        _write_metadata(self.path, info)
        return self._flushed

    # ------------------------------------------------------------------ topics
    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        offered_qos: Sequence[Qos] = (RELIABLE_QOS,),
        msgdef: str | None = None,
        rihs01: str | None = None,
    ) -> int:
        """Register a topic; returns its id (also accepted by :meth:`write`).

        Parameters
        ----------
        topic : str
            Topic name; made absolute (``'joint_states'`` → ``'/joint_states'``).
        msgtype : str
            Type name ``pkg/msg/Type``.
        offered_qos : sequence of Qos
            QoS profiles offered by the publishers (see :func:`make_qos`).
        msgdef, rihs01 : str, optional
            Message definition and type hash; looked up with :func:`find_msgdef` if omitted.

        Raises
        ------
        BagError
            If the topic exists with another type, or the type is unknown.
        """
        self._require()
        name = _absolute(topic)
        if name in self._topics:
            existing = self._topics[name]
            if existing.msgtype != msgtype:
                msg = (f"Topic {name!r} is registered with type {existing.msgtype!r}, "
                       f"not {msgtype!r}.")
                raise BagError(msg)
            return existing.id
        if msgdef is None or rihs01 is None:
            found_def, found_hash = find_msgdef(msgtype)
            msgdef = found_def if msgdef is None else msgdef
            rihs01 = found_hash if rihs01 is None else rihs01
        entry = _Topic(len(self._topics) + 1, name, msgtype, msgdef, rihs01, tuple(offered_qos))
        self._topics[name] = entry
        self._by_id[entry.id] = entry
        self._require().add_topic(entry)
        return entry.id

    def _topic(self, topic: int | str) -> _Topic:
        entry = self._by_id.get(topic) if isinstance(topic, int) else self._topics.get(
            _absolute(topic)
        )
        if entry is None:
            msg = f"Topic {topic!r} is not registered; registered: {sorted(self._topics)!r}."
            raise BagError(msg)
        return entry

    # ------------------------------------------------------------------ messages
    def write(
        self,
        topic: int | str,
        log_time: int,
        data: bytes | bytearray | memoryview,
        *,
        publish_time: int | None = None,
    ) -> None:
        """Write one serialised (CDR) message.

        Parameters
        ----------
        topic : int or str
            Topic id from :meth:`add_topic` or its name.
        log_time : int
            Receive time [ns].
        data : bytes
            CDR bytes including the encapsulation header.
        publish_time : int, optional
            Send time [ns] (MCAP only); ``log_time`` when omitted.
        """
        file = self._file
        if file is None:
            self._require()
        entry = self._by_id.get(topic) if type(topic) is int else None  # type: ignore[arg-type]
        if entry is None:
            entry = self._topic(topic)
        file.write(entry, log_time, data, log_time if publish_time is None else publish_time)
        entry.count += 1
        entry.total += 1
        self._written += 1

    def write_batch(
        self,
        topic: int | str,
        log_time: ArrayLike,
        rows: NDArray[np.uint8] | Sequence[bytes],
        *,
        publish_time: ArrayLike | None = None,
    ) -> None:
        """Write N serialised messages: ``log_time`` (N,) [ns], ``rows`` (N, L) uint8 or bytes."""
        times = _ns_array(log_time, "log_time")
        pubs = times if publish_time is None else _ns_array(publish_time, "publish_time")
        if len(rows) != times.size or pubs.size != times.size:
            msg = (f"write_batch needs as many log times ({times.size}) as messages "
                   f"({len(rows)}) and publish times ({pubs.size}).")
            raise BagError(msg)
        entry = self._topic(topic)
        for t, p, row in zip(times.tolist(), pubs.tolist(), rows, strict=True):
            self.write(entry.id, t, row.tobytes() if isinstance(row, np.ndarray) else row,
                       publish_time=p)

    def write_joint_states(
        self,
        topic: str,
        stamp_ns: ArrayLike,
        *,
        names: Sequence[str],
        position: ArrayLike | None = None,
        velocity: ArrayLike | None = None,
        effort: ArrayLike | None = None,
        log_time: ArrayLike | None = None,
        frame_id: str = "",
        offered_qos: Sequence[Qos] = (SENSOR_QOS,),
    ) -> None:
        """Write ``sensor_msgs/JointState`` samples from arrays (:func:`cdr.encode_joint_states`).

        ``log_time`` (N,) [ns] defaults to the stamps.
        """
        rows = cdr.encode_joint_states(
            stamp_ns, names=names, position=position, velocity=velocity, effort=effort,
            frame_id=frame_id,
        )
        tid = self.add_topic(topic, "sensor_msgs/msg/JointState", offered_qos=offered_qos)
        self.write_batch(tid, stamp_ns if log_time is None else log_time, rows)

    def write_imu(
        self,
        topic: str,
        stamp_ns: ArrayLike,
        *,
        linear_acceleration: ArrayLike,
        angular_velocity: ArrayLike | None = None,
        log_time: ArrayLike | None = None,
        frame_id: str = "",
        offered_qos: Sequence[Qos] = (SENSOR_QOS,),
    ) -> None:
        """Write ``sensor_msgs/Imu`` samples: ``linear_acceleration`` (N, 3) [m/s^2]."""
        rows = cdr.encode_imu(
            stamp_ns, linear_acceleration=linear_acceleration,
            angular_velocity=angular_velocity, frame_id=frame_id,
        )
        tid = self.add_topic(topic, "sensor_msgs/msg/Imu", offered_qos=offered_qos)
        self.write_batch(tid, stamp_ns if log_time is None else log_time, rows)

    def write_clock(
        self, stamp_ns: ArrayLike, *, topic: str = "/clock", log_time: ArrayLike | None = None
    ) -> None:
        """Write ``rosgraph_msgs/Clock`` messages (simulated time [ns])."""
        rows = cdr.encode_clock(stamp_ns)
        tid = self.add_topic(topic, "rosgraph_msgs/msg/Clock", offered_qos=(RELIABLE_QOS,))
        self.write_batch(tid, stamp_ns if log_time is None else log_time, rows)

    def write_strings(
        self,
        topic: str,
        log_time: ArrayLike,
        texts: Sequence[str],
        *,
        offered_qos: Sequence[Qos] = (RELIABLE_QOS,),
    ) -> None:
        """Write ``std_msgs/String`` messages (e.g. JSON documents), one per log time [ns]."""
        tid = self.add_topic(topic, "std_msgs/msg/String", offered_qos=offered_qos)
        self.write_batch(tid, log_time, [cdr.encode_string(t) for t in texts])

    def write_float64_multi_array(
        self,
        topic: str,
        log_time: ArrayLike,
        data: ArrayLike,
        *,
        labels: Sequence[str] = (),
        offered_qos: Sequence[Qos] = (RELIABLE_QOS,),
    ) -> None:
        """Write ``std_msgs/Float64MultiArray`` messages, one row of ``data`` (N, K) each."""
        rows = cdr.encode_float64_multi_array(data, labels=labels)
        tid = self.add_topic(topic, "std_msgs/msg/Float64MultiArray", offered_qos=offered_qos)
        self.write_batch(tid, log_time, rows)


def _absolute(topic: str) -> str:
    if not topic or not isinstance(topic, str):
        msg = f"Topic name must be a non-empty string, got {topic!r}."
        raise BagError(msg)
    return topic if topic.startswith("/") else "/" + topic


def _ns_array(values: ArrayLike, what: str) -> Int64Array:
    arr = np.atleast_1d(np.asarray(values))
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        msg = f"{what} must be a 1-D integer array of nanoseconds, found {arr.dtype} {arr.shape}."
        raise BagError(msg)
    return arr.astype(np.int64)


# ============================================================================ MCAP scanning
@dataclass
class _Collected:
    """Messages of one channel (or topic): times and payloads, in storage order."""

    log: list[Int64Array] = field(default_factory=list)
    pub: list[Int64Array] = field(default_factory=list)
    blocks: list[NDArray[np.uint8] | list[bytes]] = field(default_factory=list)

    def add(
        self, log: Int64Array, pub: Int64Array, block: NDArray[np.uint8] | list[bytes]
    ) -> None:
        self.log.append(log)
        self.pub.append(pub)
        self.blocks.append(block)

    @property
    def count(self) -> int:
        return int(sum(a.size for a in self.log))


@dataclass
class _ChunkInfo:
    start: int
    length: int
    t_start: int
    t_end: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_length: int = 0


@dataclass
class _McapScan:
    path: Path
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, int, str, dict[str, str]]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    t_min: dict[int, int] = field(default_factory=dict)
    t_max: dict[int, int] = field(default_factory=dict)
    collected: dict[int, _Collected] = field(default_factory=dict)
    chunks: list[_ChunkInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    metadata_records: list[tuple[int, int, str]] = field(default_factory=list)
    data_end: bool = False
    footer: bool = False
    valid_end: int = 8  # offset after the last complete data record
    size: int = 0
    problems: list[str] = field(default_factory=list)
    lost_chunks: int = 0


def _str(buf: memoryview | bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _map(buf: memoryview | bytes, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    pos += 4
    out = {}
    while pos < end:
        key, pos = _str(buf, pos)
        value, pos = _str(buf, pos)
        out[key] = value
    return out, end


def _decompress(kind: str, data: memoryview, size: int) -> bytes | memoryview:
    if kind == "":
        return data
    if kind == "zstd":
        import zstandard  # noqa: PLC0415 - optional, only for compressed chunks

        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if kind == "lz4":
        import lz4.frame  # noqa: PLC0415

        return lz4.frame.decompress(bytes(data))
    msg = f"Unsupported MCAP chunk compression {kind!r}."
    raise BagError(msg)


class _Scanner:
    """Linear scan of an MCAP data section (the format is simple enough to walk directly)."""

    def __init__(self, path: Path, wanted: Iterable[str] | None) -> None:
        self.scan = _McapScan(path)
        self.wanted = None if wanted is None else set(wanted)

    def _want(self, channel: int) -> bool:
        info = self.scan.channels.get(channel)
        return info is not None and (self.wanted is None or info[0] in self.wanted)

    def _schema(self, body: memoryview | bytes, pos: int) -> None:
        (sid,) = struct.unpack_from("<H", body, pos)
        name, p = _str(body, pos + 2)
        enc, p = _str(body, p)
        (n,) = struct.unpack_from("<I", body, p)
        self.scan.schemas[sid] = (name, enc, bytes(body[p + 4 : p + 4 + n]))

    def _channel(self, body: memoryview | bytes, pos: int) -> None:
        cid, sid = struct.unpack_from("<HH", body, pos)
        topic, p = _str(body, pos + 4)
        enc, p = _str(body, p)
        meta, _ = _map(body, p)
        self.scan.channels[cid] = (topic, sid, enc, meta)
        self.scan.counts.setdefault(cid, 0)

    def _walk_records(
        self, buf: memoryview | bytes, start: int, end: int, *, messages: bool = True
    ) -> tuple[list[int], list[int]] | None:
        """Walk records in ``buf[start:end]`` in Python: returns message positions and lengths.

        With ``messages=False`` (the gaps between indexed messages) returns None as soon as a
        message record is met, i.e. when the message indexes are incomplete.
        """
        rec = _REC.unpack_from
        positions: list[int] = []
        lengths: list[int] = []
        pos = start
        while pos + 9 <= end:
            op, ln = rec(buf, pos)
            if pos + 9 + ln > end:
                break
            if op == _OP_MESSAGE:
                if not messages:
                    return None
                positions.append(pos)
                lengths.append(ln)
            elif op == _OP_SCHEMA:
                self._schema(buf, pos + 9)
            elif op == _OP_CHANNEL:
                self._channel(buf, pos + 9)
            pos += 9 + ln
        if pos != end:
            self.scan.problems.append(
                f"a chunk ends with {end - pos} bytes that do not form a whole record"
            )
        return positions, lengths

    def _indexed(
        self, data: NDArray[np.uint8], buf: memoryview | bytes, start: int, end: int,
        positions: Int64Array,
    ) -> tuple[Int64Array, Int64Array] | None:
        """Message positions and lengths from the message indexes, verified against the chunk.

        Returns None (walk the chunk instead) unless the indexed records are messages that
        tile the chunk together with the non-message records found between them.
        """
        pos = np.sort(positions)
        if pos.size > 1 and np.any(pos[1:] == pos[:-1]):
            return None
        if pos.size == 0 or pos[0] < start or pos[-1] + 31 > end or np.any(data[pos] != 5):
            return None
        ln = _gather(data, pos + 1, "<u8")
        ends = pos + 9 + ln
        if np.any(ends[:-1] > pos[1:]) or ends[-1] > end:
            return None
        gap_start = np.concatenate(([start], ends))
        gap_end = np.concatenate((pos, [end]))
        for g in np.flatnonzero(gap_end > gap_start).tolist():
            if self._walk_records(buf, int(gap_start[g]), int(gap_end[g]),
                                  messages=False) is None:
                return None
        return pos, ln

    def _records(
        self, buf: memoryview | bytes, start: int, end: int,
        index_positions: Int64Array | None = None,
    ) -> None:
        """Collect the messages of a chunk (or of an unchunked run) in buf[start:end]."""
        data = np.frombuffer(buf, dtype=np.uint8)
        found = None
        if index_positions is not None and index_positions.size:
            found = self._indexed(data, buf, start, end, index_positions)
        if found is None:
            walked = self._walk_records(buf, start, end)
            assert walked is not None
            pos = np.asarray(walked[0], dtype=np.int64)
            ln = np.asarray(walked[1], dtype=np.int64)
        else:
            pos, ln = found
        if not pos.size:
            return
        ch_arr = _gather(data, pos + 9, "<u2")
        log_arr = _gather(data, pos + 15, "<u8")
        pub_arr = _gather(data, pos + 23, "<u8")
        off_arr = pos + 31
        len_arr = ln - 22
        per_channel = np.bincount(ch_arr)
        single = np.count_nonzero(per_channel) == 1
        for cid in np.flatnonzero(per_channel).tolist():
            sel = slice(None) if single else ch_arr == cid
            k = int(per_channel[cid])
            self.scan.counts[cid] = self.scan.counts.get(cid, 0) + k
            lt = log_arr[sel]
            lo, hi = int(lt.min()), int(lt.max())
            self.scan.t_min[cid] = min(self.scan.t_min.get(cid, lo), lo)
            self.scan.t_max[cid] = max(self.scan.t_max.get(cid, hi), hi)
            if not self._want(cid):
                continue
            o, ln_c = off_arr[sel], len_arr[sel]
            block: NDArray[np.uint8] | list[bytes]
            if ln_c.min() == ln_c.max():
                width = int(ln_c[0])
                block = data[o[:, None] + np.arange(width)[None, :]]
            else:
                block = [bytes(buf[a : a + b]) for a, b in zip(o.tolist(), ln_c.tolist(),
                                                               strict=True)]
            self.scan.collected.setdefault(cid, _Collected()).add(lt, pub_arr[sel], block)

    def _chunk(self, mm: memoryview, pos: int, indexes: list[int]) -> None:
        body = pos + 9
        _, _, usize, crc = struct.unpack_from("<QQQI", mm, body)
        comp, p = _str(mm, body + 28)
        (csize,) = struct.unpack_from("<Q", mm, p)
        try:
            raw = _decompress(comp, mm[p + 8 : p + 8 + csize], usize)
            if crc and zlib.crc32(raw) != crc:
                msg = "CRC mismatch"
                raise BagError(msg)  # noqa: TRY301 - handled below like a decoder error
        except (BagError, Exception) as err:  # noqa: BLE001 - any decoder failure = lost chunk
            self.scan.problems.append(
                f"the chunk at byte {pos} cannot be decoded ({err}); its messages are lost"
            )
            self.scan.lost_chunks += 1
            return
        positions = None
        if indexes:
            parts = []
            for at in indexes:
                (nbytes,) = struct.unpack_from("<I", mm, at + 11)
                pairs = np.frombuffer(mm, dtype="<u8", count=nbytes // 8, offset=at + 15)
                parts.append(pairs[1::2].astype(np.int64))
            positions = np.concatenate(parts)
        self._records(raw, 0, len(raw), positions)

    def run(self) -> _McapScan:
        scan = self.scan
        path = scan.path
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            scan.size = size
            if size < len(_MAGIC) or fh.read(len(_MAGIC)) != _MAGIC:
                msg = f"File {str(path)!r} is not an MCAP file (no MCAP magic at its start)."
                raise BagError(msg)
            if size == len(_MAGIC):
                return scan
            import mmap  # noqa: PLC0415

            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
                mm = memoryview(mapped)
                try:
                    self._walk(mm, size)
                finally:
                    mm.release()
        return scan

    def _walk(self, mm: memoryview, size: int) -> None:
        scan = self.scan
        pos = len(_MAGIC)
        loose_start = None  # unchunked messages: walk runs of them with _records
        pending: int | None = None  # offset of a chunk waiting for its message indexes
        indexes: list[int] = []
        while pos + 9 <= size:
            op, ln = _REC.unpack_from(mm, pos)
            end = pos + 9 + ln
            if end > size or op == 0:  # op 0: the zero gap of a live file (see _McapFile)
                break
            if op == _OP_MESSAGE_INDEX and scan.chunks:
                (cid,) = struct.unpack_from("<H", mm, pos + 9)
                last = scan.chunks[-1]
                last.index_offsets[cid] = pos
                last.index_length = end - (last.start + last.length)
                indexes.append(pos)
                pos = scan.valid_end = end
                continue
            if pending is not None:
                self._chunk(mm, pending, indexes)
                pending, indexes = None, []
            if op == _OP_MESSAGE:
                loose_start = pos if loose_start is None else loose_start
                pos = scan.valid_end = end
                continue
            if loose_start is not None:
                self._records(mm, loose_start, pos)
                loose_start = None
            if op == _OP_CHUNK:
                t0, t1, usize = struct.unpack_from("<QQQ", mm, pos + 9)
                comp, p = _str(mm, pos + 9 + 28)
                (csize,) = struct.unpack_from("<Q", mm, p)
                scan.chunks.append(_ChunkInfo(pos, 9 + ln, t0, t1, comp, csize, usize))
                pending = pos
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                (self._schema if op == _OP_SCHEMA else self._channel)(mm, pos + 9)
            elif op == _OP_METADATA:
                name, p = _str(mm, pos + 9)
                scan.metadata[name], _ = _map(mm, p)
                scan.metadata_records.append((pos, end - pos, name))
            elif op == _OP_DATA_END:
                scan.data_end = True
                scan.valid_end = pos
                break
            elif op == _OP_FOOTER:
                scan.footer = True
                break
            pos = scan.valid_end = end
        if pending is not None:
            self._chunk(mm, pending, indexes)
        if loose_start is not None:
            self._records(mm, loose_start, scan.valid_end)
        if scan.data_end:
            scan.footer = size >= 8 + 29 and bytes(mm[size - 8 :]) == _MAGIC
        scan.size = size


def _gather(data: NDArray[np.uint8], at: Int64Array, dtype: str) -> Int64Array:
    """Little-endian integers of type ``dtype`` at byte offsets ``at`` of ``data`` → int64."""
    width = np.dtype(dtype).itemsize
    block = data[at[:, None] + np.arange(width)[None, :]]
    return np.ascontiguousarray(block).view(dtype)[:, 0].astype(np.int64)


def _scan_mcap(path: Path, wanted: Iterable[str] | None = None) -> _McapScan:
    return _Scanner(path, wanted).run()


def _records(records: Iterable[Any]) -> bytes:
    """``mcap.records`` objects serialised back to back."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return bytes(builder.end())


def _chunk_index(c: _ChunkInfo) -> bytes:
    """The ChunkIndex record of one chunk."""
    return _records([ChunkIndex(
        chunk_length=c.length, chunk_start_offset=c.start, compression=c.compression,
        compressed_size=c.compressed_size, message_end_time=c.t_end,
        message_index_length=c.index_length, message_index_offsets=dict(c.index_offsets),
        message_start_time=c.t_start, uncompressed_size=c.uncompressed_size)])


def _summary_bytes(
    base: int,
    schemas: Mapping[int, tuple[str, str, bytes]],
    channels: Mapping[int, tuple[str, int, str, dict[str, str]]],
    chunks: Sequence[_ChunkInfo],
    counts: Mapping[int, int],
    t_min: Mapping[int, int],
    t_max: Mapping[int, int],
    metadata: Sequence[tuple[int, int, str]] = (),
    chunk_indexes: bytes | bytearray | None = None,
) -> bytes:
    """DataEnd, the summary section, the footer and the closing magic, to stand at ``base``.

    The summary holds the schemas, channels, statistics, chunk and metadata indexes and the
    summary offsets. ``chunk_indexes``: the ChunkIndex records of ``chunks``, already
    serialised (a live writer keeps them, so that a summary costs O(topics), not O(chunks)).
    """
    data_end = _records([DataEnd(data_section_crc=0)])
    summary_start = base + len(data_end)
    used = {c: n for c, n in counts.items() if n}
    groups = [
        (_OP_SCHEMA, _records(Schema(id=sid, data=data, encoding=enc, name=name)
                              for sid, (name, enc, data) in sorted(schemas.items()))),
        (_OP_CHANNEL, _records(Channel(id=cid, topic=topic, message_encoding=enc, metadata=meta,
                                       schema_id=sid)
                               for cid, (topic, sid, enc, meta) in sorted(channels.items()))),
        (0x0B, _records([Statistics(
            attachment_count=0, channel_count=len(channels), channel_message_counts=used,
            chunk_count=len(chunks), message_count=sum(used.values()),
            message_end_time=max((t_max[c] for c in used), default=0),
            message_start_time=min((t_min[c] for c in used), default=0),
            metadata_count=len(metadata), schema_count=len(schemas))])),
        (0x08, bytes(chunk_indexes) if chunk_indexes is not None
         else b"".join(_chunk_index(c) for c in chunks)),
        (0x0D, _records(MetadataIndex(offset=offset, length=length, name=name)
                        for offset, length, name in metadata)),
    ]
    body = bytearray()
    offsets: list[SummaryOffset] = []
    for opcode, group in groups:
        if group:
            offsets.append(SummaryOffset(group_opcode=opcode,
                                         group_start=summary_start + len(body),
                                         group_length=len(group)))
            body += group
    summary_offset_start = summary_start + len(body)
    body += _records(offsets)
    footer = _records([Footer(summary_start=summary_start,
                              summary_offset_start=summary_offset_start, summary_crc=0)])
    return data_end + bytes(body) + footer + _MAGIC


def _finalise_mcap(scan: _McapScan) -> None:
    """Cut an unfinished MCAP file at its last complete record and append summary + footer."""
    with scan.path.open("r+b") as fh:
        fh.truncate(scan.valid_end)
        fh.seek(scan.valid_end)
        fh.write(_summary_bytes(scan.valid_end, scan.schemas, scan.channels, scan.chunks,
                                scan.counts, scan.t_min, scan.t_max, scan.metadata_records))
        fh.flush()
        os.fsync(fh.fileno())


# ============================================================================ sqlite3 reading
@dataclass
class _DbScan:
    path: Path
    topics: dict[int, tuple[str, str, str, str]]  # id -> name, type, qos yaml, hash
    msgdefs: dict[str, str]
    counts: dict[int, int]
    t_min: dict[int, int]
    t_max: dict[int, int]
    collected: dict[int, _Collected]


def _scan_db3(path: Path, wanted: Iterable[str] | None = None) -> _DbScan:
    try:
        conn = sqlite3.connect(path)
    except sqlite3.Error as err:
        msg = f"sqlite3 storage {str(path)!r} cannot be opened: {err}."
        raise BagError(msg) from err
    try:
        cur = conn.execute("SELECT * FROM topics")
        cols = [d[0] for d in cur.description]
        topics = {}
        for row in cur.fetchall():
            rec = dict(zip(cols, row, strict=True))
            topics[int(rec["id"])] = (rec["name"], rec["type"],
                                      rec.get("offered_qos_profiles", "") or "",
                                      rec.get("type_description_hash", "") or "")
        msgdefs: dict[str, str] = {}
        with contextlib.suppress(sqlite3.Error):
            for typ, enc, text in conn.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                if enc == "ros2msg":
                    msgdefs[typ] = text
        want = set(topics) if wanted is None else {i for i, t in topics.items() if t[0] in wanted}
        counts, t_min, t_max = {}, {}, {}
        for tid, n, lo, hi in conn.execute(
            "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
            "GROUP BY topic_id"
        ):
            counts[int(tid)], t_min[int(tid)], t_max[int(tid)] = int(n), int(lo), int(hi)
        collected: dict[int, _Collected] = {}
        for tid in sorted(want):
            rows = conn.execute(
                "SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY id", (tid,)
            ).fetchall()
            if not rows:
                continue
            times = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
            datas = [r[1] for r in rows]
            lengths = np.fromiter((len(d) for d in datas), dtype=np.int64, count=len(datas))
            block: NDArray[np.uint8] | list[bytes]
            if lengths.min() == lengths.max():
                block = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), -1)
            else:
                block = datas
            collected[tid] = _Collected([times], [times], [block])
    except sqlite3.Error as err:
        msg = f"sqlite3 storage {str(path)!r} is not a readable rosbag2 database: {err}."
        raise BagError(msg) from err
    finally:
        conn.close()
    return _DbScan(path, topics, msgdefs, counts, t_min, t_max, collected)


# ============================================================================ results
@dataclass(frozen=True)
class BagIssue:
    """One thing missing or odd in a bag.

    Attributes
    ----------
    kind : str
        ``missing_topic``, ``empty_topic``, ``missing_file``, ``truncated``, ``recovered``,
        ``recording``, ``count_mismatch``, ``corrupt``, ``undecodable``, ``unknown_type``,
        ``log_time_order``, ``out_of_order``, ``duplicate_stamps`` or ``gaps``.
    topic : str or None
        The topic concerned, None for the bag or a file.
    message : str
        A sentence saying what is missing or odd and what was still read.
    """

    kind: IssueKind
    topic: str | None
    message: str


@dataclass(frozen=True)
class TopicData:
    """The messages of one topic, in log-time order.

    Attributes
    ----------
    name, msgtype : str
        Topic and type (``pkg/msg/Type``).
    log_time, publish_time : ndarray of int64, shape (N,)
        Receive and send times [ns] (``publish_time`` = ``log_time`` for sqlite3 bags).
    stamp : ndarray of int64, shape (N,), or None
        Header stamp (``clock`` for Clock) [ns] where the type has one.
    fields : dict
        Decoded fields (see :mod:`flexarm_ros.io.cdr`); other types: ``messages`` (rosbags
        objects) or ``raw`` (CDR bytes) when no definition is available.
    offered_qos_profiles : list of dict
        The publishers' QoS as recorded.
    """

    name: str
    msgtype: str
    log_time: Int64Array
    publish_time: Int64Array
    stamp: Int64Array | None
    fields: Mapping[str, Any]
    offered_qos_profiles: tuple[dict[str, Any], ...] = ()

    @property
    def count(self) -> int:
        """Number of messages N."""
        return int(self.log_time.size)

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, key: str) -> Any:  # noqa: ANN401 - heterogeneous fields
        try:
            return self.fields[key]
        except KeyError as err:
            msg = (f"Topic {self.name!r} ({self.msgtype}) has no field {key!r}; fields: "
                   f"{sorted(self.fields)!r}.")
            raise BagError(msg) from err

    def times(self, *, source: Literal["stamp", "log"] = "stamp") -> NDArray[np.float64]:
        """Times [s]: header stamps (``source='stamp'``, where present) or log times."""
        ns = self.stamp if source == "stamp" and self.stamp is not None else self.log_time
        return ns.astype(np.float64) / _NS

    def joint(self, name: str) -> dict[str, NDArray[np.float64]]:
        """JointState columns of joint ``name``: position, velocity, effort, each (N,)."""
        names = self.fields.get("name", ())
        if name not in names:
            msg = f"Topic {self.name!r} has no joint {name!r}; joints: {tuple(names)!r}."
            raise BagError(msg)
        j = names.index(name)
        return {k: self.fields[k][:, j] for k in ("position", "velocity", "effort")}

    def json(self) -> list[Any]:
        """``std_msgs/String`` payloads parsed as JSON (one object per message)."""
        if "data" not in self.fields or self.msgtype != "std_msgs/msg/String":
            msg = f"Topic {self.name!r} is {self.msgtype}, not std_msgs/msg/String."
            raise BagError(msg)
        out = []
        for i, text in enumerate(self.fields["data"]):
            try:
                out.append(json.loads(text))
            except json.JSONDecodeError as err:
                msg = f"Message {i} of topic {self.name!r} is not JSON: {err}: {text[:60]!r}."
                raise BagError(msg) from err
        return out


@dataclass(frozen=True)
class BagData:
    """What :func:`read_bag` read: topics by name, and the issues found.

    Attributes
    ----------
    path : Path
        The bag directory or file.
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    topics : dict of str to TopicData
        Read topics by absolute name.
    issues : tuple of BagIssue
        Everything missing or odd, each a sentence (see :meth:`report`).
    info : dict
        The ``rosbag2_bagfile_information`` (from ``metadata.yaml`` or rebuilt).
    """

    path: Path
    storage: str
    topics: Mapping[str, TopicData]
    issues: tuple[BagIssue, ...]
    info: Mapping[str, Any]

    def __getitem__(self, topic: str) -> TopicData:
        name = _absolute(topic)
        if name not in self.topics:
            have = {k: v.count for k, v in self.topics.items()}
            msg = f"Bag {str(self.path)!r} has no messages on {name!r}; it has {have!r}."
            raise BagError(msg)
        return self.topics[name]

    def __contains__(self, topic: object) -> bool:
        return isinstance(topic, str) and bool(topic) and _absolute(topic) in self.topics

    def issues_of(self, kind: IssueKind | None = None, topic: str | None = None) -> list[BagIssue]:
        """The issues of one kind and/or topic."""
        return [
            i for i in self.issues
            if (kind is None or i.kind == kind)
            and (topic is None or i.topic == _absolute(topic))
        ]

    def report(self) -> str:
        """Human-readable summary: one line per topic, then one per issue."""
        lines = [f"bag {self.path} ({self.storage})"]
        for name, t in sorted(self.topics.items()):
            span = (t.log_time[-1] - t.log_time[0]) / _NS if t.count > 1 else 0.0
            lines.append(f"  {name} [{t.msgtype}]: {t.count} messages over {span:.3f} s")
        lines.extend(f"  {i.kind}: {i.message}" for i in self.issues)
        return "\n".join(lines)


# ============================================================================ reading
def _storage_files(directory: Path) -> list[Path]:
    def key(p: Path) -> tuple[int, str]:
        m = re.search(r"_(\d+)$", p.stem)
        return (int(m.group(1)) if m else -1, p.name)

    files = [p for p in directory.iterdir()
             if p.is_file() and p.suffix in (".mcap", ".db3")]
    return sorted(files, key=key)


def recover(path: str | Path, *, finalise: bool = True) -> Path:
    """Rebuild ``metadata.yaml`` of a bag whose writer died (and finish its MCAP files).

    Parameters
    ----------
    path : path
        Bag directory (with or without ``metadata.yaml``; an existing one is replaced).
    finalise : bool
        Cut each unfinished MCAP file at its last complete record and append the summary
        section and footer, so that it is a complete MCAP file for every reader.

    Returns
    -------
    Path
        The written ``metadata.yaml``.

    Raises
    ------
    BagError
        If the directory has no storage file, a file is still being written (locked by a live
        writer), or a file is not MCAP/sqlite3.

    Notes
    -----
    Messages in a chunk that was being filled when the writer died were never written and are
    lost; every message up to the writer's last flush is kept.
    """
    return _recover(Path(path), finalise=finalise)[0]


def recover_with_notes(path: str | Path) -> tuple[Path, list[str]]:
    """:func:`recover` (finalising), also returning one sentence per storage file on what was
    found and done (messages kept, bytes cut off, summary appended or already complete)."""
    return _recover(Path(path), finalise=True)


def _recover(directory: Path, *, finalise: bool) -> tuple[Path, list[str]]:
    """:func:`recover`, also returning one note per storage file on what was found."""
    if not directory.is_dir():
        msg = f"Bag {str(directory)!r} is not a directory."
        raise BagError(msg)
    files = _storage_files(directory)
    if not files:
        msg = f"Bag directory {str(directory)!r} holds no .mcap or .db3 storage file."
        raise BagError(msg)
    busy = [p.name for p in files if _in_use(p)]
    if busy:
        msg = f"Bag {str(directory)!r} is still being recorded ({busy!r} locked by a writer)."
        raise BagError(msg)
    storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
    stats: list[_FileStats] = []
    topics: dict[str, list[Any]] = {}
    notes: list[str] = []
    for file in files:
        fs = _FileStats(file.name)
        if file.suffix == ".mcap":
            scan = _scan_mcap(file, wanted=())
            total = sum(scan.counts.values())
            if not scan.data_end:
                torn = scan.size - scan.valid_end
                notes.append(
                    f"{file.name}: {total} messages in {len(scan.chunks)} complete chunks"
                    + (f", {torn} bytes of an incomplete record cut off" if torn and finalise
                       else (f", {torn} bytes of an incomplete record at its end" if torn
                             else ""))
                    + (", summary and footer appended" if finalise else ", no footer")
                )
                if finalise:
                    _finalise_mcap(scan)
            else:
                notes.append(f"{file.name}: complete, {total} messages")
            for cid, (topic, sid, _, meta) in scan.channels.items():
                typ = scan.schemas.get(sid, ("", "", b""))[0]
                entry = topics.setdefault(topic, [typ, _parse_qos_yaml(
                    meta.get("offered_qos_profiles", "")), meta.get("topic_type_hash", ""), 0])
                n = scan.counts.get(cid, 0)
                entry[3] += n
                if n:
                    fs.add(scan.t_min[cid], scan.t_max[cid], n)
        else:
            db = _scan_db3(file, wanted=())
            notes.append(f"{file.name}: {sum(db.counts.values())} committed messages")
            for tid, (topic, typ, qos, rihs01) in db.topics.items():
                entry = topics.setdefault(topic, [typ, _parse_qos_yaml(qos), rihs01, 0])
                n = db.counts.get(tid, 0)
                entry[3] += n
                if n:
                    fs.add(db.t_min[tid], db.t_max[tid], n)
        stats.append(fs)
    info = _bag_info(
        storage=storage, files=stats,
        topics=[(name, t[0], t[1], t[2], t[3]) for name, t in topics.items()],
    )
    return _write_metadata(directory, info), notes


def _deserialize(store: Any, data: bytes, msgtype: str) -> Any:  # noqa: ANN401 - rosbags
    """One CDR message with rosbags, accepting bytes after its last field.

    rosbags' ``deserialize_cdr`` refuses more than 3 bytes after the message ("size
    mismatch"); ``rclpy.serialization`` (Fast CDR) leaves 8 padding bytes after e.g. an
    ``rcl_interfaces/msg/ParameterEvent``, which are not part of it.
    """
    if len(data) < 4 or data[:2] not in (b"\x00\x00", b"\x00\x01"):
        return store.deserialize_cdr(data, msgtype)  # raises its own error
    msgdef = store.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    message, _ = func(memoryview(data)[4:], 0, msgdef.cls, store)
    return message


def _decode_unknown(msgtype: str, msgdef: str, payload: list[bytes]
                    ) -> tuple[dict, str | None, dict[int, str]]:
    """Deserialise messages of a type without fast decoder with rosbags.

    Returns the fields (``messages`` or ``raw``), why the type is unknown (None when it is
    known), and the index -> reason of each message that does not deserialise.
    """
    store = _jazzy()
    if msgtype not in store.fielddefs:
        if not msgdef:
            return {"raw": payload}, "no message definition is embedded or known", {}
        store = get_typestore(Stores.ROS2_JAZZY)
        try:
            store.register(get_types_from_msg(msgdef, msgtype))
        except Exception as err:  # noqa: BLE001 - rosbags parser errors of foreign definitions
            return {"raw": payload}, f"its embedded definition does not parse ({err})", {}
    messages: list[Any] = []
    invalid: dict[int, str] = {}
    for i, data in enumerate(payload):
        try:
            messages.append(_deserialize(store, data, msgtype))
        except Exception as err:  # noqa: BLE001 - rosbags SerdeError and struct errors
            messages.append(None)
            invalid[i] = f"not a {msgtype} in CDR ({type(err).__name__}: {err})"
    return {"messages": messages}, None, invalid


def _assemble_topic(
    name: str, msgtype: str, col: _Collected, qos: list[dict[str, Any]], msgdef: str,
    issues: list[BagIssue],
) -> TopicData:
    log = np.concatenate(col.log) if col.log else np.zeros(0, np.int64)
    pub = np.concatenate(col.pub) if col.pub else np.zeros(0, np.int64)
    n = log.size
    # position of each stored message in log-time order
    if n > 1 and np.any(np.diff(log) < 0):
        order = np.argsort(log, kind="stable")
        back = int(np.count_nonzero(np.diff(log) < 0))
        issues.append(BagIssue("log_time_order", name, (
            f"{back} messages on {name!r} were stored with a log time earlier than the message "
            f"stored before them; all {n} messages were read and sorted by log time."
        )))
    else:
        order = np.arange(n)
    where = np.empty(n, dtype=np.int64)
    where[order] = np.arange(n)
    log, pub = log[order], pub[order]
    fields: dict[str, Any]
    invalid: dict[int, str] = {}
    if msgtype in cdr.SUPPORTED_TYPES:
        groups: dict[int, list[tuple[Int64Array, NDArray[np.uint8]]]] = {}
        singles: list[bytes] = []
        single_idx: list[int] = []
        start = 0
        for block in col.blocks:
            k = len(block)
            idx = where[start : start + k]
            start += k
            if isinstance(block, np.ndarray):
                groups.setdefault(block.shape[1], []).append((idx, block))
            else:
                singles.extend(block)
                single_idx.extend(idx.tolist())
        parts = []
        for width, items in groups.items():
            index = np.concatenate([i for i, _ in items])
            rows = np.concatenate([r for _, r in items]) if len(items) > 1 else items[0][1]
            parts.append((index, rows.reshape(-1, width)))
        if singles:
            parts.append((np.asarray(single_idx, dtype=np.int64), singles))
        fields, invalid = cdr.decode_parts(msgtype, n, parts)
    else:
        payload: list[bytes] = [b""] * n
        start = 0
        for block in col.blocks:
            for j, data in enumerate(block):
                payload[int(where[start + j])] = data.tobytes() if isinstance(
                    data, np.ndarray) else bytes(data)
            start += len(block)
        fields, problem, invalid = _decode_unknown(msgtype, msgdef, payload)
        if problem:
            issues.append(BagIssue("unknown_type", name, (
                f"Topic {name!r} has type {msgtype!r} and {problem}; its {n} messages are "
                f"returned as {'raw CDR bytes' if 'raw' in fields else 'rosbags objects'}."
            )))
    if invalid:
        keep = np.ones(n, dtype=bool)
        keep[list(invalid)] = False
        first = min(invalid)
        issues.append(BagIssue("undecodable", name, (
            f"{len(invalid)} of {n} messages on {name!r} cannot be decoded (first at index "
            f"{first}: {invalid[first]}); the other {int(keep.sum())} were read."
        )))
        log, pub = log[keep], pub[keep]
        fields = {k: _take(v, keep) for k, v in fields.items()}
    stamp = fields.get("stamp") if msgtype in _STAMPED else None
    return TopicData(name, msgtype, log, pub, stamp, fields, tuple(qos))


def _take(value: Any, keep: NDArray[np.bool_]) -> Any:  # noqa: ANN401
    if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == keep.size:
        return value[keep]
    if isinstance(value, list) and len(value) == keep.size:
        return [v for v, k in zip(value, keep.tolist(), strict=True) if k]
    return value


def _content(fields: Mapping[str, Any], n: int, i: int) -> tuple[Any, ...]:
    """The decoded fields of message i of a topic as a hashable value (arrays as bytes)."""
    key: list[Any] = []
    for value in fields.values():
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == n:
            key.append(value[i].tobytes())
        elif isinstance(value, list) and len(value) == n:
            key.append(repr(value[i]))
    return tuple(key)


def _drop_resends(topic: TopicData) -> TopicData:
    """The topic without messages that repeat an earlier message of it exactly.

    A lock-step plant re-sends an unanswered sample, and the excitation the values it sent for
    it, with the same stamp and the same content: a reader has that message already, so it is
    not a duplicate sample, and it is read once (its first receipt). Same stamp with other
    content stays (and is reported as ``duplicate_stamps``). A topic whose stamps are mostly
    not distinct (unstamped, or a constant stamp) has no samples to repeat and stays whole.
    """
    if topic.stamp is None or topic.count < 2:
        return topic
    n = topic.count
    order = np.argsort(topic.stamp, kind="stable")
    repeat = np.flatnonzero(np.diff(topic.stamp[order]) == 0) + 1
    if repeat.size == 0 or 2 * repeat.size > n:
        return topic
    shared = np.zeros(n, dtype=bool)  # messages whose stamp another message has too
    shared[order[repeat]] = shared[order[repeat - 1]] = True
    keep = np.ones(n, dtype=bool)
    seen: set[tuple[int, tuple[Any, ...]]] = set()
    for i in np.flatnonzero(shared).tolist():  # in log-time order: the first receipt stays
        key = (int(topic.stamp[i]), _content(topic.fields, n, i))
        if key in seen:
            keep[i] = False
        else:
            seen.add(key)
    if keep.all():
        return topic
    return TopicData(topic.name, topic.msgtype, topic.log_time[keep], topic.publish_time[keep],
                     topic.stamp[keep], {k: _take(v, keep) for k, v in topic.fields.items()},
                     topic.offered_qos_profiles)


def _check_stamps(topic: TopicData, issues: list[BagIssue]) -> None:
    """Stamps out of order, repeated, and gaps above 1.5 times the median step."""
    if topic.stamp is None or topic.count < 3:
        return
    name, n = topic.name, topic.count
    d = np.diff(topic.stamp)
    back = np.flatnonzero(d < 0)
    if back.size:
        i = int(back[0]) + 1
        issues.append(BagIssue("out_of_order", name, (
            f"{back.size} of {n} messages on {name!r} have a header stamp earlier than the "
            f"message before them (first at index {i}, stamp {topic.stamp[i] / _NS:.6f} s after "
            f"{topic.stamp[i - 1] / _NS:.6f} s); all were read and kept in log-time order."
        )))
    dup = np.flatnonzero(d == 0)
    if dup.size:
        i = int(dup[0]) + 1
        issues.append(BagIssue("duplicate_stamps", name, (
            f"{dup.size} of {n} messages on {name!r} repeat the header stamp of the message "
            f"before them (first at index {i}, {topic.stamp[i] / _NS:.6f} s); all were kept."
        )))
    pos = d[d > 0]
    if pos.size < 2:
        return
    step = float(np.median(pos))
    big = np.flatnonzero(d > 1.5 * step)
    if big.size:
        missing = int(np.sum(np.round(d[big] / step)) - big.size)
        worst = int(big[np.argmax(d[big])])
        issues.append(BagIssue("gaps", name, (
            f"{big.size} gaps in the header stamps of {name!r} (steps above 1.5 times the "
            f"median step {step / 1e6:.4g} ms), about {missing} messages missing; the largest, "
            f"{d[worst] / 1e6:.4g} ms, follows {topic.stamp[worst] / _NS:.6f} s. The "
            f"{n} messages present were read."
        )))


def _written_while_recording(meta: Path) -> bool:
    """True if ``metadata.yaml`` is the interim one of :meth:`BagWriter.flush` (not closed)."""
    try:
        loaded = yaml.safe_load(meta.read_text(encoding="utf-8")) or {}
        custom = loaded["rosbag2_bagfile_information"].get("custom_data") or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return False
    return isinstance(custom, dict) and custom.get(WRITER_STATE_KEY) == "recording"


def read_bag(
    path: str | Path,
    topics: Iterable[str] | None = None,
    *,
    repair: bool = True,
    check: bool = True,
) -> BagData:
    """Read a rosbag2 bag (directory) or a bare ``.mcap``/``.db3`` file into NumPy arrays.

    Parameters
    ----------
    path : path
        Bag directory (``metadata.yaml`` + storage files) or a single storage file.
    topics : iterable of str, optional
        Topics to read (relative names are made absolute); all when omitted. A requested topic
        that is absent is reported as ``missing_topic``.
    repair : bool
        For a bag directory without ``metadata.yaml`` (a killed writer): call :func:`recover`
        first, which finishes the MCAP files and writes ``metadata.yaml``. With False, or when
        the bag is still being recorded, the files are read as they are without being changed.
    check : bool
        Check the header stamps (order, duplicates, gaps) of stamped topics. A message that
        repeats an earlier message of its topic exactly (same stamp, same content: the
        lock-step re-send of an unanswered sample and of the excitation values sent for it)
        is read once in any case, and is not a duplicate.

    Returns
    -------
    BagData
        Topics with times and decoded fields, and the issues found.

    Raises
    ------
    BagError
        If the path does not exist or holds no storage file.
    """
    path = Path(path)
    issues: list[BagIssue] = []
    if isinstance(topics, str):
        topics = [topics]
    wanted = None if topics is None else [_absolute(t) for t in topics]
    info: dict[str, Any] = {}
    if path.is_dir():
        meta = path / "metadata.yaml"
        files = _storage_files(path)
        if not (meta.is_file() and not _written_while_recording(meta)) and files:
            busy = [p.name for p in files if _in_use(p)]
            if busy:
                issues.append(BagIssue("recording", None, (
                    f"Bag {str(path)!r} is still being recorded ({', '.join(busy)} locked by "
                    "its writer) and is not closed yet; read the messages flushed so far."
                )))
            elif repair:
                _, notes = _recover(path, finalise=True)
                issues.append(BagIssue("recovered", None, (
                    f"Bag {str(path)!r} was not closed by its writer (no final metadata.yaml); "
                    f"rebuilt it from its storage files ({'; '.join(notes)}). Messages written "
                    "after the writer's last flush are lost."
                )))
        if meta.is_file():
            try:
                loaded = yaml.safe_load(meta.read_text(encoding="utf-8")) or {}
                info = dict(loaded.get("rosbag2_bagfile_information", {}))
            except (yaml.YAMLError, AttributeError) as err:
                issues.append(BagIssue("corrupt", None, (
                    f"metadata.yaml of {str(path)!r} does not parse ({err}); read the storage "
                    "files found in the directory instead."
                )))
        listed = [path / p for p in info.get("relative_file_paths", [])]
        for p in listed:
            if not p.is_file():
                issues.append(BagIssue("missing_file", None, (
                    f"Storage file {p.name!r} listed in metadata.yaml is missing; read the "
                    "other files."
                )))
        files = [p for p in listed if p.is_file()] if listed else files
        if not files:
            msg = f"Bag directory {str(path)!r} holds no .mcap or .db3 storage file."
            raise BagError(msg)
    elif path.is_file():
        files = [path]
    else:
        msg = f"Bag {str(path)!r} does not exist."
        raise BagError(msg)
    if info.get("compression_mode") == "file":
        msg = f"Bag {str(path)!r} uses whole-file compression, which read_bag does not support."
        raise BagError(msg)

    storage = "mcap" if files[0].suffix == ".mcap" else "sqlite3"
    per_topic: dict[str, list[Any]] = {}  # name -> [type, collected, qos, msgdef]
    stored_counts: dict[str, int] = {}
    file_stats: list[_FileStats] = []
    for file in files:
        stats = _FileStats(file.name)
        file_stats.append(stats)
        if file.suffix == ".mcap":
            scan = _scan_mcap(file, wanted)
            _report_scan(scan, issues)
            for cid, n in scan.counts.items():
                if n:
                    stats.add(scan.t_min[cid], scan.t_max[cid], n)
            for cid, (topic, sid, _, meta_) in scan.channels.items():
                name, enc, data = scan.schemas.get(sid, ("", "", b""))
                stored_counts[topic] = stored_counts.get(topic, 0) + scan.counts.get(cid, 0)
                entry = per_topic.setdefault(topic, [name, _Collected(), _parse_qos_yaml(
                    meta_.get("offered_qos_profiles", "")),
                    data.decode("utf-8", "replace") if enc == "ros2msg" else ""])
                _merge(entry[1], scan.collected.get(cid))
        else:
            db = _scan_db3(file, wanted)
            for tid, n in db.counts.items():
                stats.add(db.t_min[tid], db.t_max[tid], n)
            for tid, (topic, typ, qos, _) in db.topics.items():
                stored_counts[topic] = stored_counts.get(topic, 0) + db.counts.get(tid, 0)
                entry = per_topic.setdefault(
                    topic, [typ, _Collected(), _parse_qos_yaml(qos), db.msgdefs.get(typ, "")]
                )
                _merge(entry[1], db.collected.get(tid))

    compressed = info.get("compression_mode") == "message"
    result: dict[str, TopicData] = {}
    for name, (msgtype, col, qos, msgdef) in per_topic.items():
        if wanted is not None and name not in wanted:
            continue
        if col.count == 0:
            if wanted is not None:
                issues.append(BagIssue("empty_topic", name, (
                    f"Topic {name!r} ({msgtype}) is declared in the bag but has no messages."
                )))
            continue
        if compressed:
            col = _decompress_messages(col)
        result[name] = _assemble_topic(name, msgtype, col, qos, msgdef, issues)
    if wanted is not None:
        for name in wanted:
            if name not in per_topic:
                have = {k: stored_counts.get(k, 0) for k in per_topic}
                issues.append(BagIssue("missing_topic", name, (
                    f"Topic {name!r} is not in the bag; read the topics it has: {have!r}."
                )))
    for entry in info.get("topics_with_message_count", []) or []:
        tname = entry.get("topic_metadata", {}).get("name")
        listed_count = int(entry.get("message_count", 0))
        have = stored_counts.get(tname, 0)
        if tname and listed_count != have and (wanted is None or tname in wanted):
            issues.append(BagIssue("count_mismatch", tname, (
                f"metadata.yaml lists {listed_count} messages on {tname!r} but the storage "
                f"holds {have} ({listed_count - have:+d} missing); read the {have} present."
            )))
    result = {name: _drop_resends(topic) for name, topic in result.items()}
    if check:
        for topic in result.values():
            _check_stamps(topic, issues)
    if not info:
        info = _bag_info(storage=storage, files=file_stats, topics=[
            (n, t[0], t[2], "", stored_counts.get(n, 0)) for n, t in per_topic.items()])
    return BagData(path, storage, result, tuple(issues), info)


def _merge(into: _Collected, other: _Collected | None) -> None:
    if other is not None:
        into.log.extend(other.log)
        into.pub.extend(other.pub)
        into.blocks.extend(other.blocks)


def _decompress_messages(col: _Collected) -> _Collected:
    import zstandard  # noqa: PLC0415

    dec = zstandard.ZstdDecompressor()
    out = _Collected()
    for log, pub, block in zip(col.log, col.pub, col.blocks, strict=True):
        out.add(log, pub, [dec.decompress(bytes(b)) for b in block])
    return out


def _report_scan(scan: _McapScan, issues: list[BagIssue]) -> None:
    name = scan.path.name
    total = sum(scan.counts.values())
    if not scan.data_end and not scan.footer:
        lost = scan.size - scan.valid_end
        t_hi = max(scan.t_max.values(), default=0) / _NS
        t_lo = min(scan.t_min.values(), default=0) / _NS
        issues.append(BagIssue("truncated", None, (
            f"File {name!r} ends without the MCAP summary and footer (its writer did not "
            f"close it); read {total} messages in {len(scan.chunks)} complete chunks, log "
            f"time {t_lo:.6f} s to {t_hi:.6f} s"
            + (f"; the last {lost} bytes, an incomplete record, were ignored" if lost else "")
            + "."
        )))
    for problem in scan.problems:
        issues.append(BagIssue("corrupt", None, f"File {name!r}: {problem}."))
