"""The ``tuner`` node started on a bad FRF file (issue 12, sec. 5): one sentence, exit code 2.

The node runs as ``python -m flexarm_ros.nodes.tuner`` (test/nodes/nodeproc.py, DDS isolation by
test/conftest.py) with ``plants.frf_files`` naming one bad file of test/npzcases.py; it must end
with exit code 2 and one ``ERROR: tuner cannot start: ...`` line naming the file and the problem,
without a traceback. (The object and dtype cases take the same path; the CLI tests cover them.)
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from nodeproc import Processes, node_command, params

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from npzcases import CASES, assert_one_error_line, frf_arrays, write_bad

if TYPE_CHECKING:
    from collections.abc import Iterator

TUNER_CONFIG = Path(__file__).resolve().parents[2] / "config" / "tuner.yaml"


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    p = Processes(tmp_path)
    yield p
    p.stop_all()


@pytest.mark.ros
@pytest.mark.parametrize("case", [c for c in CASES if c not in ("object", "dtype")])
def test_a_bad_frf_file_stops_the_tuner_at_start_up_in_one_sentence(
    procs: Processes, tmp_path: Path, case: str
) -> None:
    path = tmp_path / f"{case}.npz"
    phrase = write_bad(case, path, frf_arrays(), "frf")
    proc = procs.start(node_command("tuner", *params(plants__family=False,
                                                     plants__frf_files=f"['{path}']"),
                                    params_file=TUNER_CONFIG), "tuner")
    assert proc.wait(timeout=60.0) == 2, procs.log("tuner")
    log = procs.log("tuner")
    assert "ERROR: tuner cannot start: " in log, log
    assert_one_error_line(log, path, phrase)
