"""Read CalculiX frequency-step results (.dat, .frd, log) and turn them into :class:`ModalData`.

What is read
------------
``<job>.dat`` (written by every ``*FREQUENCY`` step)
    The eigenvalue table (eigenvalue omega^2, omega [rad/s], frequency [Hz]; a negative
    eigenvalue appears as an imaginary omega), the participation factors ``P_i = phi_i^T M R``
    and effective modal masses ``P_i^2`` for the six unit rigid motions R (translations x, y, z
    and rotations about the global x, y, z axes through the origin), the total effective mass
    ``R^T M R``, and the ``*NODE PRINT`` displacements of the output node set for every mode.
``<job>.frd`` (``*NODE FILE``)
    The program version (``1UVERSION``), and per mode the frequency [Hz] (``100CL`` record,
    10 significant digits) and the nodal displacements (``DISP``); used to check the .dat.
``<job>.log`` (stdout and stderr of ``ccx``)
    Any ``*ERROR`` line, the ``Job finished`` mark and the program version.

Normalisation (verified, see the tests): CalculiX 2.20 writes mass-normalised eigenvectors,
``phi^T M phi = 1`` ("All output of the eigenmodes is normalized by means of the mass matrix",
CalculiX manual, *Frequency analysis*), which is what :class:`ModalData` needs; no rescaling is
done. :func:`modal_data_from_results` checks it on every run with identities that hold only for
mass-normalised modes of a free hub: the rigid-body mode's hub angle is ``1/sqrt(J)`` with the
inertia J the deck was written with, its z-rotation participation factor is
``P_zrot = phi^T M R_z = sqrt(J)`` (so ``P_zrot * phi_hub = 1``), and every flexible mode has
``P_zrot = 0`` (it is M-orthogonal to the rigid rotation). The last two use CalculiX's own
participation factors, which in 2.20 leave out the masses of ``*RIGID BODY`` nodes; they are
checked for the default lever hub only.

Every inconsistency raises :class:`~flexarm_ros.errors.PlantFileError` with a message that names
the file and the problem: a failed run, a missing or truncated table, fewer modes than requested,
an unsupported version, a mode shape the .frd and .dat disagree on, negative eigenvalues, a wrong
number of rigid-body modes or a failed normalisation check.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexarm_ros.errors import PlantFileError
from flexarm_ros.fea.deck import DeckLayout
from flexarm_ros.model.modal import ARM_DISPLACEMENT, MOTOR_ANGLE, ModalData

__all__ = [
    "HUB_ANGLE",
    "SUPPORTED_VERSIONS",
    "CalculixResults",
    "FrdResults",
    "check_log",
    "coupled_modes",
    "modal_data_from_results",
    "parse_dat",
    "parse_frd",
    "read_calculix_results",
]

FloatArray = NDArray[np.float64]

#: CalculiX versions whose output format this parser has been checked against.
SUPPORTED_VERSIONS: tuple[str, ...] = ("2.20",)
#: Extra sensor row of the CalculiX modal data: the hub angle [rad].
HUB_ANGLE = "hub_angle"

# A Fortran real: 0.1234567E+01, -1.5E-03, and 0.1234567-100 (three-digit exponent, no 'E').
_REAL = r"[-+]?(?:\d+\.\d*|\.\d+)(?:[EeDd][-+]?\d+|[-+]\d{3})?"
_REAL_RE = re.compile(_REAL)
_ROW_RE = re.compile(rf"^\s*(\d+)((?:\s*{_REAL})+)\s*$")
_VERSION_RE = re.compile(r"Version\s+(\d+\.\d+)")
_EIGEN_HEADER = "E I G E N V A L U E   O U T P U T"
_PARTICIPATION = "P A R T I C I P A T I O N   F A C T O R S"
_MODAL_MASS = "E F F E C T I V E   M O D A L   M A S S"
_TOTAL_MASS = "T O T A L   E F F E C T I V E   M A S S"
_MODE_BLOCK = re.compile(r"E I G E N V A L U E\s+N U M B E R\s+(\d+)")
# Any spaced-capitals title line ("     P A R T I C I P A T I O N ...") ends a table.
_TITLE = re.compile(r"^[ \t]*(?:[A-Z] ){2,}[A-Z].*$", re.MULTILINE)
_DISPLACEMENTS = re.compile(r"displacements \(vx,vy,vz\) for set (\S+)")


def _floats(text: str) -> list[float]:
    out = []
    for token in _REAL_RE.findall(text):
        t = token.replace("D", "E").replace("d", "E")
        if "E" not in t.upper() and re.search(r"\d[-+]\d{3}$", t):
            t = t[:-4] + "E" + t[-4:]
        out.append(float(t))
    return out


@dataclass(frozen=True)
class CalculixResults:
    """The frequency-step results of one CalculiX job (all modes, as CalculiX wrote them).

    Attributes
    ----------
    eigenvalues : ndarray
        (k,) eigenvalues omega^2 [rad^2/s^2], in CalculiX's (ascending) order.
    frequencies_hz : ndarray
        (k,) frequencies [Hz] from the .dat (0 for a negative eigenvalue).
    participation : ndarray
        (k, 6) participation factors ``phi^T M R`` for x, y, z, x-rot, y-rot, z-rot
        [sqrt(kg), sqrt(kg) m].
    effective_mass : ndarray
        (k, 6) effective modal masses ``P^2`` [kg, kg m^2].
    total_effective_mass : ndarray
        (6,) ``R^T M R`` of the model [kg, kg m^2].
    displacements : dict of int to ndarray
        Node number -> (k, 3) printed displacements (for a rigid-body ROT NODE: rotations).
    version : str
        CalculiX version that wrote the results (from the .frd or the log), e.g. ``'2.20'``.
    source : str
        Path of the .dat file.
    frd_frequencies_hz : ndarray or None
        (k,) frequencies [Hz] from the .frd (10 digits), when it was read.
    """

    eigenvalues: FloatArray
    frequencies_hz: FloatArray
    participation: FloatArray
    effective_mass: FloatArray
    total_effective_mass: FloatArray
    displacements: dict[int, FloatArray]
    version: str = ""
    source: str = ""
    frd_frequencies_hz: FloatArray | None = None

    @property
    def n_modes(self) -> int:
        """Number of modes k."""
        return int(self.eigenvalues.size)

    @property
    def omega(self) -> FloatArray:
        """Natural frequencies [rad/s]: ``sqrt(|eigenvalue|)`` (sign lost; see ``eigenvalues``)."""
        return np.sqrt(np.abs(self.eigenvalues))

    def dof(self, node: int, dof: int) -> FloatArray:
        """Mode shape values (k,) of ``node``'s DOF 1, 2 or 3 (printed by ``*NODE PRINT``)."""
        if node not in self.displacements:
            msg = (
                f"CalculiX results {self.source!r} hold no displacements of node {node!r}; "
                f"printed nodes are {sorted(self.displacements)!r}."
            )
            raise PlantFileError(msg)
        return self.displacements[node][:, dof - 1]


