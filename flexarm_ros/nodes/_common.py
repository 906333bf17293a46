"""Helpers shared by the flexarm_ros nodes: QoS profiles, parameter declaration, message packing.

This is the only place where arrays and messages are converted into each other.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any, Literal

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.qos_overriding_options import QoSOverridingOptions

from flexarm_ros.io.loop_topics import LOOP_TOPICS, QosSpec, TimingMode, loop_qos

__all__ = [
    "MOTOR_JOINT",
    "RECORDED_DEPTH",
    "clock_qos",
    "command_qos",
    "declare",
    "declare_graph_parameters",
    "loop_publisher",
    "loop_subscription",
    "run_node",
    "spin_events",
    "stamp_to_ns",
    "warn_same_name",
]

#: Joint name used in every JointState of the graph.
MOTOR_JOINT = "motor_joint"
#: Frame of the arm accelerometer (x radial outward, y tangential, z along the rotation axis).
ACCEL_FRAME = "arm_accelerometer"


#: History depth of every reliable per-sample topic the recorder or the estimator reads: a
#: reliable keep-last writer overwrites what a stalled reader has not acknowledged, so the
#: history must hold the reader's worst stall (1000 samples = 0.2 s at 5 kHz; with depth 10 a
#: recorder stopped (SIGSTOP) for 0.5 s lost 16 of 1500 torque_cmd messages at 1 kHz; with 1000
#: none, test_recorder.py).
RECORDED_DEPTH = 1000


def command_qos() -> QoSProfile:
    """QoS of command topics (``torque_cmd``, setpoints): reliable, keep last
    :data:`RECORDED_DEPTH` (they are recorded)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=RECORDED_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
    )


def clock_qos() -> QoSProfile:
    """QoS of ``/clock`` from a lock-step plant: reliable, keep last :data:`RECORDED_DEPTH`."""
    return command_qos()


