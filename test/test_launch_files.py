"""The launch files, imported with stand-ins for the launch modules (not installable here).

Every executable they start must be an installed console script (setup.py NODES) and every
parameter file they pass must exist in config/ (installed to share/flexarm_ros/config).
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((ROOT / "launch").glob("*.launch.py"))


def _setup_nodes() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "NODES" for t in node.targets
        ):
            return {ast.literal_eval(e) for e in node.value.elts}
    raise AssertionError("setup.py has no NODES list")


class _Recorder:
    """Stand-in for a launch action: remembers its keyword arguments."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.args = args
        self.kwargs = kwargs


def _load(path: Path, share: Path, monkeypatch: pytest.MonkeyPatch) -> list[_Recorder]:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda actions: list(actions)  # type: ignore[attr-defined]
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = _Recorder  # type: ignore[attr-defined]
    subst = types.ModuleType("launch.substitutions")
    subst.LaunchConfiguration = lambda name: f"$({name})"  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Recorder  # type: ignore[attr-defined]
    ament = types.ModuleType("ament_index_python")
    ament_pk = types.ModuleType("ament_index_python.packages")
    ament_pk.get_package_share_directory = lambda pkg: str(share)  # type: ignore[attr-defined]
    for name, mod in {
        "launch": launch, "launch.actions": actions, "launch.substitutions": subst,
        "launch_ros": launch_ros, "launch_ros.actions": ros_actions,
        "ament_index_python": ament, "ament_index_python.packages": ament_pk,
    }.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location(path.stem.replace(".", "_"), path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_launch_file_names_installed_executables_and_existing_configs(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    share = ROOT  # the source tree has the same config/ layout as share/flexarm_ros
    description = _load(path, share, monkeypatch)
    nodes = [a for a in description if "executable" in a.kwargs]
    assert nodes, f"{path.name} starts no node"
    installed = _setup_nodes()
    for action in nodes:
        assert action.kwargs["package"] == "flexarm_ros"
        exe = action.kwargs["executable"]
        assert exe in installed, f"{path.name} starts {exe!r}, not an executable of setup.py"
        files = [p for p in action.kwargs["parameters"] if isinstance(p, str)]
        assert files, f"{path.name}: {exe} gets no parameter file"
        for f in files:
            assert Path(f).is_file(), f"{path.name}: parameter file {f} of {exe} does not exist"
            assert Path(f).parent == share / "config"


def test_sim_launch_starts_the_demo_graph(monkeypatch: pytest.MonkeyPatch) -> None:
    description = _load(ROOT / "launch" / "flexarm_sim.launch.py", ROOT, monkeypatch)
    exes = sorted(a.kwargs["executable"] for a in description if "executable" in a.kwargs)
    assert exes == sorted(
        ["plant_sim", "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder"]
    )
