"""Run the CalculiX solver ``ccx`` on a deck and keep its log.

``ccx -i <job>`` is run in the job directory with one thread (``OMP_NUM_THREADS=1``,
``CCX_NPROC_EQUATION_SOLVER=1``, ``CCX_NPROC_STIFFNESS=1``, ``CCX_NPROC_RESULTS=1`` unless set
by the caller), stdout and stderr go together, in order, to ``<job>.log``. The executable is
``$FLEXARM_CCX`` if set, else ``ccx`` on ``PATH`` (``scripts/install_calculix.sh`` installs the
Debian package ``calculix-ccx``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from flexarm_ros.errors import ModelError
from flexarm_ros.fea.deck import CalculixDeck

__all__ = ["CalculixRun", "ccx_version", "find_ccx", "run_calculix"]

_VERSION = re.compile(r"Version\s+(\d+\.\d+)")
_JOBNAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "CCX_NPROC_EQUATION_SOLVER",
    "CCX_NPROC_STIFFNESS",
    "CCX_NPROC_RESULTS",
)


@dataclass(frozen=True)
class CalculixRun:
    """One finished ``ccx`` run.

    Attributes
    ----------
    jobname : str
        Job name (the files are ``<directory>/<jobname>.inp/.dat/.frd/.log``).
    directory : Path
        Job directory.
    returncode : int
        Exit status of ``ccx`` (negative: killed by that signal).
    wall_time : float
        Wall-clock time of the solver process [s].
    executable : str
        The ``ccx`` that ran.
    """

    jobname: str
    directory: Path
    returncode: int
    wall_time: float
    executable: str

    def path(self, suffix: str) -> Path:
        """``<directory>/<jobname><suffix>``, e.g. ``run.path('.dat')``."""
        return self.directory / f"{self.jobname}{suffix}"

    @property
    def log(self) -> Path:
        """The solver's log (stdout and stderr of ``ccx``)."""
        return self.path(".log")


def find_ccx(ccx: str | os.PathLike[str] | None = None) -> str:
    """Path of the CalculiX executable: ``ccx`` argument, ``$FLEXARM_CCX``, or ``ccx`` on PATH.

    Raises
    ------
    ModelError
        If no executable is found (the message says how to install it).
    """
    candidate = str(ccx) if ccx is not None else os.environ.get("FLEXARM_CCX", "ccx")
    found = shutil.which(candidate)
    if found is None:
        msg = (
            f"The CalculiX solver {candidate!r} was not found on PATH; install it with "
            "scripts/install_calculix.sh (Debian package calculix-ccx) or set FLEXARM_CCX."
        )
        raise ModelError(msg)
    return found


def ccx_version(ccx: str | os.PathLike[str] | None = None, *, timeout: float = 30.0) -> str:
    """Version of the CalculiX executable, e.g. ``'2.20'`` (from ``ccx -v``).

    Raises
    ------
    ModelError
        If ``ccx`` is missing or does not print a version.
    """
    exe = find_ccx(ccx)
    try:
        proc = subprocess.run(  # noqa: S603 - fixed argument list
            [exe, "-v"], capture_output=True, text=True, timeout=timeout, check=False
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        msg = f"Could not run {exe!r} -v: {err}."
        raise ModelError(msg) from err
    match = _VERSION.search(proc.stdout + proc.stderr)
    if match is None:
        msg = f"{exe!r} -v printed no 'Version x.y': {(proc.stdout + proc.stderr)[:200]!r}."
        raise ModelError(msg)
    return match.group(1)


def run_calculix(
    deck: CalculixDeck | str,
    directory: str | os.PathLike[str],
    *,
    jobname: str = "arm",
    ccx: str | os.PathLike[str] | None = None,
    timeout: float = 120.0,
    threads: int = 1,
) -> CalculixRun:
    """Write ``<directory>/<jobname>.inp`` and run ``ccx -i <jobname>`` there.

    Parameters
    ----------
    deck : CalculixDeck or str
        The deck (or its .inp text).
    directory : path
        Job directory (created if missing); old result files of the job are removed first.
    jobname : str
        Job name: letters, digits, ``_``, ``-``, ``.``.
    ccx : path, optional
        Executable (default: :func:`find_ccx`).
    timeout : float
        Seconds before the solver is killed.
    threads : int
        Threads for CalculiX (``OMP_NUM_THREADS`` and ``CCX_NPROC_*`` unless already set).

    Returns
    -------
    CalculixRun
        Return code and wall time; the log is ``<directory>/<jobname>.log``. A failed run is
        *returned*, not raised: :func:`~flexarm_ros.fea.parser.read_calculix_results` names
        the failure from the log.

    Raises
    ------
    ModelError
        If ``ccx`` is missing, cannot be started, exceeds ``timeout``, or an argument is bad.
    """
    if not _JOBNAME.match(jobname):
        msg = f"Job name must be letters, digits, '_', '-' or '.', got {jobname!r}."
        raise ModelError(msg)
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        msg = f"Argument 'threads' must be an integer >= 1, got {threads!r}."
        raise ModelError(msg)
    exe = find_ccx(ccx)
    text = deck.text if isinstance(deck, CalculixDeck) else str(deck)
    workdir = Path(directory)
    workdir.mkdir(parents=True, exist_ok=True)
    for suffix in (".dat", ".frd", ".sta", ".cvg", ".12d", ".log", ".eig"):
        (workdir / f"{jobname}{suffix}").unlink(missing_ok=True)
    (workdir / f"{jobname}.inp").write_text(text, encoding="utf-8")
    env = dict(os.environ)
    for name in _THREAD_VARIABLES:
        env.setdefault(name, str(threads))
    log = workdir / f"{jobname}.log"
    start = time.perf_counter()
    try:
        with log.open("w", encoding="utf-8") as fh:
            proc = subprocess.run(  # noqa: S603 - fixed argument list
                [exe, "-i", jobname],
                cwd=workdir,
                env=env,
                stdout=fh,
                stderr=subprocess.STDOUT,
                timeout=timeout,
                check=False,
            )
    except subprocess.TimeoutExpired as err:
        msg = f"CalculiX job {jobname!r} did not finish within {timeout!r} s (log: {str(log)!r})."
        raise ModelError(msg) from err
    except OSError as err:
        msg = f"Could not start CalculiX {exe!r}: {err}."
        raise ModelError(msg) from err
    wall = time.perf_counter() - start
    return CalculixRun(
        jobname=jobname,
        directory=workdir,
        returncode=int(proc.returncode),
        wall_time=wall,
        executable=exe,
    )
