"""Static checks of the ament_python package layout (no build, no ROS node started).

- ``package.xml`` is a valid format-3 manifest (parsed by catkin_pkg, as colcon does) of an
  ``ament_python`` package and lists an ``exec_depend`` for every ROS package (and every
  third-party module with a rosdep key) imported anywhere under ``flexarm_ros/``;
- every node module in ``flexarm_ros/nodes/`` has an executable in setup.py's ``NODES`` and
  vice versa, and defines ``main``;
- the core subpackages (model, sim, control, ident, io) import no ROS package, neither directly
  (AST of every module) nor transitively (import them all in a fresh interpreter);
- every ``config/*.yaml`` is a ROS 2 parameter file that rclpy's parser accepts.
"""

from __future__ import annotations

import ast
import math
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "flexarm_ros"
SOURCE = REPO / PACKAGE
CORE_SUBPACKAGES = ("model", "sim", "control", "ident", "io", "fea")
# Adapter layers that the core must not import either (they pull in rclpy / ament).
ADAPTER_PACKAGES = (f"{PACKAGE}.nodes", f"{PACKAGE}.cli")
# Third-party modules with a rosdep key: the import name -> the key package.xml must list
# (keys of ros/rosdistro rosdep/base.yaml and python.yaml; "-pip" keys install from PyPI).
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rosbags": "python3-rosbags-pip",
    "control": "python-control-pip",
    "canopen": "canopen-pip",
    # mcap has no key of its own: mcap-ros2-support (pip) installs mcap, and mcap lz4 and
    # zstandard (the MCAP chunk compressions), which have no Python rosdep keys either.
    "mcap": "mcap-ros2-support",
    "lz4": "mcap-ros2-support",
    "zstandard": "mcap-ros2-support",
}
# Third-party modules without any rosdep key: package.xml must say in a comment that they are
# installed from PyPI.
PYPI_ONLY = ("exudyn", "fmpy")
_ROS_NAME = re.compile(
    r"^(rclpy|rcl|rcl_\w+|rcutils|rmw\w*|rosidl_\w+|ament_\w+|\w+_msgs|\w+_srvs|\w+_interfaces)$"
)


def _venv_ament_packages() -> set[str]:
    """ROS packages registered in the ament index of this interpreter's prefix (the venv)."""
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    return {p.name for p in index.iterdir()} if index.is_dir() else set()


AMENT_PACKAGES = _venv_ament_packages()


def is_ros_package(module: str) -> bool:
    """True when a top-level module name is a ROS package (in the venv's index or by its name)."""
    return module in AMENT_PACKAGES or bool(_ROS_NAME.match(module))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of_source(source: str, package: str) -> set[str]:
    """Absolute names of every module imported anywhere in ``source`` (any nesting depth).

    ``package`` is the dotted package the module lives in, for resolving relative imports.
    """
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            names.add(prefix)
            # `from pkg import sub` may import a submodule: record pkg.sub too.
            names.update(f"{prefix}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def imported_modules(path: Path) -> set[str]:
    """:func:`imports_of_source` of a module file inside the repository."""
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path.parent)
    return imports_of_source(path.read_text(encoding="utf-8"), package)