def qos_profile(spec: QosSpec) -> QoSProfile:
    """The rclpy profile of a :class:`~flexarm_ros.io.loop_topics.QosSpec` (volatile, keep last)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
    )


def declare_graph_parameters(node: Node, sample_rate: float = 5000.0) -> tuple[TimingMode, float]:
    """Declare the two parameters every loop node shares with its graph (read-only).

    ``timing_mode`` decides the QoS of the loop topics (:func:`flexarm_ros.io.loop_topics.loop_qos`)
    and ``sample_rate`` the sample grid; the launch files and ``flexarm demo`` pass one value of
    each to every node (:func:`flexarm_ros.io.loop_topics.graph_parameters`).
    """
    mode = declare(node, "timing_mode", "real_time",
                   "Timing mode of the graph: real_time or lock_step (the plant's; decides the "
                   "QoS of the loop topics); read-only.", read_only=True)
    rate = declare(node, "sample_rate", float(sample_rate),
                   "Sample rate of the graph [Hz] (the plant's / drive's); read-only.",
                   read_only=True, low=1.0, high=1e6)
    return TimingMode.parse(mode), float(rate)


def _incompatible_qos_warning(
    node: Node, topic: str, end: str, spec: QosSpec
) -> Callable[[Any], None]:
    """An incompatible-QoS event callback that warns once, naming topic and policies."""
    warned = False

    def callback(info: Any) -> None:  # noqa: ANN401 - rclpy's event info types
        nonlocal warned
        if warned:
            return
        warned = True
        try:
            policy = info.last_policy_kind.name
        except AttributeError:
            policy = str(getattr(info, "last_policy_kind", "?"))
        name = node.resolve_topic_name(topic)
        try:
            others = (node.get_publishers_info_by_topic(name) if end == "subscription"
                      else node.get_subscriptions_info_by_topic(name))
            reliable = ReliabilityPolicy.RELIABLE
            seen = sorted({
                f"{i.node_name}: "
                f"{'reliable' if i.qos_profile.reliability == reliable else 'best effort'}"
                for i in others
            })
        except Exception:  # noqa: BLE001 - the graph query is informative only
            seen = []
        other = "publisher" if end == "subscription" else "subscription"
        node.get_logger().warning(
            f"incompatible QoS on {name!r}: this {end} is {spec.describe()} and a {other} "
            f"does not match it (policy {policy}); {other}s seen: {', '.join(seen) or 'none'}. "
            "Give every node of the graph the same timing_mode."
        )

    return callback


def loop_publisher(node: Node, msg_type: Any, topic: str, timing_mode: TimingMode | str,
                   *, depth: int | None = None) -> Any:
    """A publisher of loop topic ``topic`` with the QoS of the rule, warning once on a mismatch."""
    spec = loop_qos(LOOP_TOPICS[topic], timing_mode, "publisher", depth=depth)
    events = PublisherEventCallbacks(
        incompatible_qos=_incompatible_qos_warning(node, topic, "publisher", spec))
    # qos_overrides./<topic>.publisher.* at start-up (e.g. a history that holds a whole run
    # for a reader that must get every sample); the rule's profile is the default
    return node.create_publisher(
        msg_type, topic, qos_profile(spec), event_callbacks=events,
        qos_overriding_options=QoSOverridingOptions.with_default_policies(),
    )


def loop_subscription(node: Node, msg_type: Any, topic: str, callback: Callable[[Any], None],
                      timing_mode: TimingMode | str, *, depth: int | None = None) -> Any:
    """A subscription of loop topic ``topic`` with the QoS of the rule.

    Warns once (naming topic and policies) when a publisher's QoS is incompatible.
    """
    spec = loop_qos(LOOP_TOPICS[topic], timing_mode, "subscriber", depth=depth)
    events = SubscriptionEventCallbacks(
        incompatible_qos=_incompatible_qos_warning(node, topic, "subscription", spec))
    return node.create_subscription(msg_type, topic, callback, qos_profile(spec),
                                    event_callbacks=events)


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    read_only: bool = False,
    low: float | None = None,
    high: float | None = None,
) -> Any:
    """Declare a parameter with a descriptor (unit in the description, optional range)."""
    desc = ParameterDescriptor(description=description, read_only=read_only)
    if isinstance(default, bool):
        pass
    elif isinstance(default, int) and (low is not None or high is not None):
        desc.integer_range = [
            IntegerRange(
                from_value=int(low if low is not None else -(2**63)),
                to_value=int(high if high is not None else 2**63 - 1),
                step=1,
            )
        ]
    elif isinstance(default, float) and (low is not None or high is not None):
        desc.floating_point_range = [
            FloatingPointRange(
                from_value=float(low if low is not None else -math.inf),
                to_value=float(high if high is not None else math.inf),
                step=0.0,
            )
        ]
    return node.declare_parameter(name, default, desc).value


def warn_same_name(node: Node, delay: float = 2.0) -> None:
    """Once, ``delay`` s (wall time) after start-up, log a warning if another node with this
    node's name and namespace is on the domain (its topics and parameter services would be
    shared with it: samples mix, parameter requests reach either)."""
    from rclpy.clock import Clock, ClockType  # noqa: PLC0415

    def check() -> None:
        timer.cancel()
        name, ns = node.get_name(), node.get_namespace()
        same = sum(1 for n, s in node.get_node_names_and_namespaces() if n == name and s == ns)
        if same > 1:
            fqn = node.get_fully_qualified_name()
            node.get_logger().warning(
                f"{same} nodes named {fqn} are on the domain: topics and parameter services "
                "are shared with the other one(s); stop all but one"
            )

    timer = node.create_timer(delay, check, clock=Clock(clock_type=ClockType.STEADY_TIME))


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def spin_events(node: Node) -> None:
    """Spin ``node`` with ``rclpy.experimental.EventsExecutor`` until SIGINT/SIGTERM or shutdown.

    The EventsExecutor runs a lock-step loop 2-3x faster than ``rclpy.spin``'s
    SingleThreadedExecutor (bench/bench_sim.py): the latter rebuilds its wait set in Python
    on every wake-up, which costs milliseconds per sample in a node with many entities. Two quirks of the rclpy 7.1.x wheels are handled
    here: its ``spin()`` and ``spin_until_future_complete`` without a timeout never run timers
    and do not return on shutdown (so it is spun in slices with a timeout), and a
    KeyboardInterrupt raised inside a callback run by it is logged as a fatal callback error
    (so SIGINT/SIGTERM only complete a future that ends the spin; install this with
    ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``).
    """
    import signal

    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    stop = Future()

    def request_stop(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal API
        if not stop.done():
            stop.set_result(signum)

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while rclpy.ok(context=node.context) and not stop.done():
            executor.spin_until_future_complete(stop, timeout_sec=0.5)
    finally:
        for sig, handler in previous.items():
            # after a Ctrl-C the shutdown has begun: a repeated SIGINT (ros2 launch sends its
            # own after the terminal's) is ignored instead of interrupting it (see run_node)
            quiet = sig == signal.SIGINT and stop.done()
            signal.signal(sig, signal.SIG_IGN if quiet else handler)
        executor.shutdown(timeout_sec=1.0)


def run_node(
    factory: Callable[[], Node],
    name: str,
    args: list[str] | None = None,
    *,
    executor: Literal["events", "single"] = "events",
) -> None:
    """The ``main()`` of every node: init, build, spin until Ctrl-C/SIGTERM, destroy, shut down.

    ``executor="events"`` spins with :func:`spin_events` (per-sample nodes);
    ``"single"`` with ``rclpy.spin`` (the tuner, whose coroutine service callback awaits
    parameter-client futures). A :class:`~flexarm_ros.errors.FlexarmError` raised while the node
    is built (bad parameters, unreadable files) is printed as ``ERROR: <name> cannot start: ...``
    and ends the process with exit code 2. ``destroy_node`` always runs, so nodes release what
    they hold there (the recorder closes its bag, the drive bridge disables the drive).

    Ctrl-C/SIGINT or SIGTERM ends the process quietly with exit code 0. Once the shutdown has
    begun SIGINT is ignored: ``ros2 launch`` interrupted in a terminal delivers the terminal's
    SIGINT to every node and then sends its own, which would otherwise raise
    ``KeyboardInterrupt`` inside ``destroy_node`` (a traceback, and resources left half
    released). SIGTERM keeps its default action, so launch's escalation still ends a node
    whose shutdown hangs.
    """
    import signal  # noqa: PLC0415

    from flexarm_ros.errors import FlexarmError  # noqa: PLC0415 - keep this module light

    if executor == "events":
        from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    else:
        rclpy.init(args=args)
    node = None
    try:
        node = factory()
        if executor == "events":
            spin_events(node)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except FlexarmError as err:
        what = "cannot start" if node is None else "stopped"
        sys.stderr.write(f"ERROR: {name} {what}: {err}\n")
        raise SystemExit(2) from err
    except RuntimeError:
        # SIGINT shuts the context down (rclpy's handler); an executor already waiting may then
        # fail with RCLError ("context is not valid") instead of ExternalShutdownException.
        if rclpy.ok():
            raise
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # shutdown has begun: a 2nd Ctrl-C is quiet
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        # rclpy's own handlers (executor="single") are uninstalled by the shutdown, which
        # restores Python's: keep ignoring until the process has exited
        signal.signal(signal.SIGINT, signal.SIG_IGN)