@dataclass(frozen=True)
class FrdResults:
    """What :func:`parse_frd` reads from a .frd file: version, mode frequencies, displacements."""

    version: str
    frequencies_hz: FloatArray
    displacements: dict[int, FloatArray] = field(default_factory=dict)


def _section(text: str, title: str, source: str, *, required: bool = True) -> str:
    count = text.count(title)
    if count == 0:
        if required:
            msg = f"CalculiX file {source!r} has no '{title}' table (not a frequency step?)."
            raise PlantFileError(msg)
        return ""
    if count > 1:
        msg = (
            f"CalculiX file {source!r} holds {count} '{title}' tables; expected one "
            "*FREQUENCY step."
        )
        raise PlantFileError(msg)
    start = text.index(title) + len(title)
    ends = [text.find(t, start) for t in (_EIGEN_HEADER, _PARTICIPATION, _MODAL_MASS, _TOTAL_MASS)]
    block = _MODE_BLOCK.search(text, start)
    if block:
        ends.append(block.start())
    title_line = _TITLE.search(text, start)
    if title_line:
        ends.append(title_line.start())
    ends = [e for e in ends if e > 0]
    return text[start : min(ends) if ends else len(text)]


def _table(block: str, columns: int, what: str, source: str) -> tuple[list[int], FloatArray]:
    numbers: list[int] = []
    rows: list[list[float]] = []
    for line in block.splitlines():
        m = _ROW_RE.match(line)
        if not m:
            continue
        values = _floats(m.group(2))
        if len(values) != columns:
            msg = (
                f"CalculiX file {source!r}: a row of the {what} table has {len(values)} "
                f"numbers, expected {columns}: {line.strip()!r}."
            )
            raise PlantFileError(msg)
        numbers.append(int(m.group(1)))
        rows.append(values)
    return numbers, np.array(rows, dtype=float).reshape(len(rows), columns)


