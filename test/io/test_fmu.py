"""Tests of the FMI 2.0 co-simulation export of the ROM (flexarm_ros.io.fmu, cli.export_cmd)."""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from flexarm_ros.cli.export_cmd import add_export_parser
from flexarm_ros.errors import ModelError
from flexarm_ros.io.fmu import export_fmu
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant, save_plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

CONFIG = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"
DT = 2e-4


@pytest.fixture(scope="module")
def rom() -> Plant:
    family = build_family(
        load_arm_parameters(CONFIG), n_modes=11, damping=0.015,
        actuator=ActuatorModel(bandwidth=2 * math.pi * 800.0, damping=0.7),
    )
    return family.at(0.19).plant


@pytest.fixture(scope="module")
def rom_fmu(rom, tmp_path_factory) -> Path:
    return export_fmu(rom, tmp_path_factory.mktemp("fmu") / "flexarm_rom", sample_time=DT)


def _two_input_plant() -> Plant:
    """4 states, 2 inputs, 2 outputs, D != 0 in one row (direct feedthrough)."""
    a = np.array([[0.0, 1.0, 0.0, 0.0], [-400.0, -8.0, 50.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [30.0, 0.0, -2500.0, -25.0]])
    b = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 0.0], [-0.5, 2.0]])
    c = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 0.3, 0.0, 1.0]])
    d = np.array([[0.1, 0.0], [0.0, 0.0]])
    return Plant(a, b, c, d, input_names=("torque", "load"), output_names=("y1", "y2"),
                 input_units=("N m", "N"), output_units=("rad", "rad/s"))


def _prbs(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 0.2 + 0.5 * np.where(rng.random(n) < 0.5, -1.0, 1.0)


def _rel_err(got: np.ndarray, ref: np.ndarray) -> float:
    return float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))


def test_fmu_passes_fmpy_validation_and_has_the_rom_interface(rom_fmu, rom):
    assert validate_fmu(str(rom_fmu)) == []
    md = read_model_description(str(rom_fmu))
    assert md.fmiVersion == "2.0"
    assert md.coSimulation.modelIdentifier == "flexarm_rom"
    assert md.modelExchange is None
    variables = {v.name: v for v in md.modelVariables}
    assert variables["torque"].causality == "input"
    assert variables["torque"].unit == "N m"
    assert [u.variable.name for u in md.outputs] == list(rom.output_names)
    assert float(md.defaultExperiment.stepSize) == DT
    with zipfile.ZipFile(rom_fmu) as zf:
        names = set(zf.namelist())
    assert {"modelDescription.xml", "binaries/linux64/flexarm_rom.so",
            "sources/flexarm_rom.c"} <= names


def test_fmu_binary_needs_no_python(rom_fmu, tmp_path):
    with zipfile.ZipFile(rom_fmu) as zf:
        zf.extract("binaries/linux64/flexarm_rom.so", tmp_path)
    so = tmp_path / "binaries" / "linux64" / "flexarm_rom.so"
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True,
                               text=True, check=True).stdout
    assert "Py" not in undefined
    defined = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True,
                             text=True, check=True).stdout
    for name in ("fmi2Instantiate", "fmi2DoStep", "fmi2GetReal", "fmi2SetReal",
                 "fmi2GetFMUstate", "fmi2SerializeFMUstate"):
        assert name in defined


def test_simulate_fmu_equals_discrete_plant_at_the_sample_time(rom_fmu, rom):
    n = 3000
    u = _prbs(n, 1)
    t = np.arange(n) * DT
    signal = np.array(list(zip(t, u, strict=True)), dtype=[("time", float), ("torque", float)])
    res = simulate_fmu(str(rom_fmu), start_time=0.0, stop_time=n * DT, output_interval=DT,
                       input=signal)
    y = DiscretePlant(rom, DT).simulate(u)
    # fmpy records after each step: sample k+1 (D = 0 for the ROM, so y[k] = C x[k])
    assert np.all(rom.D == 0.0)
    np.testing.assert_allclose(res["time"][: n], t, rtol=0, atol=1e-12)
    for i, name in enumerate(rom.output_names):
        assert _rel_err(res[name][1:n], y[1:n, i]) < 1e-9
    assert np.max(np.abs(y[:, 0])) > 1e-3  # the test excites the plant


