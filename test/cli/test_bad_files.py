"""Bad NPZ files given to the commands (issue 12, sec. 5): one ``ERROR:`` sentence, exit code 2.

Every bad file of test/npzcases.py is passed to ``flexarm tune --frf``, ``flexarm tune
--plant``, ``flexarm calibrate --frf`` and to ``flexarm analyze`` (as the ``model.plant_file`` of
the configuration directory's ``plant_sim.yaml``); each must print one ``ERROR:`` line naming
the file and the problem, no traceback, nothing on stdout, and exit with code 2.
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from npzcases import CASES, assert_one_error_line, frf_arrays, plant_arrays, write_bad

from flexarm_ros.cli.main import main


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _check(argv: list[str], path: Path, phrase: str) -> None:
    code, out, err = _run(argv)
    assert code == 2, (code, out, err)
    assert "ERROR" not in out, out
    assert_one_error_line(err, path, phrase)


@pytest.mark.parametrize("case", CASES)
def test_tune_frf_reports_a_bad_frf_file_in_one_sentence(tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, frf_arrays(), "frf")
    _check(["tune", "--frf", str(path)], path, phrase)


@pytest.mark.parametrize("case", CASES)
def test_tune_plant_reports_a_bad_plant_file_in_one_sentence(tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, plant_arrays(), "plant")
    _check(["tune", "--plant", str(path)], path, phrase)


@pytest.mark.parametrize("case", CASES)
def test_calibrate_reports_a_bad_frf_file_in_one_sentence(tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, frf_arrays(), "frf")
    _check(["calibrate", "--frf", str(path), "--family", "--out", str(tmp_path / "out")],
           path, phrase)


@pytest.mark.parametrize("case", CASES)
def test_analyze_reports_a_bad_configured_plant_file_in_one_sentence(
    tmp_path: Path, case: str
) -> None:
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, plant_arrays(), "plant")
    config = tmp_path / "config"
    config.mkdir()
    (config / "plant_sim.yaml").write_text(
        f"plant_sim:\n  ros__parameters:\n    model:\n      plant_file: {str(path)!r}\n")
    # The configuration is checked before the bag is read: no bag is needed to see the error.
    _check(["analyze", str(tmp_path / "no_bag"), "--out", str(tmp_path / "out"),
            "--config-dir", str(config)], path, phrase)
