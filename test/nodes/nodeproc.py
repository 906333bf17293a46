"""Test helper: run flexarm_ros nodes as separate processes and talk to them from the test.

``Processes`` starts ``python -m flexarm_ros.nodes.<node> --ros-args ...`` (or any command) with
the test's environment (the DDS isolation of test/conftest.py is inherited through
``ROS_DOMAIN_ID`` / ``ROS_AUTOMATIC_DISCOVERY_RANGE``), logs to files, and stops exactly the
processes it started (SIGINT, then kill). ``Probe`` is rclpy in the test process in its own
context: it records topics (wall receive time + message), publishes, waits on predicates and
calls parameter services (``AsyncParameterClient``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Callable

ROOT = Path(__file__).resolve().parents[2]


def node_env() -> dict[str, str]:
    """Environment of a node process: the test's, with the checkout on PYTHONPATH."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])]
    )
    env["PYTHONUNBUFFERED"] = "1"
    return env


def node_command(node: str, *ros_args: str, params_file: Path | None = None) -> list[str]:
    """``python -m flexarm_ros.nodes.<node> --ros-args [--params-file F] <ros_args>``."""
    cmd = [sys.executable, "-m", f"flexarm_ros.nodes.{node}", "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    return [*cmd, *ros_args]


def params(**values: object) -> list[str]:
    """``-p name:=value`` arguments; ``__`` in a keyword stands for ``.`` (``gains__p``)."""
    out: list[str] = []
    for key, value in values.items():
        text: object = value
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, float) and value in (float("inf"), float("-inf")):
            text = ".inf" if value > 0 else "-.inf"
        out += ["-p", f"{key.replace('__', '.')}:={text}"]
    return out


