"""The channel of `flexarm tune --plant` files (issue 12, sec. 6): names, --input/--output.

A plant file needs only A, B, C, D. Without names a single-input single-output plant is the
torque -> motor_velocity channel; a plant with more inputs or outputs and no names is an error
that says which names to add; ``--input``/``--output`` choose the channel by name or index.
References: the same channel of the named ROM (config/plant_sim.yaml's family at 190 mm) tuned
from its own file, and python-control's state space of that channel (another tool's export).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import control
import numpy as np
import pytest

from flexarm_ros.cli.main import main
from flexarm_ros.control.tuning import family_plants, load_model_plants
from flexarm_ros.errors import ControlError
from flexarm_ros.model.plant import Plant, save_plant

CONFIG = Path(__file__).resolve().parents[2] / "config"
VELOCITY = 1  # row of motor_velocity in the ROM's outputs (motor_angle, motor_velocity, ...)


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["tune", *argv])
    return code, out.getvalue(), err.getvalue()


def _gains(argv: list[str]) -> tuple[float, float]:
    code, out, err = _run([*argv, "--json"])
    assert code == 0, err
    data = json.loads(out)
    assert data["applicable"], data["reason"]
    return data["kp"], data["ki"]


@pytest.fixture(scope="module")
def rom() -> Plant:
    plant = family_plants(CONFIG / "plant_sim.yaml")[2]
    assert plant.output_names[VELOCITY] == "motor_velocity"
    assert plant.input_names == ("torque",)
    return plant


@pytest.fixture(scope="module")
def files(rom: Plant, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("channels")
    named = save_plant(base / "named.npz", rom)
    # Another tool's export: python-control's state space of the velocity channel, A-D only.
    sys = control.ss(rom.A, rom.B, rom.C[[VELOCITY]], rom.D[[VELOCITY]])
    siso = base / "siso_unnamed.npz"
    np.savez(siso, A=sys.A, B=sys.B, C=sys.C, D=sys.D)
    mimo = base / "mimo_unnamed.npz"
    np.savez(mimo, A=rom.A, B=rom.B, C=rom.C, D=rom.D)
    return {"named": named, "siso": siso, "mimo": mimo}


@pytest.fixture(scope="module")
def reference(files: dict[str, Path]) -> tuple[float, float]:
    return _gains(["--plant", str(files["named"])])


def test_an_unnamed_siso_plant_is_the_torque_to_motor_velocity_channel(files, reference):
    kp, ki = _gains(["--plant", str(files["siso"])])
    assert kp == pytest.approx(reference[0], rel=1e-9)
    assert ki == pytest.approx(reference[1], rel=1e-9)
    assert reference[0] > 0.0 and reference[1] > 0.0


def test_an_unnamed_mimo_plant_is_an_error_naming_the_names_to_add(files):
    code, out, err = _run(["--plant", str(files["mimo"])])
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ERROR: "), err
    for words in (str(files["mimo"]), "3 outputs", "no names", "output_names",
                  "'motor_velocity'", "--output"):
        assert words in err, err


@pytest.mark.parametrize(
    ("plant", "options"),
    [
        ("mimo", ["--output", "1"]),
        ("mimo", ["--output", "1", "--input", "0"]),
        ("named", ["--output", "motor_velocity", "--input", "torque"]),
        ("siso", ["--output", "0"]),
    ],
)
def test_input_and_output_choose_the_channel_by_index_or_name(files, reference, plant, options):
    kp, ki = _gains(["--plant", str(files[plant]), *options])
    assert (kp, ki) == pytest.approx(reference, rel=1e-9)


def test_another_output_is_another_channel(files, rom):
    """--output motor_angle / 0 selects the angle row (not tunable as a velocity plant)."""
    for chosen in ("motor_angle", 0, "0"):
        (plant,) = load_model_plants([files["named"]], output_signal=chosen)
        np.testing.assert_array_equal(plant.C, rom.C[[0]])
        assert plant.metadata["channel"] == {"input": "torque", "output": "motor_angle"}
    code, out, err = _run(["--plant", str(files["named"]), "--output", "motor_angle"])
    assert code == 2 and out == "" and err.startswith("ERROR: "), err


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (["--output", "3"], ("output index 3", "0..2")),
        (["--output", "tip_velocity"], ("no output 'tip_velocity'", "'motor_angle'")),
        (["--input", "current"], ("no input 'current'", "('torque',)")),
    ],
)
def test_a_channel_that_does_not_exist_is_an_error(files, options, words):
    code, out, err = _run(["--plant", str(files["named"]), *options])
    assert code == 2 and out == "" and err.startswith("ERROR: "), err
    for word in words:
        assert word in err, err


def test_input_and_output_need_a_plant_file():
    code, _, err = _run(["--family", "--output", "1"])
    assert code == 2 and "--input/--output choose the channel of --plant files" in err, err


def test_the_core_loader_applies_the_same_rule(files, rom):
    (siso,) = load_model_plants([files["siso"]])
    assert siso.input_names == ("torque",) and siso.output_names == ("motor_velocity",)
    assert siso.metadata["channel"] == {"input": "u0", "output": "y0"}
    np.testing.assert_array_equal(siso.C, rom.C[[VELOCITY]])
    with pytest.raises(ControlError, match="3 outputs have no names"):
        load_model_plants([files["mimo"]])
    (chosen,) = load_model_plants([files["mimo"]], output_signal=1)
    assert chosen.metadata["channel"] == {"input": "u0", "output": "y1"}
    np.testing.assert_array_equal(chosen.C, rom.C[[VELOCITY]])
