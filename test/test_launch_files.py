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
import yaml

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


class _Node(_Recorder):
    """Stand-in for launch_ros.actions.Node."""


class _Config:
    """Stand-in for LaunchConfiguration: the name of a launch argument."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __str__(self) -> str:
        return f"$({self.name})"


class _PythonExpression:
    """Stand-in for launch.substitutions.PythonExpression."""

    def __init__(self, parts: list[object]) -> None:
        self.parts = parts


class _ParameterValue:
    """Stand-in for launch_ros.parameter_descriptions.ParameterValue."""

    def __init__(self, value: object, *, value_type: type | None = None) -> None:
        self.value = value
        self.value_type = value_type


def _load(path: Path, share: Path, monkeypatch: pytest.MonkeyPatch) -> list[_Recorder]:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda actions: list(actions)  # type: ignore[attr-defined]
    actions = types.ModuleType("launch.actions")
    for name in ("DeclareLaunchArgument", "EmitEvent", "LogInfo", "RegisterEventHandler"):
        setattr(actions, name, type(name, (_Recorder,), {}))
    handlers = types.ModuleType("launch.event_handlers")
    handlers.OnProcessExit = type("OnProcessExit", (_Recorder,), {})  # type: ignore[attr-defined]
    events = types.ModuleType("launch.events")
    events.Shutdown = type("Shutdown", (_Recorder,), {})  # type: ignore[attr-defined]
    subst = types.ModuleType("launch.substitutions")
    subst.LaunchConfiguration = _Config  # type: ignore[attr-defined]
    subst.PythonExpression = _PythonExpression  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Node  # type: ignore[attr-defined]
    descriptions = types.ModuleType("launch_ros.parameter_descriptions")
    descriptions.ParameterValue = _ParameterValue  # type: ignore[attr-defined]
    ament = types.ModuleType("ament_index_python")
    ament_pk = types.ModuleType("ament_index_python.packages")
    ament_pk.get_package_share_directory = lambda pkg: str(share)  # type: ignore[attr-defined]
    for name, mod in {
        "launch": launch, "launch.actions": actions, "launch.substitutions": subst,
        "launch.event_handlers": handlers, "launch.events": events,
        "launch_ros": launch_ros, "launch_ros.actions": ros_actions,
        "launch_ros.parameter_descriptions": descriptions,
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
    nodes = [a for a in description if isinstance(a, _Node)]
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
    exes = sorted(a.kwargs["executable"] for a in description if isinstance(a, _Node))
    assert exes == sorted(
        ["plant_sim", "velocity_controller", "excitation", "frf_estimator", "tuner", "recorder"]
    )


# ------------------------------------------------------ one graph: one rate, one timing mode
PLANTS = {"flexarm_sim.launch.py": "plant_sim", "flexarm_drive.launch.py": "drive_bridge"}
# nodes whose behaviour depends on the graph's rate / timing mode (the tuner reads the
# controller's sample_rate, the recorder subscribes with the QoS its publishers offer)
LOOP = ("velocity_controller", "excitation", "frf_estimator")


def _flatten(tree: dict[str, object], prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _resolve(value: object, arguments: dict[str, str]) -> object:
    """A parameter value as launch_ros would hand it to the node (arguments substituted)."""
    if isinstance(value, _ParameterValue):
        inner = _resolve(value.value, arguments)
        return value.value_type(inner) if value.value_type is not None else inner
    if isinstance(value, _Config):
        return yaml.safe_load(arguments[value.name])  # launch_ros parses substitutions as YAML
    if isinstance(value, _PythonExpression):
        text = "".join(arguments[p.name] if isinstance(p, _Config) else str(p)
                       for p in value.parts)
        return yaml.safe_load(str(eval(text)))  # noqa: S307 - the launch file's own expression
    return value


def launch_nodes(
    path: Path, monkeypatch: pytest.MonkeyPatch, **arguments: str
) -> tuple[list[_Recorder], dict[str, tuple[list[str], dict[str, object]]]]:
    """The launch description, and per node its parameter files and its (resolved) dict entries.

    ``arguments`` are launch arguments (``sample_rate="2000.0"``); the others take their
    defaults. Dict entries are flattened to dotted names, values as launch_ros passes them.
    """
    description = _load(path, ROOT, monkeypatch)
    args = {a.args[0] if a.args else a.kwargs["name"]: str(a.kwargs["default_value"])
            for a in description if type(a).__name__ == "DeclareLaunchArgument"}
    assert set(arguments) <= set(args), f"{path.name} declares no argument {set(arguments) - set(args)}"
    args.update(arguments)
    out: dict[str, tuple[list[str], dict[str, object]]] = {}
    for node in (a for a in description if isinstance(a, _Node)):
        files: list[str] = []
        values: dict[str, object] = {}
        for entry in node.kwargs["parameters"]:
            if isinstance(entry, str):
                files.append(entry)
            else:
                values.update({k: _resolve(v, args) for k, v in _flatten(entry).items()})
        out[node.kwargs["name"]] = (files, values)
    return description, out


def _node_parameters(
    path: Path, monkeypatch: pytest.MonkeyPatch, **arguments: str
) -> tuple[list[_Recorder], dict[str, dict[str, object]]]:
    """The launch description and the parameters each node starts with (files, then dicts)."""
    from flexarm_ros.model.arm import read_ros_parameters

    description, nodes = launch_nodes(path, monkeypatch, **arguments)
    out: dict[str, dict[str, object]] = {}
    for name, (files, entries) in nodes.items():
        values: dict[str, object] = {}
        for f in files:
            values.update(_flatten(read_ros_parameters(f, name)))
        out[name] = {**values, **entries}
    return description, out


@pytest.mark.parametrize("arguments", [{}, {"sample_rate": "2000.0", "timing_mode": "real_time"},
                                       {"timing_mode": "lock_step"}],
                         ids=["defaults", "real_time_2kHz", "lock_step"])
@pytest.mark.parametrize("path", LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_launch_gives_every_loop_node_the_plants_rate_and_timing_mode(
    path: Path, arguments: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _, nodes = _node_parameters(path, monkeypatch, **arguments)
    plant = PLANTS[path.name]
    plant_rate = nodes[plant]["sample_rate"]
    plant_mode = nodes[plant]["timing_mode"]
    if "sample_rate" in arguments:
        assert plant_rate == float(arguments["sample_rate"])
    if "timing_mode" in arguments:
        assert plant_mode == arguments["timing_mode"]
    assert isinstance(plant_rate, float)
    for name in LOOP:
        assert nodes[name].get("sample_rate") == plant_rate, (
            f"{path.name}: {name} runs at {nodes[name].get('sample_rate')!r} Hz, "
            f"{plant} at {plant_rate!r} Hz")
        assert nodes[name].get("timing_mode") == plant_mode, (path.name, name, nodes[name])
    # the controller waits for the value stamped with each sample in lock-step only (the sim
    # graph in lock-step: as the demo)
    synchronous = nodes["velocity_controller"].get("additive_input.synchronous", False)
    if plant_mode == "real_time":
        assert synchronous is False
    elif plant == "plant_sim":
        assert synchronous is True
    # ... hence every loop topic's two ends agree on reliability or the reader is best effort
    from flexarm_ros.io.loop_topics import LOOP_TOPICS, loop_qos

    for role in set(LOOP_TOPICS.values()):
        pub = loop_qos(role, plant_mode, "publisher")
        sub = loop_qos(role, nodes["velocity_controller"]["timing_mode"], "subscriber")
        assert pub.reliable or not sub.reliable, (role, pub, sub)


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_launch_configures_a_valid_controller_and_excitation_at_the_graph_rate(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from flexarm_ros.control.tuning import controller_design_from_parameters
    from flexarm_ros.nodes.excitation import DESIGN_PARAMETERS, design_from_parameters

    _, nodes = _node_parameters(path, monkeypatch)
    rate = nodes[PLANTS[path.name]]["sample_rate"]
    design = controller_design_from_parameters(nodes["velocity_controller"])
    assert design.dt == pytest.approx(1.0 / rate, rel=1e-12)
    exc = nodes["excitation"]
    multisine = design_from_parameters({k: exc[k] for k in DESIGN_PARAMETERS})
    assert multisine.sample_rate == rate
    assert multisine.frequencies_hz[-1] < rate / 2
    # a bag recorded from the launched graph holds the controller's per-sample state
    assert nodes["velocity_controller"]["state.publish_every"] >= 1


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=[p.name for p in LAUNCH_FILES])
def test_launch_shuts_the_graph_down_when_the_plant_exits(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    description, _ = _node_parameters(path, monkeypatch)
    plant = next(a for a in description
                 if isinstance(a, _Node) and a.kwargs["executable"] == PLANTS[path.name])
    handlers = [a.args[0] if a.args else a.kwargs["event_handler"] for a in description
                if type(a).__name__ == "RegisterEventHandler"]
    on_plant_exit = [h for h in handlers if type(h).__name__ == "OnProcessExit"
                     and h.kwargs.get("target_action") is plant]
    assert len(on_plant_exit) == 1, f"{path.name}: no OnProcessExit handler on {PLANTS[path.name]}"
    actions = on_plant_exit[0].kwargs["on_exit"]
    shutdowns = [a.kwargs["event"] for a in actions if type(a).__name__ == "EmitEvent"]
    assert [type(e).__name__ for e in shutdowns] == ["Shutdown"]
    reason = shutdowns[0].kwargs["reason"]
    assert PLANTS[path.name] in reason and "exited" in reason
