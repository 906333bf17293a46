"""Start and stop the flexarm_ros node graph as separate processes (used by ``flexarm demo``).

Each node runs as ``python -m flexarm_ros.nodes.<node> --ros-args --params-file <config>/<node>.yaml
[--params-file <config>/demo.yaml] [-p ...] [-r ...]`` with its output in ``<logs>/<node>.log``.
The graph gets a DDS domain of its own, claimed with a lock file so that two demos (or a demo and
a test run) on one machine never share one, and discovery limited to localhost.
"""

from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from flexarm_ros.errors import FlexarmError

__all__ = ["GraphError", "NodeGraph", "claim_domain", "domain_is_empty", "graph_env"]


class GraphError(FlexarmError):
    """A node of the graph could not be started or ended unexpectedly."""


_PROBE = """
import sys, time, rclpy
rclpy.init()
node = rclpy.create_node("flexarm_domain_probe")
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
others = [n for n in node.get_node_names() if n != "flexarm_domain_probe"]
print(len(others))
"""


def domain_is_empty(domain: int, seconds: float = 1.5) -> bool:
    """True if no ROS node is seen on ``domain`` (localhost) within ``seconds`` of discovery."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE, str(seconds)], env=env,
                             capture_output=True, text=True, timeout=30.0, check=True)
    except (subprocess.SubprocessError, OSError):
        return False
    return out.stdout.strip().splitlines()[-1:] == ["0"]


def claim_domain(*, probe: bool = False) -> tuple[int, IO[str] | None]:
    """A free ROS_DOMAIN_ID in 1..100 and the open lock file that holds it (keep it open).

    The lock keeps other flexarm runs (demos, test runs) off the domain; with ``probe`` the
    domain must also show no ROS node at all (e.g. left over from a killed run).
    """
    lock_dir = Path(tempfile.gettempdir()) / "flexarm_ros_test_domains"
    lock_dir.mkdir(exist_ok=True)
    candidates = list(range(1, 101))
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        handle = (lock_dir / f"{domain}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        if probe and not domain_is_empty(domain):
            handle.close()
            continue
        return domain, handle
    msg = "No free ROS domain id in 1..100 (all locked or in use by other ROS nodes)."
    raise GraphError(msg)


@dataclass
class _Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log: IO[bytes]
    stopped: bool = False


@dataclass
class NodeGraph:
    """The node processes of one run."""

    config_dir: Path
    log_dir: Path
    env: dict[str, str]
    overrides: Path | None = None
    procs: dict[str, _Proc] = field(default_factory=dict)

    def start(self, node: str, *ros_args: str) -> None:
        """Start ``node`` with its YAML (and the overrides file), plus extra ``--ros-args``."""
        config = self.config_dir / f"{node}.yaml"
        if not config.is_file():
            msg = f"Configuration file {str(config)!r} for node {node!r} does not exist."
            raise GraphError(msg)
        cmd = [sys.executable, "-m", f"flexarm_ros.nodes.{node}", "--ros-args",
               "--params-file", str(config)]
        if self.overrides is not None:
            cmd += ["--params-file", str(self.overrides)]
        cmd += list(ros_args)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = (self.log_dir / f"{node}.log").open("wb")
        popen = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                 preexec_fn=_die_with_parent)
        self.procs[node] = _Proc(node, popen, log)

    def check(self) -> None:
        """Raise :class:`GraphError` naming the first node that has exited."""
        for proc in self.procs.values():
            code = proc.popen.poll()
            if code is not None and not proc.stopped:
                tail = _tail(self.log_dir / f"{proc.name}.log")
                msg = f"Node {proc.name!r} exited unexpectedly with code {code}.{tail}"
                raise GraphError(msg)

    def stop(self, node: str, timeout: float = 10.0) -> int | None:
        """End one node cleanly (SIGINT, then SIGKILL after ``timeout``); returns its exit code."""
        proc = self.procs.get(node)
        if proc is None:
            return None
        proc.stopped = True
        if proc.popen.poll() is None:
            proc.popen.send_signal(signal.SIGINT)
            try:
                proc.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait(timeout=5.0)
        proc.log.close()
        return proc.popen.returncode

    def stop_all(self, order: list[str] | None = None) -> dict[str, int | None]:
        """End every node, those in ``order`` first; returns the exit codes."""
        names = list(order or []) + [n for n in self.procs if n not in (order or [])]
        return {name: self.stop(name) for name in names if name in self.procs}


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the demo process dies, so no node outlives it (Linux)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _tail(path: Path, lines: int = 8) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()[-lines:]
    except OSError:
        return ""
    return ("\n  " + "\n  ".join(text)) if text else ""


def graph_env(domain: int) -> dict[str, str]:
    """Environment of the node processes: this one's, on ``domain``, localhost discovery only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([root, *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])])
    return env


def wait_until(predicate, timeout: float, graph: NodeGraph | None = None, poll=None) -> bool:  # noqa: ANN001
    """Call ``poll()`` until ``predicate()`` is true or ``timeout`` [s] passes; checks the graph."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if poll is not None:
            poll()
        if predicate():
            return True
        if graph is not None:
            graph.check()
    return bool(predicate())
