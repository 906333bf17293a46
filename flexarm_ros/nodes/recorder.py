"""ROS 2 node ``recorder``: record topics of the graph to a rosbag2 bag, crash-safe.

Records the topics listed in ``topics`` (relative names resolve in the node's namespace) to a
bag written by :class:`flexarm_ros.io.bags.BagWriter` (MCAP by default, sqlite3 on request) with
the message definitions, type hashes and offered QoS of every topic embedded, so that
``ros2 bag info``/``play`` on Jazzy read it.

Discovery and QoS
-----------------
Every ``discovery_period`` the node looks at the graph (``get_topic_names_and_types``); a listed
topic is subscribed as soon as it has a publisher, with the type found there (or the one fixed
in ``topic_types``) and the QoS its publishers offer (``get_publishers_info_by_topic``):
reliable if all publishers are reliable, else best effort; transient local if all are,
else volatile; keep last ``qos_depth``. A later publisher that offers best effort to a reliable
subscription makes the node re-subscribe best effort (else it would never connect).
Subscriptions are raw (``raw=True``): the CDR bytes are written without deserialisation; the log
time is the node clock at reception (``use_sim_time`` honoured), the publish time the DDS source
timestamp (the reception time under the EventsExecutor of ``main()``, see Throughput).

Crash safety
------------
The bag is flushed every ``flush_period`` seconds of wall time (an MCAP chunk with its message
indexes, or an sqlite3 commit). If the process is killed, :func:`flexarm_ros.io.bags.read_bag`
(through :func:`~flexarm_ros.io.bags.recover`) reads every message up to the last flush; the
loss window is at most one flush period plus what is still queued in DDS. Measured here
(test_recorder.py, 2 loaded cores): kill -9 while recording ``joint_states`` at 1 kHz with
``flush_period`` 0.1 s lost the last 40–62 messages (40–62 ms); every message reported as
flushed in ``~/status`` was read back.

Throughput
----------
Under ``rclpy.spin``'s SingleThreadedExecutor a subscription callback also takes the messages
already queued on its subscription (``drain_limit``), so bursts cost one executor round. The
node's ``main()`` spins it with the EventsExecutor instead (``RecorderNode(message_info=False)``),
which costs less per message than a SingleThreadedExecutor round: it queues one event per
message and takes each message itself, so there the callback writes one message and returns.
That executor (rclpy 7.1 wheels) cannot call callbacks that take message info
("SystemError: null argument to internal routine"), so under it the publish time written is
the reception time, not the DDS source timestamp. Measured here (under ``rclpy.spin`` with
draining, before ``main()`` moved to the EventsExecutor): ``joint_states`` + ``accel``
at 5 kHz each (best effort, 10 000 messages/s) recorded 99.5 % / 99.99 % of the messages with
about half a core; at 2 kHz each from reliable publishers with a history deeper than the burst
(depth 2000), 100 %. A reliable publisher's keep-last history must hold a burst: with depth
100 about 5 % were overwritten before they were acknowledged.

Services (std_srvs/Trigger)
---------------------------
``~/start`` opens a new bag (``output``, or ``output_1``, ``output_2`` … if it exists),
``~/stop`` closes it (summary and ``metadata.yaml``), ``~/split`` continues in the next storage
file of the same bag. With ``autostart`` (default) recording starts at once.

``~/status`` (std_msgs/String, JSON, published after every flush and every discovery round):
recording, bag, file, messages written, flushed, per-topic counts and flushed counts, subscribed
topics with type and reliability, topics still waiting for a publisher, and
``detected_losses``.

Detected losses
---------------
DDS does not tell a reader what a keep-last history overwrote before delivery. For the topics
of ``loss_topics`` (one stamped message per sample: ``joint_states``, ``accel``, ``torque_cmd``,
``/clock``) the recorder counts the messages missing between consecutive header stamps
(:class:`flexarm_ros.io.losses.StampLossDetector`: period = median stamp step, a step of m
periods = m − 1 lost, re-sent stamps counted as duplicates). The counts per topic are in
``~/status`` (``detected_losses``) and in the bag's ``metadata.yaml`` under ``custom_data``
``flexarm_ros.detected_losses`` (JSON), refreshed at every flush; the first new loss is logged
as a warning (throttled).

Killed recorder
---------------
Every flush leaves a bag that rosbags and ``ros2 bag`` open as it stands (MCAP live summary and
an interim ``metadata.yaml``, see :mod:`flexarm_ros.io.bags`); ``flexarm bag recover BAG`` makes
it a closed bag.
"""