@pytest.mark.parametrize("step", [3e-4, 1e-3, 1.7e-5])
def test_other_step_sizes_use_the_exact_c_matrix_exponential(rom_fmu, rom, step):
    n = 800
    u = _prbs(n, 2)
    t = np.arange(n) * step
    signal = np.array(list(zip(t, u, strict=True)), dtype=[("time", float), ("torque", float)])
    res = simulate_fmu(str(rom_fmu), start_time=0.0, stop_time=n * step, output_interval=step,
                       input=signal)
    y = DiscretePlant(rom, step).simulate(u)
    for i, name in enumerate(rom.output_names):
        assert _rel_err(res[name][1:n], y[1:n, i]) < 1e-9


def _slave(path: Path) -> FMU2Slave:
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="t")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def test_direct_feedthrough_two_inputs_and_fmu_state(tmp_path):
    plant = _two_input_plant()
    path = export_fmu(plant, tmp_path / "two.fmu", sample_time=1e-3)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == {"y1": ["torque"], "y2": []}
    n = 400
    u = np.c_[_prbs(n, 3), np.sin(np.arange(n) * 0.05)]
    y_ref = DiscretePlant(plant, 1e-3).simulate(u)
    fmu = _slave(path)
    got = np.zeros((n, 2))
    state = None
    for k in range(n):
        fmu.setReal([0, 1], list(u[k]))
        got[k] = fmu.getReal([2, 3])  # y[k] = C x[k] + D u[k] before stepping
        if k == 200:
            state = fmu.getFMUstate()
        fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    for i in range(2):
        assert _rel_err(got[:, i], y_ref[:, i]) < 1e-9
    # back to the state saved at sample 200 (input of sample 200 held): same trajectory
    fmu.setFMUstate(state)
    again = []
    for k in range(200, 260):
        fmu.setReal([0, 1], list(u[k]))
        again.append(fmu.getReal([2, 3]))
        fmu.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    np.testing.assert_array_equal(np.array(again), got[200:260])
    with pytest.raises(Exception, match=r"fmi2DoStep failed with status 3 \(error\)"):
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.0)
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def test_export_rejects_bad_arguments(rom, tmp_path):
    with pytest.raises(ModelError, match="sample_time must be a positive finite number"):
        export_fmu(rom, tmp_path / "a.fmu", sample_time=-1e-3)
    twin = Plant(rom.A, rom.B, rom.C[:2], rom.D[:2], input_names=("x",),
                 output_names=("x", "y"))
    with pytest.raises(ModelError, match="must be unique"):
        export_fmu(twin, tmp_path / "b.fmu")
    with pytest.raises(ModelError, match="not found on PATH"):
        export_fmu(rom, tmp_path / "c.fmu", compiler="no-such-cc-flexarm")


def test_export_cli_from_plant_file_and_load_position(rom, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    model = parser.add_subparsers(dest="command").add_parser("model")
    add_export_parser(model.add_subparsers(dest="model_command"))
    npz = save_plant(tmp_path / "rom.npz", _two_input_plant())
    args = parser.parse_args(["model", "export", "--fmu", str(tmp_path / "p.fmu"), "--plant",
                              str(npz), "--sample-time", "0.001", "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["inputs"] == ["torque", "load"] and out["sample_time"] == 0.001
    assert validate_fmu(out["fmu"]) == []
    args = parser.parse_args(["model", "export", "--fmu", str(tmp_path / "r"),
                              "--load-position", "0.19", "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fmu"].endswith("r.fmu") and out["n_states"] == rom.n_states
    assert out["sample_time"] == DT and out["load_position"] == 0.19
    args = parser.parse_args(["model", "export", "--fmu", str(tmp_path / "q.fmu"),
                              "--load-position", "0.5"])
    assert args.func(args) == 2
    assert "ERROR:" in capsys.readouterr().err