def parse_dat(path: str | Path) -> CalculixResults:
    """Parse the .dat file of a CalculiX ``*FREQUENCY`` step.

    Parameters
    ----------
    path : path
        The ``<job>.dat`` file.

    Returns
    -------
    CalculixResults
        Without version information (see :func:`read_calculix_results`).

    Raises
    ------
    PlantFileError
        If the file is missing or empty, a table is missing, duplicated or malformed, the mode
        numbers are not 1..k, or a mode lacks its displacement block.
    """
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        msg = f"CalculiX results file {source!r} cannot be read: {err}."
        raise PlantFileError(msg) from err
    if not text.strip():
        msg = f"CalculiX results file {source!r} is empty (the run stopped before the solve?)."
        raise PlantFileError(msg)
    numbers, eig = _table(_section(text, _EIGEN_HEADER, source), 4, "eigenvalue", source)
    k = len(numbers)
    if k == 0 or numbers != list(range(1, k + 1)):
        msg = f"CalculiX file {source!r}: eigenvalue table lists modes {numbers!r}, not 1..k."
        raise PlantFileError(msg)
    tables = {}
    for title, what in ((_PARTICIPATION, "participation factor"), (_MODAL_MASS, "modal mass")):
        nums, values = _table(_section(text, title, source), 6, what, source)
        if nums != numbers:
            msg = (
                f"CalculiX file {source!r}: the {what} table lists modes {nums!r}, "
                f"the eigenvalue table 1..{k}."
            )
            raise PlantFileError(msg)
        tables[what] = values
    total_block = _section(text, _TOTAL_MASS, source)
    total = _floats(total_block.split("Z-ROTATION", 1)[-1])
    if len(total) < 6:
        msg = f"CalculiX file {source!r}: the total effective mass row has {len(total)} numbers."
        raise PlantFileError(msg)
    displacements = _parse_mode_blocks(text, k, source)
    return CalculixResults(
        eigenvalues=eig[:, 0],
        frequencies_hz=eig[:, 2],
        participation=tables["participation factor"],
        effective_mass=tables["modal mass"],
        total_effective_mass=np.array(total[:6]),
        displacements=displacements,
        source=source,
    )


def _parse_mode_blocks(text: str, k: int, source: str) -> dict[int, FloatArray]:
    blocks = list(_MODE_BLOCK.finditer(text))
    if not blocks:
        return {}
    modes = [int(b.group(1)) for b in blocks]
    if modes != list(range(1, k + 1)):
        msg = (
            f"CalculiX file {source!r}: displacement blocks for modes {modes[:5]!r}... "
            f"({len(modes)} blocks), expected one for each of the {k} modes."
        )
        raise PlantFileError(msg)
    per_mode: list[dict[int, list[float]]] = []
    for b, nxt in zip(blocks, [*blocks[1:], None], strict=True):
        chunk = text[b.end() : nxt.start() if nxt else len(text)]
        values: dict[int, list[float]] = {}
        for line in chunk.splitlines():
            m = _ROW_RE.match(line)
            if m:
                row = _floats(m.group(2))
                if len(row) != 3:
                    msg = (
                        f"CalculiX file {source!r}: displacement row {line.strip()!r} of mode "
                        f"{b.group(1)} has {len(row)} numbers, expected 3."
                    )
                    raise PlantFileError(msg)
                values[int(m.group(1))] = row
        per_mode.append(values)
    nodes = sorted(per_mode[0])
    for i, values in enumerate(per_mode):
        if sorted(values) != nodes:
            msg = (
                f"CalculiX file {source!r}: mode {i + 1} prints nodes {sorted(values)!r}, "
                f"mode 1 printed {nodes!r}."
            )
            raise PlantFileError(msg)
    return {n: np.array([values[n] for values in per_mode], dtype=float) for n in nodes}


