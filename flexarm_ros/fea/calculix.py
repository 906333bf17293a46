"""The FEA path of sec. 2.3 / 3.2 with CalculiX: deck -> ``ccx`` modal run -> modal data -> ROM.

:func:`calculix_modal_data` writes the deck of the arm
(:func:`~flexarm_ros.fea.deck.write_arm_deck`) for one load position, runs ``ccx``
(:func:`~flexarm_ros.fea.runner.run_calculix`), reads and checks the results
(:func:`~flexarm_ros.fea.parser.read_calculix_results`,
:func:`~flexarm_ros.fea.parser.modal_data_from_results`) and keeps the modes that the torque and
sensors couple to (:func:`~flexarm_ros.fea.parser.coupled_modes`). :func:`calculix_rom` hands
them to the ROM builder (modal truncation, balanced mode selection, modal damping, actuator;
:func:`~flexarm_ros.model.rom.build_rom`) and :func:`calculix_family` does the same over the
load-position grid with :func:`~flexarm_ros.model.family.build_family` (one mode set for all
members).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from flexarm_ros.errors import ModelError
from flexarm_ros.fea.deck import CalculixDeck, DeckLayout, FeaOptions, write_arm_deck
from flexarm_ros.fea.parser import (
    CalculixResults,
    coupled_modes,
    modal_data_from_results,
    read_calculix_results,
)
from flexarm_ros.fea.runner import CalculixRun, run_calculix
from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.family import DEFAULT_POSITIONS, RomFamily, build_family
from flexarm_ros.model.modal import ModalData
from flexarm_ros.model.rom import ActuatorModel, Rom, build_rom

__all__ = [
    "DEFAULT_DAMPING",
    "DEFAULT_FEA_MODES",
    "DEFAULT_ROM_MODES",
    "FeaResult",
    "calculix_family",
    "calculix_modal_data",
    "calculix_rom",
    "jobname_for",
    "truncate_to_common_count",
]

#: Eigenmodes CalculiX computes by default (about half couple to the torque).
DEFAULT_FEA_MODES = 40
#: Flexible modes kept by the balanced selection (the paper's 11, eq. 46).
DEFAULT_ROM_MODES = 11
#: Modal damping ratio of the flexible modes (the plant_sim default).
DEFAULT_DAMPING = 0.015


@dataclass(frozen=True)
class FeaResult:
    """One CalculiX modal analysis of the arm and what was made of it.

    Attributes
    ----------
    modal : ModalData
        The coupled modes (rigid-body mode first), the input of the ROM builder.
    modal_all : ModalData
        All modes CalculiX returned (incl. out-of-plane bending, torsion, axial modes).
    results : CalculixResults
        The parsed .dat/.frd results.
    deck : CalculixDeck
        The deck that was run.
    run : CalculixRun
        Job name, directory, exit status and wall time of ``ccx``.
    load_position : float
        Payload radius [m].
    """

    modal: ModalData
    modal_all: ModalData
    results: CalculixResults
    deck: CalculixDeck
    run: CalculixRun
    load_position: float

    @property
    def layout(self) -> DeckLayout:
        """The deck's layout."""
        return self.deck.layout


def jobname_for(position: float) -> str:
    """Job name of a load position, e.g. ``'arm_190.0mm'`` for 0.19 m."""
    return f"arm_{position * 1e3:.1f}mm"


def calculix_modal_data(
    params: ArmParameters,
    *,
    directory: str | os.PathLike[str],
    jobname: str | None = None,
    options: FeaOptions | None = None,
    modes: int = DEFAULT_FEA_MODES,
    ccx: str | os.PathLike[str] | None = None,
    timeout: float = 120.0,
    rigid_tolerance: float = 1.0,
    coupling_rtol: float = 1e-6,
) -> FeaResult:
    """Run the CalculiX modal analysis of the arm with the payload at ``params.payload_position``.

    Parameters
    ----------
    params : ArmParameters
        Arm parameters (the same object the analytical model is built from).
    directory : path
        Job directory; the deck, .dat, .frd and the solver log ``<job>.log`` stay there.
    jobname : str, optional
        Default :func:`jobname_for` of the load position.
    options : FeaOptions, optional
        Section, material, mesh (default :class:`FeaOptions`).
    modes : int
        Eigenmodes to compute.
    ccx : path, optional
        CalculiX executable.
    timeout : float
        Seconds before ``ccx`` is killed.
    rigid_tolerance : float
        Natural frequency [rad/s] below which a mode is rigid-body motion.
    coupling_rtol : float
        Threshold of :func:`coupled_modes`.

    Returns
    -------
    FeaResult

    Raises
    ------
    ModelError
        If ``ccx`` is missing or times out, or the deck cannot be written.
    PlantFileError
        If the run failed or its output is not understood (message names the problem).
    """
    options = options or FeaOptions()
    position = float(params.payload_position)
    jobname = jobname or jobname_for(position)
    deck = write_arm_deck(params, options=options, modes=modes, hub="free")
    run = run_calculix(deck, directory, jobname=jobname, ccx=ccx, timeout=timeout)
    layout = deck.layout
    check = tuple(
        node for node in {layout.motor_dof[0], layout.hub_dof[0]} if options.hub_model == "lever"
    )
    results = read_calculix_results(
        run.directory,
        jobname,
        expected_modes=modes,
        returncode=run.returncode,
        check_nodes=tuple(sorted(check)),
    )
    modal_all = modal_data_from_results(
        results,
        layout,
        rigid_tolerance=rigid_tolerance,
        metadata={"jobname": jobname, "wall_time": run.wall_time},
    )
    modal = coupled_modes(modal_all, rtol=coupling_rtol)
    return FeaResult(
        modal=modal,
        modal_all=modal_all,
        results=results,
        deck=deck,
        run=run,
        load_position=position,
    )


