"""Build the package with ``colcon build`` and use the install the way ``ros2 run`` would.

The build goes to a temporary build/install/log base (nothing is written into the repository).
Executables are resolved as ``ros2 run flexarm_ros <exe>`` does: ``AMENT_PREFIX_PATH`` ->
the first prefix with ``share/ament_index/resource_index/packages/flexarm_ros`` ->
``<prefix>/lib/flexarm_ros/<exe>``. Then the installed ``flexarm`` command and the installed
``plant_sim`` node are run from the install (``PYTHONPATH`` = the install's site-packages, as
colcon's ``setup.bash`` would set it); ``plant_sim`` must publish ``joint_states`` and ``accel``
and exit cleanly on SIGINT. (ros2cli is not available as wheels, so ``ros2 run`` itself is not.)
"""

from __future__ import annotations

import ast
import configparser
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "flexarm_ros"
VENV = Path(sys.prefix)
PYTHON_DIR = f"python{sys.version_info.major}.{sys.version_info.minor}"
BUILD_TIMEOUT = 300.0  # [s] colcon build (about 2 s when idle)
NODE_START_TIMEOUT = 120.0  # [s] plant_sim builds its ROM family before publishing
MESSAGES_WANTED = 5


def setup_py_nodes() -> list[str]:
    """The literal ``NODES = [...]`` of setup.py."""
    tree = ast.parse((REPO / "setup.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "NODES" for t in node.targets
        ):
            return list(ast.literal_eval(node.value))
    pytest.fail("setup.py has no top-level assignment 'NODES = [...]'.")


@dataclass(frozen=True)
class Install:
    """A colcon install of the package (isolated layout: one prefix per package)."""

    base: Path
    prefix: Path
    site_packages: Path

    @property
    def ament_prefix_path(self) -> str:
        return f"{self.prefix}{os.pathsep}{VENV}"

    def env(self) -> dict[str, str]:
        """Environment of a shell that sourced the install on top of the venv."""
        env = dict(os.environ)  # keeps ROS_DOMAIN_ID / ROS_AUTOMATIC_DISCOVERY_RANGE of conftest
        env["AMENT_PREFIX_PATH"] = self.ament_prefix_path
        env["PYTHONPATH"] = str(self.site_packages)
        env["PYTHONUNBUFFERED"] = "1"
        env["MPLBACKEND"] = "Agg"
        return env


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Install:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.is_file():
        found = shutil.which("colcon")
        assert found, "colcon is not installed (colcon-common-extensions, requirements.txt)"
        colcon = Path(found)
    work = tmp_path_factory.mktemp("colcon")
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH")}
    env["COLCON_HOME"] = str(work / "colcon_home")  # no user-level defaults.yaml
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    before = {p.name for p in REPO.iterdir()}
    result = subprocess.run(
        [
            str(colcon),
            "--log-base",
            str(work / "log"),
            "build",
            "--base-paths",
            str(REPO),
            "--build-base",
            str(work / "build"),
            "--install-base",
            str(work / "install"),
            "--event-handlers",
            "console_direct+",
            "desktop_notification-",
            "status-",
        ],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT,
        check=False,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"colcon build failed:\n{output[-6000:]}"
    assert f"Finished <<< {PACKAGE}" in output, output[-3000:]
    created = {p.name for p in REPO.iterdir()} - before
    litter = created & {"build", "install", "log", f"{PACKAGE}.egg-info"}
    assert not litter, f"colcon build wrote {sorted(litter)!r} into the repository"
    prefix = work / "install" / PACKAGE
    return Install(
        base=work / "install",
        prefix=prefix,
        site_packages=prefix / "lib" / PYTHON_DIR / "site-packages",
    )


def _entry_points(install: Install) -> dict[str, str]:
    """console_scripts of the installed egg-info: name -> 'module:function'."""
    [egg_info] = install.site_packages.glob(f"{PACKAGE}-*.egg-info")
    parser = configparser.ConfigParser()
    parser.read(egg_info / "entry_points.txt", encoding="utf-8")
    return dict(parser["console_scripts"])


def test_install_registers_the_package_in_the_ament_index(install: Install) -> None:
    marker = install.prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    assert marker.is_file()
    assert (install.prefix / "share" / PACKAGE / "package.xml").read_bytes() == (
        REPO / "package.xml"
    ).read_bytes()


def test_install_ships_config_and_launch_files(install: Install) -> None:
    share = install.prefix / "share" / PACKAGE
    for sub, pattern in (("config", "*.yaml"), ("launch", "*.launch.py")):
        source = {p.name for p in (REPO / sub).glob(pattern)}
        installed = {p.name for p in (share / sub).glob(pattern)}
        assert installed == source, f"share/{PACKAGE}/{sub}: {installed!r} != {source!r}"
        for name in source:
            assert (share / sub / name).read_bytes() == (REPO / sub / name).read_bytes()
    assert {p.name for p in (share / "config").glob("*.yaml")}, "no config/*.yaml installed"


def test_installed_entry_points_are_the_nodes_and_flexarm(install: Install) -> None:
    scripts = _entry_points(install)
    nodes = setup_py_nodes()
    expected = {node: f"{PACKAGE}.nodes.{node}:main" for node in nodes}
    expected["flexarm"] = f"{PACKAGE}.cli.main:main"
    assert scripts == expected


def test_executables_resolve_like_ros2_run(
    install: Install, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ament_index_python.packages import get_package_prefix

    monkeypatch.setenv("AMENT_PREFIX_PATH", install.ament_prefix_path)
    prefix = Path(get_package_prefix(PACKAGE))
    assert prefix == install.prefix  # found in the install, before the venv prefix
    lib = prefix / "lib" / PACKAGE
    assert lib.is_dir(), (
        f"{lib} missing: console scripts must install to lib/{PACKAGE} (setup.cfg [install] "
        f"install_scripts), not bin/ where ros2 run does not look"
    )
    # `ros2 pkg executables`: every executable file in <prefix>/lib/<package>.
    executables = {p.name for p in lib.iterdir() if p.is_file() and os.access(p, os.X_OK)}
    assert executables == set(_entry_points(install))
    for exe in executables:
        first_line = (lib / exe).read_text(encoding="utf-8").splitlines()[0]
        assert first_line.startswith("#!"), f"{exe}: no shebang"
        interpreter = Path(first_line[2:].strip())
        assert interpreter.resolve() == Path(sys.executable).resolve(), (
            f"{exe}: shebang {first_line!r} is not this venv's python {sys.executable}"
        )


def test_install_contains_every_source_module(install: Install) -> None:
    source_root = REPO / PACKAGE
    source = {
        p.relative_to(REPO)
        for p in source_root.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix in (".py", ".typed")
    }
    installed = {
        p.relative_to(install.site_packages)
        for p in (install.site_packages / PACKAGE).rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }
    missing = sorted(str(p) for p in source - installed)
    no_init = sorted(
        str(d.relative_to(REPO))
        for d in {(REPO / p).parent for p in source}
        if not (d / "__init__.py").is_file()
    )
    assert not missing, (
        f"not installed by colcon build: {missing}; directories without __init__.py, which "
        f"setup.py's find_packages() skips: {no_init}"
    )
    changed = sorted(
        str(p)
        for p in source
        if (REPO / p).read_bytes() != (install.site_packages / p).read_bytes()
    )
    assert not changed, f"installed copies differ from the source: {changed}"


def test_entry_point_modules_are_imported_from_the_install(install: Install) -> None:
    # In the environment the executables get, each entry point's module must come from the
    # install, not from the source tree through the venv's editable-install finder.
    modules = sorted({target.split(":")[0] for target in _entry_points(install).values()})
    script = (
        "import importlib.util, json\n"
        f"print(json.dumps({{m: importlib.util.find_spec(m).origin for m in {modules!r}}}))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", script],
        cwd=install.base,
        env=install.env(),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    origins = json.loads(result.stdout.strip().splitlines()[-1])
    outside = {
        m: o for m, o in origins.items() if not Path(o).is_relative_to(install.site_packages)
    }
    assert not outside, f"modules not loaded from {install.site_packages}: {outside}"


def test_installed_flexarm_command_finds_installed_config(install: Install) -> None:
    exe = install.prefix / "lib" / PACKAGE / "flexarm"
    bare = subprocess.run(
        [str(exe)],
        cwd=install.base,
        env=install.env(),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bare.returncode == 2
    assert "usage: flexarm" in bare.stderr
    result = subprocess.run(
        [str(exe), "model", "poles", "--json"],
        cwd=install.base,
        env=install.env(),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    # Not in a source checkout, so the config comes from share/ through the ament index.
    assert summary["config"] == str(install.prefix / "share" / PACKAGE / "config" / "arm.yaml")
    # Same numbers as the source tree computes from the repository's config/arm.yaml.
    from flexarm_ros.cli.model_cmd import poles_summary
    from flexarm_ros.model.arm import load_arm_parameters

    reference = poles_summary(
        load_arm_parameters(REPO / "config" / "arm.yaml"), formulation="consistent"
    )
    assert len(summary["poles"]) == len(reference["poles"]) > 0
    for (re_got, im_got), (re_ref, im_ref) in zip(
        summary["poles"], reference["poles"], strict=True
    ):
        assert math.isclose(re_got, re_ref, rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(im_got, im_ref, rel_tol=1e-9, abs_tol=1e-9)


def _stop(proc: subprocess.Popen[bytes], timeout: float = 30.0) -> tuple[int, bool]:
    """SIGINT, then SIGKILL after ``timeout`` s; returns (exit code, whether it needed a kill)."""
    if proc.poll() is not None:
        return proc.returncode, False
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=timeout), False
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(timeout=timeout), True


@pytest.mark.ros
@pytest.mark.slow
def test_installed_plant_sim_publishes_and_stops_cleanly(install: Install, tmp_path: Path) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, JointState

    exe = install.prefix / "lib" / PACKAGE / "plant_sim"
    params = install.prefix / "share" / PACKAGE / "config" / "plant_sim.yaml"
    command = [str(exe)]
    if params.is_file():
        command += ["--ros-args", "--params-file", str(params)]
    log_path = tmp_path / "plant_sim.log"

    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("test_package_build_listener", context=context)
    joints: list[JointState] = []
    accels: list[Imu] = []
    node.create_subscription(JointState, "joint_states", joints.append, qos_profile_sensor_data)
    node.create_subscription(Imu, "accel", accels.append, qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            command, cwd=tmp_path, env=install.env(), stdout=log, stderr=subprocess.STDOUT
        )
        try:
            deadline = time.monotonic() + NODE_START_TIMEOUT
            while time.monotonic() < deadline and proc.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                if len(joints) >= MESSAGES_WANTED and len(accels) >= MESSAGES_WANTED:
                    break
            running = proc.poll() is None
            code, killed = _stop(proc)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
            executor.shutdown()
            node.destroy_node()
            context.try_shutdown()
    output = log_path.read_text(encoding="utf-8", errors="replace")
    assert running, f"plant_sim exited early with code {proc.returncode}:\n{output[-4000:]}"
    assert len(joints) >= MESSAGES_WANTED, (
        f"received {len(joints)} joint_states in {NODE_START_TIMEOUT} s:\n{output[-4000:]}"
    )
    assert len(accels) >= MESSAGES_WANTED, f"received {len(accels)} accel messages"
    for msg in joints:
        assert len(msg.name) == len(msg.position) == len(msg.velocity) >= 1
        assert all(math.isfinite(v) for v in [*msg.position, *msg.velocity, *msg.effort])
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in joints]
    assert all(b > a for a, b in itertools.pairwise(stamps)), f"stamps not increasing: {stamps}"
    assert all(math.isfinite(m.linear_acceleration.y) for m in accels)
    assert not killed, f"plant_sim ignored SIGINT for 30 s:\n{output[-4000:]}"
    assert code == 0, f"plant_sim exited with {code} after SIGINT:\n{output[-4000:]}"
    assert "Traceback" not in output, output[-4000:]
