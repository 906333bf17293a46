"""Models of the flexible arm (no ROS imports).

Public API
----------
ArmParameters, PUBLISHED_PARAMETERS, load_arm_parameters
    Mechanical parameters (Table 2) and their YAML loader.
BeamModel, assemble_beam, beam_state_space, beam_modal_data, beam_poles
    The Euler–Bernoulli FE model of sec. 2.2/3.1 (formulations ``consistent``, ``published``).
ModalData, load_modal_data, save_modal_data
    Eigenfrequencies and mode shapes at actuator and sensor DOFs, and their file format.
ActuatorModel, Rom, ModeSelection, build_rom, modal_state_space, select_modes_balanced
    The reduced-order model of sec. 2.3.2/3.2.2.
RomFamily, build_family, state_transfer, DEFAULT_POSITIONS
    ROMs over the load-mass position (sec. 3.6, eq. 46).
Plant, load_plant, save_plant
    Continuous state space and the NPZ plant file format.
"""

from __future__ import annotations

from flexarm_ros.model.arm import (
    PUBLISHED_PARAMETERS,
    ArmParameters,
    arm_parameters_from_mapping,
    load_arm_parameters,
    read_ros_parameters,
)
from flexarm_ros.model.beam import (
    FORMULATIONS,
    BeamModel,
    Formulation,
    assemble_beam,
    beam_modal_data,
    beam_poles,
    beam_state_space,
    hermite_shape_functions,
)
from flexarm_ros.model.family import (
    DEFAULT_POSITIONS,
    RomFamily,
    analytical_modal_data,
    build_family,
    state_transfer,
)
from flexarm_ros.model.modal import ModalData, load_modal_data, save_modal_data
from flexarm_ros.model.plant import Plant, evaluate_state_space, load_plant, save_plant
from flexarm_ros.model.rom import (
    ActuatorModel,
    ModeSelection,
    Rom,
    build_rom,
    modal_state_space,
    select_modes_balanced,
)

__all__ = [
    "DEFAULT_POSITIONS",
    "FORMULATIONS",
    "PUBLISHED_PARAMETERS",
    "ActuatorModel",
    "ArmParameters",
    "BeamModel",
    "Formulation",
    "ModalData",
    "ModeSelection",
    "Plant",
    "Rom",
    "RomFamily",
    "analytical_modal_data",
    "arm_parameters_from_mapping",
    "assemble_beam",
    "beam_modal_data",
    "beam_poles",
    "beam_state_space",
    "build_family",
    "build_rom",
    "evaluate_state_space",
    "hermite_shape_functions",
    "load_arm_parameters",
    "load_modal_data",
    "load_plant",
    "modal_state_space",
    "read_ros_parameters",
    "save_modal_data",
    "save_plant",
    "select_modes_balanced",
    "state_transfer",
]