def parse_frd(path: str | Path, *, nodes: tuple[int, ...] = ()) -> FrdResults:
    """Parse a CalculiX .frd result file (ASCII): version, mode frequencies, displacements.

    Parameters
    ----------
    path : path
        The ``<job>.frd`` file.
    nodes : tuple of int
        Nodes whose ``DISP`` values to keep (none by default).

    Raises
    ------
    PlantFileError
        If the file is missing, has no version record or no ``DISP`` blocks, or a block is
        truncated.
    """
    path = Path(path)
    source = str(path)
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as err:
        msg = f"CalculiX result file {source!r} cannot be read: {err}."
        raise PlantFileError(msg) from err
    version = ""
    wanted = set(nodes)
    freqs: list[float] = []
    disp: dict[int, list[list[float]]] = {n: [] for n in wanted}
    in_disp = False
    for line in lines:
        if line.startswith("    1UVERSION"):
            m = _VERSION_RE.search(line)
            version = m.group(1) if m else ""
        elif line.startswith("  100CL"):
            values = _floats(line[12:25])
            if not values:
                msg = f"CalculiX result file {source!r}: malformed 100CL record {line!r}."
                raise PlantFileError(msg)
            freqs.append(values[0])
            in_disp = False
        elif line.startswith(" -4"):
            in_disp = line.split()[1] == "DISP"
        elif line.startswith(" -3"):
            in_disp = False
        elif in_disp and line.startswith(" -1") and wanted:
            width = 10 if len(line) >= 49 else 5  # long (I10) or short (I5) node numbers
            node = int(line[3 : 3 + width])
            if node in wanted:
                disp[node].append(_floats(line[3 + width :])[:3])
    if not version:
        msg = f"CalculiX result file {source!r} has no '1UVERSION' record."
        raise PlantFileError(msg)
    if not freqs:
        msg = f"CalculiX result file {source!r} holds no result blocks (no *NODE FILE output?)."
        raise PlantFileError(msg)
    arrays = {}
    for n, rows in disp.items():
        if len(rows) != len(freqs):
            msg = (
                f"CalculiX result file {source!r}: node {n} has displacements for {len(rows)} "
                f"of the {len(freqs)} modes."
            )
            raise PlantFileError(msg)
        arrays[n] = np.array(rows, dtype=float)
    return FrdResults(version=version, frequencies_hz=np.array(freqs), displacements=arrays)