from __future__ import annotations

import functools
import importlib
import json
import time
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.errors import FlexarmError
from flexarm_ros.io.bags import BagWriter, find_msgdef
from flexarm_ros.io.losses import StampLossDetector, stamp_ns
from flexarm_ros.nodes._common import declare, run_node

__all__ = ["DEFAULT_LOSS_TOPICS", "DEFAULT_TOPICS", "RecorderNode", "main", "offered_qos"]

#: Everything the flexarm graph publishes (relative names; ``/clock`` is global).
DEFAULT_TOPICS = (
    "joint_states",
    "accel",
    "torque_cmd",
    "velocity_setpoint",
    "excitation/signal",
    "excitation/design",
    "velocity_controller/state",
    "frf_estimator/frf",
    "tuner/result",
    "/clock",
    "plant_sim/status",
)


#: Topics with one stamped message per sample, checked for lost messages (stamp gaps).
DEFAULT_LOSS_TOPICS = ("joint_states", "accel", "torque_cmd", "/clock")

#: ``custom_data`` key of the bag's ``metadata.yaml`` with the detected losses (JSON).
LOSSES_KEY = "flexarm_ros.detected_losses"


def _qos_time(duration: Any) -> QosTime:  # noqa: ANN401 - rclpy Duration
    ns = int(duration.nanoseconds)
    ns = min(max(ns, 0), 9223372036854775807)
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec, nsec)