class Processes:
    """Processes started by one test; :meth:`stop_all` ends exactly those."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, cmd: list[str], name: str) -> subprocess.Popen[bytes]:
        """Start ``cmd`` with stdout/stderr in ``<log_dir>/<name>.out/.err``."""
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=node_env(),
            stdout=(self.log_dir / f"{name}.out").open("wb"),
            stderr=(self.log_dir / f"{name}.err").open("wb"),
        )
        self.started[name] = proc
        return proc

    def log(self, name: str) -> str:
        """Everything process ``name`` wrote so far (stdout then stderr)."""
        return "".join(
            (self.log_dir / f"{name}{ext}").read_text(errors="replace") for ext in (".out", ".err")
        )

    def stop(self, name: str, *, sig: int = signal.SIGINT, timeout: float = 5.0) -> int:
        """Stop process ``name`` (signal, then kill after ``timeout``); return its exit code."""
        proc = self.started[name]
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait(timeout=timeout)

    def stop_all(self) -> None:
        """Stop every process still running (SIGINT to all first, then wait/kill each)."""
        for proc in self.started.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for name in self.started:
            self.stop(name)


class Probe:
    """rclpy in the test process, in its own context (one node, one executor)."""

    def __init__(self, name: str = "test_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[str, Any] = {}
        self._subscriptions: list[Any] = []

    # ------------------------------------------------------------------ topics
    def record(self, topic: str, msg_type: type, qos: Any) -> list[tuple[float, Any]]:
        """Subscribe ``topic``; return the list that receives ``(time.monotonic(), msg)``."""
        store: list[tuple[float, Any]] = []
        self._subscriptions.append(self.node.create_subscription(
            msg_type, topic, lambda msg: store.append((time.monotonic(), msg)), qos
        ))
        return store

    def subscribe(
        self, topic: str, msg_type: type, qos: Any, callback: Callable[[Any], None]
    ) -> None:
        """Subscribe ``topic`` with ``callback``."""
        self._subscriptions.append(self.node.create_subscription(msg_type, topic, callback, qos))

    def publisher(self, topic: str, msg_type: type, qos: Any) -> Any:
        """Create a publisher on ``topic``."""
        return self.node.create_publisher(msg_type, topic, qos)

    # --------------------------------------------------------------- spinning
    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` of wall time."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0.0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def spin_until(self, predicate: Callable[[], bool], timeout: float, what: str) -> float:
        """Spin until ``predicate()`` holds; return the time taken (AssertionError on timeout)."""
        start = time.monotonic()
        while not predicate():
            if time.monotonic() - start > timeout:
                msg = f"timed out after {timeout} s waiting for {what}"
                raise AssertionError(msg)
            self.executor.spin_once(timeout_sec=0.01)
        return time.monotonic() - start

    def spin_while_progressing(
        self, predicate: Callable[[], bool], progress: Callable[[], object], stall: float,
        what: str,
    ) -> float:
        """Spin until ``predicate()`` holds, failing when ``progress()`` (e.g. the number of
        samples received) has not changed for ``stall`` s: a limit against a stalled run that
        does not depend on how fast a loaded machine runs it."""
        start = last_change = time.monotonic()
        seen = progress()
        while not predicate():
            now = time.monotonic()
            if (current := progress()) != seen:
                seen, last_change = current, now
            elif now - last_change > stall:
                msg = f"no progress for {stall} s while waiting for {what} (at {seen})"
                raise AssertionError(msg)
            self.executor.spin_once(timeout_sec=0.01)
        return time.monotonic() - start

    def wait_for_endpoints(
        self, *, subscribers: dict[str, int] | None = None,
        publishers: dict[str, int] | None = None, timeout: float = 90.0,
    ) -> None:
        """Wait until each topic has at least the given numbers of subscribers/publishers.

        (The waits on endpoints allow 90 s: a node's start-up, mostly imports, took 30-60 s on
        this 2-core machine under the load of parallel test runs.)
        """
        subs = subscribers or {}
        pubs = publishers or {}

        def ready() -> bool:
            return all(self.node.count_subscribers(t) >= n for t, n in subs.items()) and all(
                self.node.count_publishers(t) >= n for t, n in pubs.items()
            )

        self.spin_until(ready, timeout, f"endpoints subscribers={subs} publishers={pubs}")

    def wait_matched(self, publisher: Any, count: int = 1, timeout: float = 90.0) -> None:
        """Wait until ``publisher`` is matched with ``count`` subscriptions, then 0.3 s more.

        The graph (:meth:`wait_for_endpoints`) shows a subscription before the DDS endpoints
        are matched; samples written in between are lost.
        """
        self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout,
                        f"{count} matched subscription(s) of {publisher.topic_name}")
        self.spin_for(0.3)

    def wait_subscriptions_matched(self, topics: dict[str, int], timeout: float = 90.0) -> None:
        """Wait until each of the probe's subscriptions on ``topics`` is matched with at least
        the given number of publishers (DDS matching, not the graph), then 0.3 s more.

        A volatile reader gets only what a writer publishes after the two matched, so a test
        that asserts every sample of a topic waits for this before the node starts publishing.
        """
        def ready() -> bool:
            for topic, n in topics.items():
                subs = [s for s in self._subscriptions if s.topic_name == topic]
                if not subs or min(s.get_publisher_count() for s in subs) < n:
                    return False
            return True

        self.spin_until(ready, timeout, f"matched publishers {topics}")
        self.spin_for(0.3)  # (the writer's side of the match may follow a moment later)

    # ------------------------------------------------------------- parameters
    def _client(self, node_name: str) -> Any:
        from rclpy.parameter_client import AsyncParameterClient

        if node_name not in self._clients:
            client = AsyncParameterClient(self.node, node_name)
            assert client.wait_for_services(timeout_sec=20.0), f"{node_name} parameter services"
            self._clients[node_name] = client
        return self._clients[node_name]

    def _wait(self, future: Any, timeout: float = 15.0) -> Any:
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "parameter service did not answer"
        return future.result()

    def set_parameters(self, node_name: str, values: dict[str, Any], *, atomic: bool) -> Any:
        """Set parameters of ``node_name``: a SetParametersResult (atomic) or a list of them."""
        from rclpy.parameter import Parameter

        plist = [Parameter(name, value=value) for name, value in values.items()]
        client = self._client(node_name)
        if atomic:
            return self._wait(client.set_parameters_atomically(plist)).result
        return list(self._wait(client.set_parameters(plist)).results)

    def get_parameters(self, node_name: str, names: list[str]) -> dict[str, Any]:
        """Current values of the parameters ``names`` of ``node_name``."""
        from rclpy.parameter import parameter_value_to_python

        response = self._wait(self._client(node_name).get_parameters(names))
        values = response.values
        return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()  # the parameter clients go with the node
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def processes_fixture(tmp_path: Path) -> Any:
    """Pytest fixture body: the :class:`Processes` of one test, stopped at teardown.

    ``procs = pytest.fixture(processes_fixture)`` in a conftest (test/faults/conftest.py).
    """
    p = Processes(tmp_path)
    yield p
    p.stop_all()


def probe_fixture(request: Any) -> Any:  # noqa: ANN401 - pytest's FixtureRequest
    """Pytest fixture body: a :class:`Probe` named after the test module, closed at teardown
    (see processes_fixture)."""
    side = Probe(f"{request.module.__name__.rsplit('.', 1)[-1]}_probe")
    yield side
    side.close()