def check_log(path: str | Path) -> str:
    """Check the solver log of a run; return the CalculiX version it reports.

    Raises
    ------
    PlantFileError
        If the log is missing, holds an ``*ERROR`` line (the message quotes it), lacks the
        ``Job finished`` mark, or names no version.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        msg = f"CalculiX log {str(path)!r} cannot be read: {err}."
        raise PlantFileError(msg) from err
    errors = [ln.strip() for ln in text.splitlines() if "*ERROR" in ln]
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        msg = f"CalculiX reported an error in {str(path)!r}: {errors[0]!r}{more}."
        raise PlantFileError(msg)
    if "Job finished" not in text:
        tail = " | ".join(ln.strip() for ln in text.splitlines()[-3:] if ln.strip())
        msg = (
            f"CalculiX did not finish the job (no 'Job finished' in {str(path)!r}); "
            f"the log ends with {tail!r}."
        )
        raise PlantFileError(msg)
    m = _VERSION_RE.search(text)
    if m is None:
        msg = f"CalculiX log {str(path)!r} names no program version."
        raise PlantFileError(msg)
    return m.group(1)


def read_calculix_results(
    directory: str | Path,
    jobname: str,
    *,
    expected_modes: int | None = None,
    returncode: int | None = None,
    supported_versions: tuple[str, ...] = SUPPORTED_VERSIONS,
    check_nodes: tuple[int, ...] = (),
) -> CalculixResults:
    """Read and check the results of job ``jobname`` in ``directory`` (log, .dat and .frd).

    Parameters
    ----------
    directory : path
        Job directory.
    jobname : str
        Job name (files ``<jobname>.log``, ``.dat``, ``.frd``).
    expected_modes : int, optional
        Number of modes requested; fewer in the .dat is an error.
    returncode : int, optional
        Exit status of ``ccx``; non-zero is an error (the log's first ``*ERROR`` is quoted).
    supported_versions : tuple of str
        Versions whose format is known (:data:`SUPPORTED_VERSIONS`).
    check_nodes : tuple of int
        Nodes whose .dat displacements must agree with the .frd (5 significant digits there).

    Returns
    -------
    CalculixResults
        With ``version`` and ``frd_frequencies_hz``.

    Raises
    ------
    PlantFileError
        For a failed run, an unsupported version, missing modes, or .dat and .frd that disagree.
    """
    directory = Path(directory)
    log = directory / f"{jobname}.log"
    if returncode not in (None, 0):
        detail = ""
        try:
            check_log(log)
        except PlantFileError as err:
            detail = f" {err}"
        signal = f" (killed by signal {-returncode})" if returncode < 0 else ""
        msg = f"CalculiX job {jobname!r} failed with exit status {returncode}{signal}.{detail}"
        raise PlantFileError(msg)
    log_version = check_log(log)
    frd = parse_frd(directory / f"{jobname}.frd", nodes=check_nodes)
    for version, where in ((frd.version, "result file"), (log_version, "log")):
        if version not in supported_versions:
            msg = (
                f"CalculiX version {version!r} (from the {where} of job {jobname!r}) is not "
                f"one whose output format has been checked {supported_versions!r}."
            )
            raise PlantFileError(msg)
    dat = parse_dat(directory / f"{jobname}.dat")
    if expected_modes is not None and dat.n_modes != expected_modes:
        msg = (
            f"CalculiX job {jobname!r} returned {dat.n_modes} modes, {expected_modes} were "
            "requested (missing modes)."
        )
        raise PlantFileError(msg)
    if frd.frequencies_hz.size != dat.n_modes:
        msg = (
            f"CalculiX job {jobname!r}: the .frd holds {frd.frequencies_hz.size} modes, the .dat "
            f"{dat.n_modes}."
        )
        raise PlantFileError(msg)
    scale = max(float(np.max(np.abs(dat.frequencies_hz))), 1.0)
    worst = float(np.max(np.abs(frd.frequencies_hz - dat.frequencies_hz)))
    if worst > 1e-5 * scale:
        msg = f"CalculiX job {jobname!r}: .frd and .dat frequencies differ by up to {worst!r} Hz."
        raise PlantFileError(msg)
    for node in check_nodes:
        a, b = frd.displacements[node], dat.displacements.get(node)
        if b is None:
            msg = f"CalculiX job {jobname!r}: node {node} is in the .frd but not in the .dat."
            raise PlantFileError(msg)
        tol = 2e-5 * np.max(np.abs(b), axis=1, keepdims=True) + 1e-300
        if np.any(np.abs(a - b) > tol):
            msg = (
                f"CalculiX job {jobname!r}: the .frd and .dat mode shapes of node {node} "
                "disagree beyond the printed precision."
            )
            raise PlantFileError(msg)
    return CalculixResults(
        eigenvalues=dat.eigenvalues,
        frequencies_hz=dat.frequencies_hz,
        participation=dat.participation,
        effective_mass=dat.effective_mass,
        total_effective_mass=dat.total_effective_mass,
        displacements=dat.displacements,
        version=frd.version,
        source=dat.source,
        frd_frequencies_hz=frd.frequencies_hz,
    )


def modal_data_from_results(
    results: CalculixResults,
    layout: DeckLayout,
    *,
    rigid_tolerance: float = 1.0,
    normalisation_tolerance: float = 1e-3,
    metadata: Mapping[str, Any] | None = None,
) -> ModalData:
    """Modal data (all modes) of a free-hub CalculiX run, at the actuator and sensor DOFs.

    The actuator and ``motor_angle`` rows are the motor angle per unit modal coordinate
    (``scale * u[node, dof]`` of :attr:`DeckLayout.motor_dof`, [rad/sqrt(kg m^2)]), the torque
    acting on the same DOF; ``arm_displacement`` is DOF 2 (tangential, y) of the sensor node [m];
    ``hub_angle`` is the hub angle [rad]. Modes with ``omega < rigid_tolerance`` are rigid-body
    modes (omega set to 0).

    Parameters
    ----------
    results : CalculixResults
        From :func:`read_calculix_results`.
    layout : DeckLayout
        The deck's layout (a free hub).
    rigid_tolerance : float
        Natural frequency [rad/s] below which a mode counts as rigid-body motion (the numerical
        zero of the solver is ~1e-2 rad/s; the arm's lowest flexible mode is > 100 rad/s).
    normalisation_tolerance : float
        Allowed relative error of the two normalisation identities (module docstring).
    metadata : mapping, optional
        Extra provenance stored in ``ModalData.metadata``.

    Returns
    -------
    ModalData
        All k modes, ascending, signs normalised (actuator entry >= 0).

    Raises
    ------
    PlantFileError
        If the hub is fixed, an eigenvalue is negative beyond ``rigid_tolerance`` (spurious modes
        of a failed solve), the number of rigid-body modes is not the expected one (a mechanism),
        or a normalisation identity fails.
    """
    source = results.source
    if layout.hub != "free" or layout.motor_dof[0] == 0:
        msg = "Modal data for the ROM need a free hub (an actuator); the deck has a fixed hub."
        raise PlantFileError(msg)
    lam = results.eigenvalues
    omega = results.omega
    negative = np.flatnonzero((lam < 0.0) & (omega >= rigid_tolerance))
    if negative.size:
        msg = (
            f"CalculiX results {source!r} hold {negative.size} negative eigenvalue(s) beyond "
            f"the rigid-body tolerance (modes {(negative + 1).tolist()[:5]!r}, omega = "
            f"{omega[negative][:3].round(2).tolist()!r}j rad/s): spurious modes of a failed "
            "eigenvalue solve."
        )
        raise PlantFileError(msg)
    rigid = np.flatnonzero(omega < rigid_tolerance)
    if rigid.size != layout.expected_rigid_modes:
        msg = (
            f"CalculiX results {source!r} have {rigid.size} rigid-body mode(s) "
            f"(omega < {rigid_tolerance!r} rad/s), the model should have "
            f"{layout.expected_rigid_modes}: a part is not connected (a mechanism) or a "
            "support is missing."
        )
        raise PlantFileError(msg)
    node, dof, scale = layout.motor_dof
    motor = scale * results.dof(node, dof)
    hnode, hdof, hscale = layout.hub_dof
    hub = hscale * results.dof(hnode, hdof)
    sensor = results.dof(layout.sensor_node, 2)
    checks = _normalisation_checks(results, rigid, hub, layout, normalisation_tolerance)
    omega = omega.copy()
    omega[rigid] = 0.0
    order = np.argsort(omega, kind="stable")
    meta: dict[str, Any] = {
        "source": "calculix",
        "calculix_version": results.version,
        "calculix_results": source,
        "rigid_body_inertia": float(1.0 / motor[rigid[0]] ** 2) if rigid.size else None,
        "total_effective_inertia": float(results.total_effective_mass[5]),
        "normalisation_checks": checks,
        "calculix_mode_numbers": (order + 1).tolist(),
    }
    meta.update(layout.metadata)
    meta.update(metadata or {})
    data = ModalData(
        omega[order],
        motor[order],
        np.vstack((motor, sensor, hub))[:, order],
        (MOTOR_ANGLE, ARM_DISPLACEMENT, HUB_ANGLE),
        ("rad", "m", "rad"),
        meta,
    )
    return data.normalised_signs()


def _normalisation_checks(
    results: CalculixResults,
    rigid: NDArray[np.intp],
    hub: FloatArray,
    layout: DeckLayout,
    tolerance: float,
) -> dict[str, float]:
    """Check the normalisation identities of the module docstring; raise when one fails.

    ``deck_inertia_times_shape_squared``: ``J_deck * phi_hub^2 = 1`` for the rigid-body mode,
    with the inertia the deck was written with. ``rigid_participation_times_shape`` and
    ``flexible_participation_ratio``: ``P_zrot * phi_hub = 1`` and ``P_zrot = 0`` from CalculiX's
    own participation factors; only with the lever hub, because CalculiX 2.20 leaves the masses
    of ``*RIGID BODY`` nodes out of its participation factors (``P_zrot * phi_hub`` comes out as
    ``(J - J_hub - J_rotor)/J`` there).
    """
    if rigid.size != 1:
        return {}
    source = results.source
    r = int(rigid[0])
    checks: dict[str, float] = {}
    deck = float(layout.total_inertia * hub[r] ** 2)
    checks["deck_inertia_times_shape_squared"] = deck
    if not math.isfinite(deck) or abs(deck - 1.0) > tolerance:
        msg = (
            f"CalculiX results {source!r}: the rigid-body mode has J_deck * phi_hub^2 = "
            f"{deck!r}, not 1; the eigenvectors are not mass-normalised as expected."
        )
        raise PlantFileError(msg)
    if layout.metadata.get("options", {}).get("hub_model", "lever") != "lever":
        return checks
    p_z = results.participation[:, 5]
    product = float(p_z[r] * hub[r])
    flexible = np.delete(np.arange(results.n_modes), r)
    ortho = float(np.max(np.abs(p_z[flexible])) / abs(p_z[r])) if flexible.size else 0.0
    if not math.isfinite(product) or abs(abs(product) - 1.0) > tolerance:
        msg = (
            f"CalculiX results {source!r}: the rigid-body mode has P_zrot * phi_hub = "
            f"{product!r}, not 1; the eigenvectors are not mass-normalised as expected."
        )
        raise PlantFileError(msg)
    if ortho > tolerance:
        msg = (
            f"CalculiX results {source!r}: a flexible mode has a z-rotation participation "
            f"{ortho!r} times the rigid mode's; the modes are not M-orthogonal to the rotation."
        )
        raise PlantFileError(msg)
    checks["rigid_participation_times_shape"] = abs(product)
    checks["flexible_participation_ratio"] = ortho
    return checks


def coupled_modes(modal: ModalData, *, rtol: float = 1e-6) -> ModalData:
    """Keep the modes that the torque excites or a sensor sees; drop the decoupled ones.

    The strip is symmetric about the plane of motion, so its out-of-plane bending, torsion and
    axial modes have (numerically) zero actuator and sensor entries: they cannot appear in any
    input-output relation (sec. 3.2.2: mode 3 of Fig. 10 "is not" important). A mode is kept
    when its actuator entry or one of its sensor entries exceeds ``rtol`` times the largest
    entry of that row. Rigid-body modes are always kept.

    Parameters
    ----------
    modal : ModalData
        All modes of a CalculiX run.
    rtol : float
        Relative threshold (> 0).
    """
    if not (math.isfinite(rtol) and rtol > 0.0):
        msg = f"Argument 'rtol' must be a positive number, got {rtol!r}."
        raise PlantFileError(msg)
    rows = np.vstack((modal.actuator, modal.sensors))
    peak = np.max(np.abs(rows), axis=1, keepdims=True)
    relevant = np.any(np.abs(rows) > rtol * np.where(peak > 0.0, peak, np.inf), axis=0)
    relevant[modal.rigid_body_modes()] = True
    sub = modal.subset(np.flatnonzero(relevant))
    meta = dict(sub.metadata)
    numbers = meta.get("calculix_mode_numbers")
    if isinstance(numbers, list) and len(numbers) == modal.n_modes:
        meta["calculix_mode_numbers"] = [numbers[i] for i in np.flatnonzero(relevant)]
    meta["dropped_decoupled_modes"] = int(modal.n_modes - sub.n_modes)
    return ModalData(
        sub.omega, sub.actuator, sub.sensors, sub.sensor_names, sub.sensor_units, meta
    )