def offered_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile (as offered by a publisher) → the rosbags record kept in the bag."""
    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _qos_time(profile.deadline),
        _qos_time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def _message_class(msgtype: str) -> Any:  # noqa: ANN401 - a generated message class
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class RecorderNode(Node):
    """Record the configured topics to a rosbag2 bag (see the module docstring)."""

    def __init__(self, *, message_info: bool = True, **kwargs: Any) -> None:  # noqa: ANN401
        """``message_info``: subscribe with message info (DDS source timestamps as publish times)
        and drain queues in the callback, for ``rclpy.spin``; False for the EventsExecutor."""
        super().__init__("recorder", **kwargs)
        self.message_info = message_info
        self._declare_parameters()
        self._wanted = {self._resolve(t): t for t in self.topics}
        self._fixed_types = {}
        for item in self.topic_types:
            topic, sep, typ = item.partition("=")
            if not sep or not typ:
                msg = (f"Parameter 'topic_types' entries must be 'topic=pkg/msg/Type', "
                       f"got {item!r}.")
                raise FlexarmError(msg)
            self._fixed_types[self._resolve(topic.strip())] = typ.strip()
        self._subs: dict[str, tuple[Any, str, ReliabilityPolicy, tuple[Qos, ...]]] = {}
        self._msgdefs: dict[str, tuple[str, str]] = {}
        self._ids: dict[str, int] = {}
        self._skipped: dict[str, str] = {}
        self._writer: BagWriter | None = None
        self._bag_index = 0
        self._flushed_topics: dict[str, int] = {}
        self._last_flush = 0.0
        self._closed: list[str] = []
        self._loss_topics = {self._resolve(t) for t in self.loss_topics}
        self._losses: dict[str, StampLossDetector] = {}
        self._warned_missing = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._pub_status = self.create_publisher(String, "~/status", 10)
        self.create_service(Trigger, "~/start", self._srv_start)
        self.create_service(Trigger, "~/stop", self._srv_stop)
        self.create_service(Trigger, "~/split", self._srv_split)
        self.create_timer(self.flush_period, self._flush, clock=steady)
        self.create_timer(self.discovery_period, self._discover, clock=steady)
        if self.autostart:
            self.start()
        self._discover()
        self.get_logger().info(
            f"recorder: {len(self._wanted)} topics, storage {self.storage}, flush every "
            f"{self.flush_period:g} s, {'recording' if self._writer else 'idle'}"
        )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        self.topics = list(declare(
            self, "topics", list(DEFAULT_TOPICS),
            "Topics to record (relative names resolve in the node's namespace).", read_only=True,
        ))
        self.topic_types = list(declare(
            self, "topic_types", [""],
            "Optional fixed types, 'topic=pkg/msg/Type'; other topics take the graph's type.",
            read_only=True,
        ))
        self.topic_types = [t for t in self.topic_types if t]
        self.loss_topics = [t for t in declare(
            self, "loss_topics", list(DEFAULT_LOSS_TOPICS),
            "Recorded topics with one stamped message per sample: gaps in their header stamps "
            "are counted as lost messages (~/status 'detected_losses', metadata.yaml).",
            read_only=True,
        ) if t]
        self.output = str(declare(
            self, "output", "",
            "Bag directory ('' = flexarm_<date>-<time>); _1, _2 … appended if it exists.",
        ))
        self.storage = str(declare(self, "storage", "mcap", "Storage plugin: mcap or sqlite3.",
                                   read_only=True))
        self.compression = str(declare(self, "compression", "none",
                                       "MCAP chunk compression: none, zstd or lz4.",
                                       read_only=True))
        self.autostart = bool(declare(self, "autostart", True,
                                      "Start recording when the node starts.", read_only=True))
        self.flush_period = float(declare(
            self, "flush_period", 0.1,
            "Wall time between flushes [s]: the crash loss window.", read_only=True,
            low=1e-3, high=60.0,
        ))
        self.discovery_period = float(declare(
            self, "discovery_period", 0.5, "Wall time between graph look-ups [s].",
            read_only=True, low=1e-2, high=60.0,
        ))
        self.qos_depth = int(declare(self, "qos_depth", 1000,
                                     "History depth of the recording subscriptions.",
                                     read_only=True, low=1, high=1_000_000))
        self.chunk_size = int(declare(self, "chunk_size", 1 << 20,
                                      "MCAP chunk size [bytes].", read_only=True,
                                      low=1024, high=1 << 30))
        self.drain_limit = int(declare(
            self, "drain_limit", 1000,
            "Queued messages taken per wake-up of a subscription (1 = one per executor round).",
            read_only=True, low=1, high=1_000_000,
        ))
        # Draining and message info need the SingleThreadedExecutor (see the module docstring).
        self._drain = self.drain_limit > 1 and self.message_info
        self.fsync = bool(declare(self, "fsync", False,
                                  "fsync at every flush (survive power loss).", read_only=True))
        if self.storage not in ("mcap", "sqlite3"):
            msg = f"Parameter 'storage' must be 'mcap' or 'sqlite3', got {self.storage!r}."
            raise FlexarmError(msg)
        if self.compression not in ("none", "zstd", "lz4"):
            msg = f"Parameter 'compression' must be none, zstd or lz4, got {self.compression!r}."
            raise FlexarmError(msg)

    def _resolve(self, topic: str) -> str:
        if topic.startswith("/"):
            return topic
        if topic.startswith("~/"):
            topic = f"{self.get_name()}/{topic[2:]}"
        ns = self.get_namespace().rstrip("/")
        return f"{ns}/{topic}"

    # ------------------------------------------------------------ recording
    def _next_path(self) -> Path:
        base = Path(self.output) if self.output else Path(
            time.strftime("flexarm_%Y%m%d-%H%M%S")
        )
        while True:
            path = base if self._bag_index == 0 else base.with_name(
                f"{base.name}_{self._bag_index}")
            self._bag_index += 1
            if not path.exists():
                return path

    def start(self) -> Path:
        """Open a new bag and register the subscribed topics; returns its path."""
        if self._writer is not None:
            msg = f"Already recording to {str(self._writer.path)!r}."
            raise FlexarmError(msg)
        writer = BagWriter(self._next_path(), storage=self.storage,
                           compression=self.compression, chunk_size=self.chunk_size,
                           fsync=self.fsync)
        writer.open()
        self._writer = writer
        self._ids = {}
        self._flushed_topics = {}
        self._losses = {}
        self._warned_missing = 0
        for topic in self._subs:
            self._register(topic)
        self.get_logger().info(f"recording to {writer.path}")
        return writer.path

    def stop(self) -> tuple[Path, int]:
        """Close the bag; returns its path and message count."""
        if self._writer is None:
            msg = "Not recording."
            raise FlexarmError(msg)
        writer, self._writer = self._writer, None
        self._ids = {}
        self._note_losses(writer)
        count = writer.message_count
        path = writer.close()
        self._closed.append(str(path))
        self.get_logger().info(f"closed {path} with {count} messages")
        return path, count

    def _register(self, topic: str) -> None:
        assert self._writer is not None
        _, msgtype, _, qos = self._subs[topic]
        msgdef, rihs01 = self._msgdefs[msgtype]
        self._ids[topic] = self._writer.add_topic(
            topic, msgtype, offered_qos=qos, msgdef=msgdef, rihs01=rihs01
        )
        if topic in self._loss_topics:
            self._losses[topic] = StampLossDetector()

    def _on_message(self, topic: str, data: bytes, info: Any = None) -> None:  # noqa: ANN401
        """Write the message, then drain what else is queued on the subscription.

        Taking the queued messages directly (``Subscription.handle.take_message``, what the
        executor itself calls) instead of one executor round per message divides the rclpy
        overhead per message by the burst length (plant_sim publishes in bursts).
        """
        writer = self._writer
        tid = self._ids.get(topic)
        losses = self._losses.get(topic)
        sub = self._subs[topic][0] if topic in self._subs and self._drain else None
        clock = self.get_clock()
        for _ in range(self.drain_limit):
            if writer is not None and tid is not None:
                now = clock.now().nanoseconds
                source = info.get("source_timestamp") if isinstance(info, dict) else None
                writer.write(tid, now, data, publish_time=int(source) if source else now)
                if losses is not None:
                    stamp = stamp_ns(data)
                    if stamp is not None:
                        losses.add(stamp)
            if sub is None:
                return
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, True)
            if taken is None:
                return
            data, info = taken

    def _on_message_only(self, topic: str, data: bytes) -> None:
        self._on_message(topic, data, None)

    def _flush(self) -> None:
        if self._writer is None:
            return
        try:
            self._note_losses(self._writer)
            self._writer.flush()
        except (OSError, FlexarmError) as err:
            self.get_logger().error(f"flush of {self._writer.path} failed: {err}")
            return
        self._flushed_topics = self._writer.topic_counts()
        self._last_flush = time.time()
        self._publish_status()

    # ------------------------------------------------------------ discovery
    def _discover(self) -> None:
        graph = dict(self.get_topic_names_and_types())
        for topic in self._wanted:
            types = graph.get(topic)
            if not types:
                continue
            fixed = self._fixed_types.get(topic)
            if fixed is not None and fixed not in types:
                self._skip(topic, f"its publishers' types {types!r} differ from {fixed!r}")
                continue
            msgtype = fixed or types[0]
            if len(types) > 1 and fixed is None:
                self._skip(topic, f"it has several types {types!r}; set 'topic_types'", warn=True)
            infos = [i for i in self.get_publishers_info_by_topic(topic)
                     if i.topic_type == msgtype]
            if not infos:
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for i in infos)
            reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
            offered = tuple(offered_qos(i.qos_profile) for i in infos)
            current = self._subs.get(topic)
            if current is not None:
                if current[2] == ReliabilityPolicy.RELIABLE and not reliable:
                    self.get_logger().warn(
                        f"{topic}: a best-effort publisher appeared; re-subscribing best effort")
                    self.destroy_subscription(current[0])
                    del self._subs[topic]
                else:
                    continue
            self._subscribe(topic, msgtype, reliability, infos, offered)
        if self._writer is None:
            self._publish_status()

    def _skip(self, topic: str, reason: str, *, warn: bool = True) -> None:
        if self._skipped.get(topic) != reason and warn:
            self.get_logger().warn(f"{topic}: {reason}")
        self._skipped[topic] = reason

    def _subscribe(
        self, topic: str, msgtype: str, reliability: ReliabilityPolicy, infos: list[Any],
        offered: tuple[Qos, ...],
    ) -> None:
        try:
            cls = _message_class(msgtype)
            if msgtype not in self._msgdefs:
                self._msgdefs[msgtype] = find_msgdef(msgtype)
        except (ImportError, AttributeError, ValueError, FlexarmError) as err:
            self._skip(topic, f"type {msgtype!r} is not available here ({err}); not recorded")
            return
        durable = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.qos_depth,
            reliability=reliability,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE,
            liveliness=LivelinessPolicy.AUTOMATIC,
        )
        if self.message_info:
            callback = functools.partial(self._on_message, topic)
        else:  # a one-argument callback: the EventsExecutor of rclpy 7.1 passes no message info
            callback = functools.partial(self._on_message_only, topic)
        sub = self.create_subscription(cls, topic, callback, qos, raw=True)
        self._subs[topic] = (sub, msgtype, reliability, offered)
        self._skipped.pop(topic, None)
        if self._writer is not None and topic not in self._ids:
            self._register(topic)
        self.get_logger().info(
            f"recording {topic} [{msgtype}], {reliability.name.lower()}"
            f"{', transient local' if durable else ''}"
        )

    # ------------------------------------------------------------ services, status
    def _srv_start(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        try:
            path = self.start()
        except (FlexarmError, OSError) as err:
            res.success, res.message = False, str(err)
            return res
        res.success, res.message = True, str(path)
        return res

    def _srv_stop(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        try:
            path, count = self.stop()
        except (FlexarmError, OSError) as err:
            res.success, res.message = False, str(err)
            return res
        res.success, res.message = True, f"{path} ({count} messages)"
        return res

    def _srv_split(self, _req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        if self._writer is None:
            res.success, res.message = False, "Not recording."
            return res
        try:
            path = self._writer.split()
        except (FlexarmError, OSError) as err:
            res.success, res.message = False, str(err)
            return res
        self._flushed_topics = self._writer.topic_counts()
        res.success, res.message = True, str(path)
        return res

    def detected_losses(self) -> dict[str, dict[str, float | int]]:
        """Per loss-checked topic of the open bag: received, missing, gaps, duplicates, …"""
        return {topic: det.as_dict() for topic, det in sorted(self._losses.items())}

    def _note_losses(self, writer: BagWriter) -> None:
        """Put the detected losses into the bag's metadata; warn about new ones."""
        losses = self.detected_losses()
        writer.custom_data[LOSSES_KEY] = json.dumps(losses, sort_keys=True)
        missing = sum(int(v["missing"]) for v in losses.values())
        if missing > self._warned_missing:
            self._warned_missing = missing
            worst = max(losses.items(), key=lambda kv: kv[1]["missing"])
            self.get_logger().warn(
                f"{missing} messages lost before the recorder got them (stamp gaps; most on "
                f"{worst[0]}: {worst[1]['missing']} in {worst[1]['gaps']} gaps); a publisher's "
                "history is shorter than the recorder's stall",
                throttle_duration_sec=5.0,
            )

    def status(self) -> dict[str, Any]:
        """The ``~/status`` document."""
        writer = self._writer
        return {
            "recording": writer is not None,
            "bag": str(writer.path) if writer else None,
            "file": str(writer.current_file) if writer else None,
            "messages": writer.message_count if writer else 0,
            "flushed": writer.flushed_count if writer else 0,
            "topic_counts": writer.topic_counts() if writer else {},
            "flushed_topic_counts": dict(self._flushed_topics),
            "last_flush_time": self._last_flush,
            "flush_period": self.flush_period,
            "subscribed": {t: {"type": s[1], "reliability": s[2].name.lower()}
                           for t, s in self._subs.items()},
            "waiting": sorted(t for t in self._wanted if t not in self._subs),
            "skipped": dict(self._skipped),
            "closed_bags": list(self._closed),
            "detected_losses": self.detected_losses(),
        }

    def _publish_status(self) -> None:
        self._pub_status.publish(String(data=json.dumps(self.status())))

    def destroy_node(self) -> None:
        """Close the bag (summary and metadata.yaml) before the node goes."""
        if self._writer is not None:
            try:
                self.stop()
            except (FlexarmError, OSError) as err:
                self.get_logger().error(f"closing the bag failed: {err}")
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros recorder``."""
    run_node(functools.partial(RecorderNode, message_info=False), "recorder", args)


if __name__ == "__main__":
    main()
