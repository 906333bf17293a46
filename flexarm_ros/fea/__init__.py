"""FEA path of the workflow with the open-source solver CalculiX (sec. 2.3, 3.2 of the paper).

No ROS imports. The CalculiX executable ``ccx`` (Debian package ``calculix-ccx``, version 2.20;
``scripts/install_calculix.sh``) is only needed to *run* a job; decks and results can be written
and parsed without it.

Public API
----------
FeaOptions, StripSection, CalculixDeck, DeckLayout, write_arm_deck, write_cantilever_deck
    The CalculiX input deck of the arm (hub, rotor/coupling, payload, sensor) from
    :class:`~flexarm_ros.model.arm.ArmParameters`.
CalculixRun, run_calculix, find_ccx, ccx_version
    Running ``ccx`` with its log kept as ``<job>.log``.
CalculixResults, FrdResults, parse_dat, parse_frd, check_log, read_calculix_results,
modal_data_from_results, coupled_modes, SUPPORTED_VERSIONS, HUB_ANGLE
    Reading and checking the .dat/.frd/log of a ``*FREQUENCY`` step and turning it into
    mass-normalised :class:`~flexarm_ros.model.modal.ModalData`.
FeaResult, calculix_modal_data, calculix_rom, calculix_family, truncate_to_common_count,
jobname_for, DEFAULT_FEA_MODES, DEFAULT_ROM_MODES, DEFAULT_DAMPING
    The pipeline deck -> ccx -> modal data -> ROM (family).
"""

from __future__ import annotations

from flexarm_ros.fea.calculix import (
    DEFAULT_DAMPING,
    DEFAULT_FEA_MODES,
    DEFAULT_ROM_MODES,
    FeaResult,
    calculix_family,
    calculix_modal_data,
    calculix_rom,
    jobname_for,
    truncate_to_common_count,
)
from flexarm_ros.fea.deck import (
    ELEMENT_TYPES,
    HUB_CONDITIONS,
    HUB_MODELS,
    CalculixDeck,
    DeckLayout,
    ElementType,
    FeaOptions,
    HubCondition,
    HubModel,
    StripSection,
    write_arm_deck,
    write_cantilever_deck,
)
from flexarm_ros.fea.parser import (
    HUB_ANGLE,
    SUPPORTED_VERSIONS,
    CalculixResults,
    FrdResults,
    check_log,
    coupled_modes,
    modal_data_from_results,
    parse_dat,
    parse_frd,
    read_calculix_results,
)
from flexarm_ros.fea.runner import CalculixRun, ccx_version, find_ccx, run_calculix

__all__ = [
    "DEFAULT_DAMPING",
    "DEFAULT_FEA_MODES",
    "DEFAULT_ROM_MODES",
    "ELEMENT_TYPES",
    "HUB_ANGLE",
    "HUB_CONDITIONS",
    "HUB_MODELS",
    "SUPPORTED_VERSIONS",
    "CalculixDeck",
    "CalculixResults",
    "CalculixRun",
    "DeckLayout",
    "ElementType",
    "FeaOptions",
    "FeaResult",
    "FrdResults",
    "HubCondition",
    "HubModel",
    "StripSection",
    "calculix_family",
    "calculix_modal_data",
    "calculix_rom",
    "ccx_version",
    "check_log",
    "coupled_modes",
    "find_ccx",
    "jobname_for",
    "modal_data_from_results",
    "parse_dat",
    "parse_frd",
    "read_calculix_results",
    "run_calculix",
    "truncate_to_common_count",
    "write_arm_deck",
    "write_cantilever_deck",
]
