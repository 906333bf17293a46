"""Offline analysis of recorded experiments and digital-twin model update (no ROS imports).

From a bag alone (the excitation design travels in the bag) the analysis finds the experiments,
estimates the FRF of every measured channel with its confidence band, fits a parametric model,
compares the measurement with the analytical beam model and the ROM (Fig. 13/14), computes the
H-infinity region of the PI gains for the recorded load positions (Fig. 20/21) and predicts the
recorded closed-loop step tests with the ROM (Fig. 23-25, eq. (50), Table 3). The calibration
updates the ROM's modal frequencies and damping (or a stiffness / mass scale of the analytical
model) so that it matches measured FRFs (sec. 3.3-3.5).

Files, plots and the HTML report are written by :mod:`flexarm_ros.cli.analyze_cmd`
(``flexarm analyze``, ``flexarm calibrate``).

Public API
----------
split_experiments, extract_signals
    Cut a :class:`~flexarm_ros.io.BagData` into identification runs and closed-loop tests.
Experiments, IdentificationRun, ClosedLoopTest, BagSignals, SampleSeries, LoadPositionTrace,
ParameterTrace, AnalysisIssue
    Their records; every limitation is an :class:`AnalysisIssue` sentence.
load_models, Models
    The models and controller configuration compared against (``config/*.yaml``).
analyze_identification, IdentificationResult, ModeComparison, select_fit
    FRF with variance, parametric fit, model comparison of one run.
analyze_closed_loop, ClosedLoopResult
    ROM prediction of a step test and the prediction-error indices of eq. (50).
analyze_tuning, TuningResult, loop_curves
    H-infinity region and largest-ki gains for the recorded load positions.
discrete_response, resonances
    Sampled-data model response, lightly damped poles.
identification_summary, closed_loop_summary, tuning_summary
    The entries of ``analysis.json`` (stable schema).
calibrate, CalibrationResult, CalibratedParameter, rom_from_plant
    Weighted least-squares model update of the ROM against measured FRFs.
"""

from __future__ import annotations

from flexarm_ros.analysis.calibrate import (
    CalibratedParameter,
    CalibrationResult,
    calibrate,
    rom_from_plant,
)
from flexarm_ros.analysis.experiments import (
    AnalysisIssue,
    BagSignals,
    ClosedLoopTest,
    Experiments,
    IdentificationRun,
    LoadPositionTrace,
    ParameterTrace,
    SampleSeries,
    extract_signals,
    split_experiments,
)
from flexarm_ros.analysis.report import (
    ClosedLoopResult,
    IdentificationResult,
    ModeComparison,
    Models,
    TuningResult,
    analyze_closed_loop,
    analyze_identification,
    analyze_tuning,
    closed_loop_summary,
    discrete_response,
    identification_summary,
    load_models,
    loop_curves,
    resonances,
    select_fit,
    tuning_summary,
)

__all__ = [
    "AnalysisIssue",
    "BagSignals",
    "CalibratedParameter",
    "CalibrationResult",
    "ClosedLoopResult",
    "ClosedLoopTest",
    "Experiments",
    "IdentificationResult",
    "IdentificationRun",
    "LoadPositionTrace",
    "ModeComparison",
    "Models",
    "ParameterTrace",
    "SampleSeries",
    "TuningResult",
    "analyze_closed_loop",
    "analyze_identification",
    "analyze_tuning",
    "calibrate",
    "closed_loop_summary",
    "discrete_response",
    "extract_signals",
    "identification_summary",
    "load_models",
    "loop_curves",
    "resonances",
    "rom_from_plant",
    "select_fit",
    "split_experiments",
    "tuning_summary",
]