def calculix_rom(
    params: ArmParameters,
    *,
    directory: str | os.PathLike[str],
    options: FeaOptions | None = None,
    modes: int = DEFAULT_FEA_MODES,
    n_modes: int | None = DEFAULT_ROM_MODES,
    cutoff: float = math.inf,
    damping: float = DEFAULT_DAMPING,
    actuator: ActuatorModel | None = None,
    ccx: str | os.PathLike[str] | None = None,
    timeout: float = 120.0,
) -> tuple[Rom, FeaResult]:
    """CalculiX modal analysis at one load position and the ROM built from it (sec. 3.2.2).

    Parameters
    ----------
    params, directory, options, modes, ccx, timeout
        As in :func:`calculix_modal_data`.
    n_modes : int or None
        Flexible modes kept by balanced truncation; all below ``cutoff`` when None. Fewer are
        kept when the run has fewer coupled flexible modes.
    cutoff : float
        Modal truncation frequency [rad/s].
    damping : float
        Modal damping ratio of the flexible modes.
    actuator : ActuatorModel, optional
        Current-loop model (default :class:`ActuatorModel`).

    Returns
    -------
    tuple of (Rom, FeaResult)
    """
    fea = calculix_modal_data(
        params, directory=directory, options=options, modes=modes, ccx=ccx, timeout=timeout
    )
    available = fea.modal.n_modes - fea.modal.rigid_body_modes().size
    keep = None if n_modes is None else min(n_modes, available)
    rom = build_rom(fea.modal, n_modes=keep, cutoff=cutoff, damping=damping, actuator=actuator)
    rom.plant.metadata["load_position"] = fea.load_position
    return rom, fea


def truncate_to_common_count(modal: Sequence[ModalData]) -> list[ModalData]:
    """Keep the lowest ``min(n_modes)`` modes of every member so that all hold as many modes.

    The coupled (in-plane) modes of the arm do not cross as the payload moves, so the i-th
    coupled mode is the same physical mode at every grid position; only the count above the
    highest computed eigenfrequency can differ.
    """
    if not modal:
        msg = "No modal data to truncate."
        raise ModelError(msg)
    count = min(md.n_modes for md in modal)
    return [md.subset(range(count)) if md.n_modes > count else md for md in modal]


def calculix_family(
    params: ArmParameters,
    positions: Sequence[float] = DEFAULT_POSITIONS,
    *,
    directory: str | os.PathLike[str],
    options: FeaOptions | None = None,
    modes: int = DEFAULT_FEA_MODES,
    n_modes: int | None = DEFAULT_ROM_MODES,
    cutoff: float = math.inf,
    damping: float = DEFAULT_DAMPING,
    actuator: ActuatorModel | None = None,
    ccx: str | os.PathLike[str] | None = None,
    timeout: float = 120.0,
) -> tuple[RomFamily, tuple[FeaResult, ...]]:
    """ROM family over the load positions from one CalculiX run per position (eq. 46).

    Each position gets its own job ``<directory>/<jobname_for(position)>``; the coupled modes
    are truncated to a common count (:func:`truncate_to_common_count`) and handed to
    :func:`~flexarm_ros.model.family.build_family` (``modal_data=[...]``), which selects one
    mode set for all members by the summed balanced-truncation scores.

    Parameters
    ----------
    params : ArmParameters
        Arm parameters; ``payload_position`` is replaced by each grid position.
    positions : sequence of float
        Load positions [m], strictly ascending.
    directory, options, modes, n_modes, cutoff, damping, actuator, ccx, timeout
        As in :func:`calculix_rom`.

    Returns
    -------
    tuple of (RomFamily, tuple of FeaResult)
    """
    pos = tuple(float(p) for p in positions)
    if not pos or any(b <= a for a, b in itertools.pairwise(pos)):
        msg = f"Load positions must be a non-empty, strictly ascending sequence, got {pos!r}."
        raise ModelError(msg)
    root = Path(directory)
    runs = tuple(
        calculix_modal_data(
            params.replace(payload_position=p),
            directory=root,
            options=options,
            modes=modes,
            ccx=ccx,
            timeout=timeout,
        )
        for p in pos
    )
    modal = truncate_to_common_count([r.modal for r in runs])
    flexible = modal[0].n_modes - modal[0].rigid_body_modes().size
    keep = None if n_modes is None else min(n_modes, flexible)
    family = build_family(
        params,
        pos,
        n_modes=keep,
        cutoff=cutoff,
        damping=damping,
        actuator=actuator,
        modal_data=modal,
    )
    return family, runs
