"""Data-driven identification (sec. 2.4 of the paper): excitation, FRF, parametric fit.

No ROS imports; the identification nodes are thin adapters around these names.

Public API
----------
MultisineDesign, design_multisine
    Periodic multisine excitation, eq. (20): lines, amplitudes, phases, crest factor, JSON.
select_lines, schroeder_phases, minimise_crest_factor, crest_factor, multisine_period
    The building blocks of a design.
FrfEstimate, estimate_frf, StreamingFrf
    Non-parametric FRF from periodic data, eqs. (21)-(28), batch and streaming (closed loop with
    the excitation as reference).
FrfData, FrfFlag
    The FRF file's record and the per-line quality flags (from :mod:`flexarm_ros.io`).
RationalFit, ModalParameters, DiscreteStateSpace, fit_rational, fit_frf
    Rational s- or z-domain model fitted by SK iterations in a pole-residue basis and
    Levenberg-Marquardt, eqs. (29)-(32); state space and modal parameters with uncertainty.
OrderScanEntry, scan_orders
    Residual statistics over model orders.
"""

from __future__ import annotations

from flexarm_ros.ident.fit import (
    DiscreteStateSpace,
    ModalParameters,
    OrderScanEntry,
    RationalFit,
    fit_frf,
    fit_rational,
    scan_orders,
)
from flexarm_ros.ident.frf import FrfEstimate, StreamingFrf, estimate_frf
from flexarm_ros.ident.multisine import (
    MultisineDesign,
    crest_factor,
    design_multisine,
    minimise_crest_factor,
    multisine_period,
    schroeder_phases,
    select_lines,
)
from flexarm_ros.io.frf_file import FrfData, FrfFlag

__all__ = [
    "DiscreteStateSpace",
    "FrfData",
    "FrfEstimate",
    "FrfFlag",
    "ModalParameters",
    "MultisineDesign",
    "OrderScanEntry",
    "RationalFit",
    "StreamingFrf",
    "crest_factor",
    "design_multisine",
    "estimate_frf",
    "fit_frf",
    "fit_rational",
    "minimise_crest_factor",
    "multisine_period",
    "scan_orders",
    "schroeder_phases",
    "select_lines",
]
