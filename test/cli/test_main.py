"""Tests of the ``flexarm`` dispatcher (flexarm_ros.cli.main): errors end in one sentence.

Issue 13 sec. 5 and issue 12 sec. 8: OS errors (a path below an existing file, a path under
``/proc``; as root ``chmod`` does not stop a write, so these are the unwritable paths that work
for every user), too many beam elements, an existing directory as ``--fmu`` and a closed pipe
must each end without a traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from flexarm_ros.cli.main import main
from flexarm_ros.model.arm import MAX_ELEMENTS

ROOT = Path(__file__).resolve().parents[2]


def _below_file(tmp_path: Path) -> Path:
    """A path whose parent is an existing regular file (NotADirectoryError for everyone)."""
    blocker = tmp_path / "blocker.txt"
    blocker.write_text("a file, not a directory\n")
    return blocker / "out"


def _under_proc(tmp_path: Path) -> Path:  # noqa: ARG001 - same signature as _below_file
    """A path under /proc, where nobody (root included) may create a directory."""
    return Path("/proc/flexarm_ros_test_out/out")


UNWRITABLE = {"below_file": _below_file, "under_proc": _under_proc}


@pytest.mark.parametrize("where", sorted(UNWRITABLE))
@pytest.mark.parametrize("command", ["analyze", "calibrate", "export"])
def test_unwritable_output_is_one_error_line(
    command: str, where: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = UNWRITABLE[where](tmp_path)
    if command == "analyze":
        argv = ["analyze", str(tmp_path / "no_such_bag"), "--out", str(out), "--no-tuning"]
    elif command == "calibrate":
        # the output directory is made before any input is read
        argv = ["calibrate", "--frf", str(tmp_path / "frf.npz"), "--family", "--out", str(out)]
    else:
        argv = ["model", "export", "--fmu", str(out / "rom.fmu")]
    code = main(argv)
    _, err = capsys.readouterr()
    assert code == 1, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("ERROR: "), err
    assert "Traceback" not in err
    # the sentence names the path that failed and the operating system's reason
    assert str(out.parent) in lines[-1] or str(out) in lines[-1], lines[-1]
    assert ("Not a directory" in lines[-1] or "No such file" in lines[-1]
            or "ermission" in lines[-1] or "not permitted" in lines[-1]), lines[-1]


@pytest.mark.parametrize(
    ("elements", "code", "message"),
    [
        (str(MAX_ELEMENTS + 1), 2, f"at most {MAX_ELEMENTS}"),
        ("100000", 2, f"at most {MAX_ELEMENTS}"),
        ("0", 2, "'elements' must be an integer"),
    ],
)
def test_too_many_elements_is_refused_with_the_bound(
    elements: str, code: int, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["model", "poles", "--elements", elements]) == code
    _, err = capsys.readouterr()
    assert err.startswith("ERROR: "), err
    assert message in err
    assert "Traceback" not in err


def test_max_elements_still_works(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["model", "poles", "--elements", str(MAX_ELEMENTS), "--json"]) == 0
    out, _ = capsys.readouterr()
    assert f'"elements": {MAX_ELEMENTS}' in out


def test_fmu_into_existing_directory_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "existing_dir"
    target.mkdir()
    code = main(["model", "export", "--fmu", str(target)])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.startswith("ERROR: "), err
    assert "is an existing directory" in err and str(target) in err
    # nothing written next to it (formerly DIR.fmu appeared silently)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing_dir"]
    assert list(target.iterdir()) == []


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


@pytest.mark.parametrize(
    ("argv", "codes"),
    [
        (["model", "poles", "--json"], {141}),
        (["model", "poles"], {141}),
        (["--help"], {0, 141}),  # argparse itself drops a failed help write and exits 0
    ],
)
def test_closed_pipe_exits_quietly(argv: list[str], codes: set[int]) -> None:
    # the reader has closed before flexarm writes (deterministic: closed before the start)
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run([sys.executable, "-m", "flexarm_ros.cli.main", *argv],
                              stdout=write_end, stderr=subprocess.PIPE, env=_env(), cwd=ROOT,
                              timeout=120, check=False)
    finally:
        os.close(write_end)
    text = done.stderr.decode(errors="replace")
    assert "Traceback" not in text
    assert "BrokenPipeError" not in text
    assert text == ""
    assert done.returncode in codes  # 141 = 128 + SIGPIPE, as a shell reports ``yes | head``


@pytest.mark.parametrize("reader", ["head -c 0", "head -c 10"])
def test_closed_pipe_in_a_shell_pipeline(reader: str) -> None:
    # ``head -c 0`` exits before flexarm (which needs ~1 s to import numpy) writes anything;
    # ``head -c 10`` exits after the first 10 bytes (which arrive in one write)
    script = (f"{sys.executable} -m flexarm_ros.cli.main model poles | {reader}; "
              "echo \" ${PIPESTATUS[0]}\"")
    done = subprocess.run(["bash", "-c", script], capture_output=True, env=_env(), cwd=ROOT,
                          timeout=120, check=False)
    assert "Traceback" not in done.stderr.decode(errors="replace")
    assert done.stderr == b""
    head, status = done.stdout.decode().rsplit(" ", 1)
    assert head == ("" if reader.endswith(" 0") else "Poles of t")
    assert status.strip() in ("0", "141")
