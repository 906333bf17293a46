"""Small-amplitude eigenfrequencies of the multibody plant against the consistent FE model.

Exudyn linearises the assembled system about its straight rest state and projects the clamp and
pin constraints out (``ComputeODE2Eigenvalues``); the FE model of :mod:`flexarm_ros.model.beam` is
assembled with the same parameters and the same mesh. The multibody model has axial degrees of
freedom that a transverse-only model lacks (axial cable modes, the payload's axial mode), so each
FE mode is matched to the nearest multibody eigenvalue.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flexarm_ros.model.arm import ArmParameters
from flexarm_ros.model.beam import assemble_beam, beam_modal_data
from flexarm_ros.multibody import BenchArmParameters, MultibodyPlant, StageParameters


def _multibody_omegas(stage: StageParameters) -> np.ndarray:
    plant = MultibodyPlant(BenchArmParameters(stage=stage))
    eigenvalues, _ = plant.mbs.ComputeODE2Eigenvalues()
    return np.sort(np.sqrt(np.abs(np.asarray(eigenvalues))))


def _fe_omegas(stage: StageParameters) -> np.ndarray:
    names = ("hub_inertia", "arm_length", "mass_per_length", "flexural_rigidity", "payload_mass",
             "payload_position", "payload_inertia", "sensor_position", "elements",
             "rotor_inertia", "coupling_stiffness")
    params = ArmParameters(**{n: getattr(stage, n) for n in names})
    return beam_modal_data(assemble_beam(params)).omega


def _relative_errors(fe: np.ndarray, mb: np.ndarray) -> np.ndarray:
    nearest = np.array([mb[np.argmin(np.abs(mb - w))] for w in fe])
    return np.abs(nearest - fe) / fe


@pytest.mark.parametrize("position", [0.18, 0.19, 0.20])
def test_first_four_modes_equal_the_fe_model_rigid_coupling(position: float) -> None:
    stage = StageParameters(payload_position=position, rotor_inertia=0.0,
                            coupling_stiffness=math.inf, elements=8)
    fe = _fe_omegas(stage)[1:5]  # skip the rigid-body mode
    mb = _multibody_omegas(stage)
    errors = _relative_errors(fe, mb)
    assert fe[0] > 200.0  # the first bending mode, not a near-zero rigid mode
    assert np.max(errors) <= 1e-6, (fe, errors)
    # the rigid rotation is a zero eigenvalue of the multibody model too
    assert mb[0] < 1e-3 * fe[0]


def test_coupling_mode_with_rotor_equals_the_fe_model() -> None:
    stage = StageParameters(payload_position=0.19, rotor_inertia=1.5e-4,
                            coupling_stiffness=982.5, elements=8)
    fe = _fe_omegas(stage)
    coupling = fe[np.argmin(np.abs(fe - 2640.0))]
    assert abs(coupling - 2640.06) < 0.1  # config/arm.yaml's coupling mode
    errors = _relative_errors(fe[1:6], _multibody_omegas(stage))
    assert np.max(errors) <= 1e-6, (fe[1:6], errors)


def test_payload_with_rotary_inertia_equals_the_fe_model() -> None:
    stage = StageParameters(payload_position=0.19, payload_inertia=2e-4, rotor_inertia=0.0,
                            coupling_stiffness=math.inf, elements=8)
    fe = _fe_omegas(stage)[1:5]
    errors = _relative_errors(fe, _multibody_omegas(stage))
    assert np.max(errors) <= 1e-6, (fe, errors)
