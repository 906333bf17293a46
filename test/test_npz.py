"""Tests of the one NPZ reader (flexarm_ros.npz) through the plant, modal-data and FRF loaders.

Every bad file of :mod:`npzcases` (empty, truncated, .npy, text, missing array, wrong shape,
NaN, object array, wrong dtype) must raise the loader's error class -- never a raw numpy, zipfile
or Python error -- with one sentence naming the file and the problem.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from npzcases import CASES, frf_arrays, modal_arrays, plant_arrays, write_bad

from flexarm_ros.errors import FrfFileError, PlantFileError
from flexarm_ros.io.frf_file import load_frf
from flexarm_ros.model.modal import load_modal_data
from flexarm_ros.model.plant import load_plant
from flexarm_ros.npz import read_npz

LOADERS = {
    "plant": (load_plant, plant_arrays, PlantFileError, "Plant file"),
    "frf": (load_frf, frf_arrays, FrfFileError, "FRF file"),
    "modal": (load_modal_data, modal_arrays, PlantFileError, "Modal data file"),
}


@pytest.mark.parametrize("fmt", sorted(LOADERS))
def test_the_valid_file_of_each_format_loads(tmp_path: Path, fmt: str) -> None:
    load, arrays, _, _ = LOADERS[fmt]
    path = tmp_path / "good.npz"
    np.savez(path, **arrays())
    load(path)


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("fmt", sorted(LOADERS))
def test_a_bad_file_raises_the_loaders_error_naming_file_and_problem(
    tmp_path: Path, fmt: str, case: str
) -> None:
    load, arrays, error, what = LOADERS[fmt]
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, arrays(), fmt)
    with pytest.raises(error) as info:
        load(path)
    message = str(info.value)
    assert message.startswith(f"{what} {str(path)!r}"), message
    assert phrase in message, message
    assert "\n" not in message and message.endswith("."), message


def test_a_zip_that_is_not_an_npz_names_what_it_holds(tmp_path: Path) -> None:
    import zipfile

    path = tmp_path / "notes.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(PlantFileError, match=r"lacks the required array\(s\) \['A', 'B', "
                       r"'C', 'D'\] \(it holds \['readme.txt'\]\)"):
        load_plant(path)


def test_a_directory_and_a_missing_file_are_named(tmp_path: Path) -> None:
    with pytest.raises(FrfFileError, match="is a directory, not an NPZ archive"):
        read_npz(tmp_path, what="FRF file", error=FrfFileError, required=())
    with pytest.raises(FrfFileError, match=r"nope\.npz' does not exist\.$"):
        read_npz(tmp_path / "nope.npz", what="FRF file", error=FrfFileError, required=())


def test_bytes_metadata_and_names_from_another_tool_are_read(tmp_path: Path) -> None:
    path = tmp_path / "bytes.npz"
    np.savez(path, **{**plant_arrays(), "metadata": np.array(b'{"load_position": 0.19}'),
                      "input_names": np.array([b"torque"]),
                      "output_names": np.array([b"motor_velocity"])})
    content = read_npz(path, what="Plant file", error=PlantFileError, required=("A",))
    assert content.metadata == {"load_position": 0.19}
    assert content.where == f"Plant file {str(path)!r}"
    plant = load_plant(path)
    assert plant.metadata == {"load_position": 0.19}
    assert plant.input_names == ("torque",) and plant.output_names == ("motor_velocity",)
