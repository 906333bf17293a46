"""Independent multibody model of the bench arm on Exudyn (no ROS, no :mod:`flexarm_ros.model`).

Public API
----------
MultibodyPlant
    The stage as a flexible multibody system stepped per sample (the per-sample interface of
    ``flexarm_ros.sim.PlantSimulator``) or in batch.
PlantReading
    One sample of the sensors.
BenchLinearization, linearize, sensitivity_peak, bench_sensitivity_peaks
    The arm's linearisation about the operating point (drive chain and delay included,
    discretised) and Ms = ||S||_inf of a controller on it per load position.
MultibodyBackend, bench_parameters_for
    The plant as ``plant_sim``'s ``multibody`` backend (bench file, dial position, status).
BenchArmParameters, StageParameters, DriveParameters, IntegratorSettings
    Its parameters; :func:`load_bench_arm` reads them from ``config/bench_arm.yaml``.
substeps_for, period_error
    The time-step rule of the integrator.
ancf_shape_functions
    Shape functions of the ANCF cable element (for payload and sensor placement).
"""

from __future__ import annotations

from flexarm_ros.multibody.backend import MultibodyBackend, bench_parameters_for
from flexarm_ros.multibody.linearization import (
    BenchLinearization,
    SensitivityPeak,
    bench_sensitivity_peaks,
    linearize,
    sensitivity_peak,
)
from flexarm_ros.multibody.parameters import (
    BENCH_ARM_FILE,
    GRAVITY_ACCEL_RANGE_50G,
    BenchArmParameters,
    DriveParameters,
    IntegratorSettings,
    StageParameters,
    load_bench_arm,
    period_error,
    substeps_for,
)
from flexarm_ros.multibody.plant import (
    EXUDYN_MODULE,
    MultibodyPlant,
    PlantReading,
    ancf_shape_functions,
)

__all__ = [
    "BENCH_ARM_FILE",
    "EXUDYN_MODULE",
    "GRAVITY_ACCEL_RANGE_50G",
    "BenchArmParameters",
    "BenchLinearization",
    "DriveParameters",
    "IntegratorSettings",
    "MultibodyBackend",
    "MultibodyPlant",
    "PlantReading",
    "SensitivityPeak",
    "StageParameters",
    "ancf_shape_functions",
    "bench_parameters_for",
    "bench_sensitivity_peaks",
    "linearize",
    "load_bench_arm",
    "period_error",
    "sensitivity_peak",
    "substeps_for",
]
