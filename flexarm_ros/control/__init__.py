"""Control core: the velocity controller of eq. (47), closed-loop simulation and analysis,
and the H-infinity admissible region of (kp, ki) (sec. 2.5, 3.7). No ROS imports.

Public API
----------
ControllerDesign, VelocityController
    PI x notch x 2nd-order Butterworth low-pass, discretised (Tustin, pre-warped), with clamp,
    anti-windup, bumpless gain changes, hold and reset.
simulate_closed_loop, simulate_step_reference, simulate_step_disturbance
    Offline closed-loop simulation with the exact discrete controller (Fig. 22-24).
closed_loop_state_space, closed_loop_poles, is_stable, sensitivity_functions
    Loop analysis: poles of the discrete loop, S, T, PS, CS.
prediction_error_indices, step_response_metrics, disturbance_response_metrics
    Eq. (50) and step-response figures.
RegionProblem, Constraint, FrfPlant, compute_region, find_optimum
    The H-infinity admissible (kp, ki) set for many plants and its optimum (eq. 34-38, 48).
verify_controller, verify_optimum, hinf_norm
    Independent check of a chosen point: norms per plant and constraint, poles, margins.
"""

from __future__ import annotations

from flexarm_ros.control.closed_loop import (
    MARGINAL_TOLERANCE,
    ClosedLoopResponse,
    ClosedLoopSystem,
    LoopResponse,
    closed_loop_poles,
    closed_loop_state_space,
    is_stable,
    sensitivity_functions,
    simulate_closed_loop,
    simulate_step_disturbance,
    simulate_step_reference,
)
from flexarm_ros.control.hinf_region import (
    ActiveConstraint,
    Constraint,
    FrfPlant,
    InfeasibilityReport,
    Optimum,
    PlantRegion,
    RegionProblem,
    RegionResult,
    compute_region,
    find_optimum,
    tustin_integrator,
)
from flexarm_ros.control.metrics import (
    DisturbanceMetrics,
    PredictionErrorIndices,
    StepMetrics,
    disturbance_response_metrics,
    prediction_error,
    prediction_error_indices,
    resample,
    step_response_metrics,
)
from flexarm_ros.control.verification import (
    MarginCheck,
    NormCheck,
    StabilityCheck,
    VerificationReport,
    hinf_norm,
    verify_controller,
    verify_optimum,
)
from flexarm_ros.control.velocity_controller import (
    ANTIWINDUP_STRATEGIES,
    BUTTERWORTH_DAMPING,
    DEFAULT_LOWPASS_FREQUENCY,
    DEFAULT_NOTCH_FREQUENCY,
    DEFAULT_NOTCH_POLE_DAMPING,
    DEFAULT_NOTCH_ZERO_DAMPING,
    DEFAULT_SAMPLE_TIME,
    NYQUIST_MARGIN,
    AntiwindupStrategy,
    ControllerDesign,
    VelocityController,
    check_design_change,
    notch_damping_from_depth_width,
)

__all__ = [
    "ANTIWINDUP_STRATEGIES",
    "BUTTERWORTH_DAMPING",
    "DEFAULT_LOWPASS_FREQUENCY",
    "DEFAULT_NOTCH_FREQUENCY",
    "DEFAULT_NOTCH_POLE_DAMPING",
    "DEFAULT_NOTCH_ZERO_DAMPING",
    "DEFAULT_SAMPLE_TIME",
    "MARGINAL_TOLERANCE",
    "NYQUIST_MARGIN",
    "ActiveConstraint",
    "AntiwindupStrategy",
    "ClosedLoopResponse",
    "ClosedLoopSystem",
    "Constraint",
    "ControllerDesign",
    "DisturbanceMetrics",
    "FrfPlant",
    "InfeasibilityReport",
    "LoopResponse",
    "MarginCheck",
    "NormCheck",
    "Optimum",
    "PlantRegion",
    "PredictionErrorIndices",
    "RegionProblem",
    "RegionResult",
    "StabilityCheck",
    "StepMetrics",
    "VelocityController",
    "VerificationReport",
    "check_design_change",
    "closed_loop_poles",
    "closed_loop_state_space",
    "compute_region",
    "disturbance_response_metrics",
    "find_optimum",
    "hinf_norm",
    "is_stable",
    "notch_damping_from_depth_width",
    "prediction_error",
    "prediction_error_indices",
    "resample",
    "sensitivity_functions",
    "simulate_closed_loop",
    "simulate_step_disturbance",
    "simulate_step_reference",
    "step_response_metrics",
    "tustin_integrator",
    "verify_controller",
    "verify_optimum",
]