def _python_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def setup_py_nodes() -> list[str]:
    """The literal ``NODES = [...]`` list of setup.py, read without running setup.py."""
    tree = ast.parse((REPO / "setup.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "NODES" for t in node.targets
        ):
            nodes = ast.literal_eval(node.value)
            assert isinstance(nodes, list), f"setup.py NODES is not a list: {nodes!r}"
            return nodes
    pytest.fail("setup.py has no top-level assignment 'NODES = [...]'.")


def _defines_main(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body)


# ----------------------------------------------------------------------------- package.xml


@pytest.fixture(scope="module")
def manifest():
    from catkin_pkg.package import parse_package

    return parse_package(str(REPO / "package.xml"))


def test_package_xml_is_format_3_ament_python(manifest) -> None:
    assert manifest.package_format == 3
    assert manifest.name == PACKAGE
    manifest.validate()  # raises InvalidPackage on missing maintainer, license, bad version...
    build_types = [e.content for e in manifest.exports if e.tagname == "build_type"]
    assert build_types == ["ament_python"]
    assert (REPO / "resource" / PACKAGE).is_file(), "ament index marker resource/flexarm_ros"


def test_package_xml_version_matches_setup_py_and_package(manifest) -> None:
    from flexarm_ros import __version__

    setup_source = (REPO / "setup.py").read_text(encoding="utf-8")
    assert f'version="{manifest.version}"' in setup_source
    assert __version__ == manifest.version


def test_package_xml_lists_every_imported_ros_package(manifest) -> None:
    depends = {d.name for d in manifest.exec_depends}
    importers: dict[str, set[str]] = {}
    for path in _python_files(SOURCE):
        for module in imported_modules(path):
            top = module.split(".")[0]
            if top and top != PACKAGE:
                importers.setdefault(top, set()).add(str(path.relative_to(REPO)))
    ros_imports = {m for m in importers if is_ros_package(m)}
    assert "rclpy" in ros_imports, "the scan found no rclpy import in the nodes: scan is broken"
    missing = {m: sorted(importers[m]) for m in sorted(ros_imports - depends)}
    assert not missing, f"package.xml lacks <exec_depend> for ROS packages imported by: {missing}"
    missing_keys = {
        key: sorted(importers[module])
        for module, key in ROSDEP_KEYS.items()
        if module in importers and key not in depends
    }
    assert not missing_keys, f"package.xml lacks <exec_depend> rosdep keys: {missing_keys}"


def test_package_xml_declares_every_third_party_import(manifest) -> None:
    """Every top-level non-stdlib, non-ROS import of flexarm_ros/ has its rosdep key declared.

    ``rosdep install --from-paths src`` on a Jazzy machine installs exactly the declared keys;
    an import missing here is a module a user's installation lacks at run time.
    """
    depends = {d.name for d in manifest.exec_depends}
    xml = (REPO / "package.xml").read_text(encoding="utf-8")
    comments = " ".join(re.findall(r"<!--(.*?)-->", xml, flags=re.DOTALL))
    third_party: dict[str, set[str]] = {}
    for path in _python_files(SOURCE):
        for module in imported_modules(path):
            top = module.split(".")[0]
            if (top and top != PACKAGE and top not in sys.stdlib_module_names
                    and not is_ros_package(top)):
                third_party.setdefault(top, set()).add(str(path.relative_to(REPO)))
    assert {"numpy", "rosbags", "control"} <= set(third_party), "the import scan is broken"
    unknown = {m: sorted(f) for m, f in third_party.items()
               if m not in ROSDEP_KEYS and m not in PYPI_ONLY}
    assert not unknown, (f"third-party imports without a rosdep key in this test (add the key "
                         f"to ROSDEP_KEYS and package.xml, or to PYPI_ONLY): {unknown}")
    undeclared = {f"{m} -> {ROSDEP_KEYS[m]}": sorted(f) for m, f in third_party.items()
                  if m in ROSDEP_KEYS and ROSDEP_KEYS[m] not in depends}
    assert not undeclared, f"package.xml lacks <exec_depend> for: {undeclared}"
    unexplained = [m for m in third_party if m in PYPI_ONLY
                   and not re.search(rf"\b{m}\b.*PyPI|PyPI.*\b{m}\b", comments)]
    assert not unexplained, f"package.xml does not say that {unexplained} install from PyPI"


def test_import_scan_sees_relative_and_nested_imports() -> None:
    source = (
        "from __future__ import annotations\n"
        "from ..nodes import _common\n"
        "def f():\n"
        "    import rclpy.node\n"
        "    from . import discrete\n"
        "    from .discrete import DiscretePlant\n"
    )
    names = imports_of_source(source, "flexarm_ros.sim")
    assert {
        "rclpy.node",
        "flexarm_ros.nodes",
        "flexarm_ros.nodes._common",
        "flexarm_ros.sim.discrete",
        "flexarm_ros.sim.discrete.DiscretePlant",
    } <= names
    assert is_ros_package("rclpy") and is_ros_package("sensor_msgs")
    assert is_ros_package("std_srvs") and is_ros_package("rcl_interfaces")
    assert not is_ros_package("numpy") and not is_ros_package("rosbags")


# ----------------------------------------------------------------------------- nodes


def test_setup_py_nodes_match_node_modules() -> None:
    nodes = setup_py_nodes()
    assert nodes, "setup.py NODES is empty"
    assert len(nodes) == len(set(nodes)), f"duplicate entries in NODES: {nodes!r}"
    modules = {p.stem for p in (SOURCE / "nodes").glob("*.py") if not p.name.startswith("_")}
    assert set(nodes) == modules, (
        f"setup.py NODES {sorted(nodes)!r} != public modules of flexarm_ros/nodes "
        f"{sorted(modules)!r} (helpers in nodes/ must start with '_')"
    )
    for node in nodes:
        assert re.fullmatch(r"[a-z][a-z0-9_]*", node), f"node name {node!r} is not snake_case"
        assert _defines_main(SOURCE / "nodes" / f"{node}.py"), f"nodes/{node}.py has no main()"


# ----------------------------------------------------------------------------- core isolation


def _core_files() -> list[Path]:
    files = []
    for sub in CORE_SUBPACKAGES:
        files += _python_files(SOURCE / sub) if (SOURCE / sub).is_dir() else []
    return files


def test_core_subpackages_import_no_ros_package_in_source() -> None:
    files = _core_files()
    assert files, "no module found under the core subpackages"
    offenders = {}
    for path in files:
        bad = sorted(
            m
            for m in imported_modules(path)
            if is_ros_package(m.split(".")[0])
            or any(m == a or m.startswith(a + ".") for a in ADAPTER_PACKAGES)
        )
        if bad:
            offenders[str(path.relative_to(REPO))] = bad
    assert not offenders, f"core modules import ROS packages or nodes/cli: {offenders}"


def test_core_subpackages_import_no_ros_package_transitively() -> None:
    # Import every core module in a fresh interpreter, then look for ROS modules in sys.modules.
    modules = sorted({_module_name(p) for p in _core_files()})
    script = (
        "import importlib, json, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        "print(json.dumps(sorted(m for m in sys.modules if '.' not in m)))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(REPO)
    env["MPLBACKEND"] = "Agg"
    result = subprocess.run(
        [sys.executable, "-c", script],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    loaded = set(json.loads(result.stdout.strip().splitlines()[-1]))
    assert "numpy" in loaded  # the import really ran
    ros_loaded = sorted(m for m in loaded if is_ros_package(m))
    assert not ros_loaded, f"importing the core pulls in ROS modules: {ros_loaded}"


# ----------------------------------------------------------------------------- config


def _parameter_blocks(data: object, where: str) -> list[tuple[str, dict]]:
    """``(node path, parameters)`` for every ``ros__parameters`` block; fails on other shapes."""
    assert isinstance(data, dict) and data, f"{where}: expected a non-empty mapping, got {data!r}"
    if "ros__parameters" in data:
        assert set(data) == {"ros__parameters"}, f"{where}: keys beside ros__parameters: {data!r}"
        params = data["ros__parameters"]
        assert isinstance(params, dict) and params, f"{where}: ros__parameters must be a mapping"
        return [(where, params)]
    blocks = []
    for key, value in data.items():
        blocks += _parameter_blocks(value, f"{where}/{key}" if where else str(key))
    return blocks


CONFIG_FILES = sorted((REPO / "config").glob("*.yaml"))


def test_config_directory_has_parameter_files() -> None:
    assert CONFIG_FILES, "config/ has no *.yaml"


def _flatten(params: dict, prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


@pytest.mark.ros
@pytest.mark.parametrize("path", CONFIG_FILES, ids=[p.name for p in CONFIG_FILES])
def test_config_file_is_a_ros_parameter_file(path: Path) -> None:
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    blocks = _parameter_blocks(data, "")
    assert blocks
    # Load the file the way `--ros-args --params-file` does: rcl's C YAML parser at rclpy.init,
    # then a node of each block's name receives the values as parameter overrides.
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=context)
    try:
        for where, params in blocks:
            *namespace, name = [part for part in where.split("/") if part]
            if name == "**":
                name, namespace = "layout_probe", []
            node = rclpy.create_node(
                name,
                namespace="/" + "/".join(namespace),
                context=context,
                automatically_declare_parameters_from_overrides=True,
            )
            try:
                expected = _flatten(params)
                for key, value in expected.items():
                    assert node.has_parameter(key), f"{path.name} {where}: {key!r} not loaded"
                    got = node.get_parameter(key).value
                    got = list(got) if isinstance(value, list) else got
                    same = got == value or (
                        isinstance(got, float)
                        and isinstance(value, float)
                        and math.isnan(got)
                        and math.isnan(value)
                    )
                    assert same, f"{path.name} {where}: {key!r} = {got!r} != {value!r}"
            finally:
                node.destroy_node()
    finally:
        context.try_shutdown()
