r"""PI tuning of the velocity loop by the H-infinity region (sec. 3.7 of [1]): plants to gains.

Glue between the plant sources of the workflow and the region core
(:mod:`flexarm_ros.control.hinf_region`, :mod:`flexarm_ros.control.verification`):

* plant sources: state-space plant files, the analytical ROM family of a ``plant_sim`` parameter
  file at its grid positions (eq. 46), FRF files (:mod:`flexarm_ros.io.frf_file`) with their
  variances (confidence discs for the robust design);
* the fixed controller part ``F`` (eq. 47): from a :class:`ControllerDesign` (the notch and
  low-pass of the controller node) or any SISO state-space plant;
* :func:`tune`: region, optimum (eq. 35), independent verification, and the admissible region
  for plotting (Fig. 20), returned as a JSON-serialisable :class:`TuningResult`.

Discrete design (``discrete=True``). The controller runs at ``T = design.dt`` as
``C(z) = (kp + ki I(z)) F(z)`` with the Tustin integrator ``I(z) = T/2 (z + 1)/(z - 1)`` and the
pre-warped Tustin filters of :class:`ControllerDesign`; the plant is seen through a zero-order
hold, ``P(z) = Cd (zI - Ad)^-1 Bd`` (:class:`flexarm_ros.sim.DiscretePlant`, with the lock-step
``Dd z^-1`` timing of :func:`flexarm_ros.control.sensitivity_functions`). The region core takes
state-space plants in continuous time, or sampled FRFs; it takes no callable plant. Rather than
sampling ``P(e^{j omega T})`` on a fixed grid (and losing the core's peak refinement and its
Hamiltonian verification), the whole discrete loop is mapped *exactly* to the w-plane of the
bilinear transform

.. math::

    z = \frac{1 + w T/2}{1 - w T/2}, \qquad
    w = j\nu \;\Leftrightarrow\; z = e^{j\omega T}, \quad
    \nu = \frac{2}{T}\tan\frac{\omega T}{2},

under which the Tustin integrator is exactly ``1/w`` (so the gains ``kp, ki`` keep their
meaning and the region core's continuous PI applies unchanged), ``P(z)`` and ``F(z)`` become
rational state-space models ``P_w(w)``, ``F_w(w)`` (:func:`w_plane_state_space`) with
``P_w(j nu) = P(e^{j omega T})`` and ``F_w(j nu) = F(e^{j omega T})``, the unit disc maps onto the
left half plane (closed-loop stability is preserved) and ``sup_nu = sup_omega`` (every H-infinity
norm is preserved). Sampled FRF data move by the frequency map alone. All frequencies of a
:class:`TuningResult` are physical ``omega`` [rad/s]. For model plants, the discrete loop is
then checked once more without the w-plane (:class:`DiscreteCheck`): closed-loop poles of the
ZOH loop (:func:`flexarm_ros.control.closed_loop_poles`) and a refined sweep of
:func:`flexarm_ros.control.sensitivity_functions`.

Safety: :attr:`TuningResult.applicable` is true only if the region is non-empty, the optimum
verifies (every norm ``<= gamma (1 + 1e-6)``, every loop stable) and the discrete check passes.

References
----------
.. [1] M. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design - Flexible Manipulator Case Study", Appl. Sci. 11 (2021) 3689,
   eqs. (33)-(38), (46)-(49), Figs. 20-21.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.control.closed_loop import (
    MARGINAL_TOLERANCE,
    closed_loop_poles,
    sensitivity_functions,
)
from flexarm_ros.control.hinf_region import (
    ActiveConstraint,
    Constraint,
    Criterion,
    FrfPlant,
    InfeasibilityReport,
    Optimum,
    RegionProblem,
    RegionResult,
    compute_region,
    find_optimum,
)
from flexarm_ros.control.velocity_controller import ControllerDesign
from flexarm_ros.control.verification import VerificationReport, verify_optimum
from flexarm_ros.errors import ConfigError, ControlError, FlexarmError
from flexarm_ros.io.frf_file import FrfData, load_frf
from flexarm_ros.model.arm import load_arm_parameters, read_ros_parameters
from flexarm_ros.model.family import build_family
from flexarm_ros.model.plant import Plant, load_plant
from flexarm_ros.model.rom import ActuatorModel
from flexarm_ros.sim.discrete import DiscretePlant

__all__ = [
    "CONTROLLER_PARAMETERS",
    "CRITERIA",
    "DEFAULT_CONSTRAINTS",
    "MIN_USEFUL_CROSSOVER",
    "VERIFY_RTOL",
    "DiscreteCheck",
    "NEAR_BINDING",
    "LoopCurve",
    "PeakCoverage",
    "TuningResult",
    "check_discrete_loop",
    "controller_design_from_parameters",
    "family_plants",
    "fit_frf_plants",
    "fixed_part",
    "frf_plant",
    "load_frf_plants",
    "load_model_plants",
    "loop_curves",
    "parse_constraint",
    "peak_coverage",
    "physical_frequency",
    "plant_label",
    "tune",
    "velocity_channel",
    "velocity_path",
    "w_frequency",
    "w_plane_state_space",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

#: Selection rules of :func:`flexarm_ros.control.find_optimum`.
CRITERIA: tuple[str, ...] = ("max_ki", "max_ki_gain_margin", "center")
#: The paper's robustness requirement, ``Ms = ||S||_inf < 1.4`` (eq. 48).
DEFAULT_CONSTRAINTS: tuple[str, ...] = ("S:1.4",)
#: Relative tolerance of the verification: a norm passes if ``<= gamma (1 + VERIFY_RTOL)``.
VERIFY_RTOL = 1e-6
#: Gain crossover [rad/s] below which applicable gains carry a warning: a velocity step then
#: settles in more than ~4 / 0.5 = 8 s (the demo's whole closed-loop test); constraints such as
#: ``S:1.01`` or a large gain-margin floor are met only by such vanishing gains. The demo's
#: design (``S:1.4``) crosses over at about 2 rad/s.
MIN_USEFUL_CROSSOVER = 0.5
#: Controller-node parameter -> :class:`ControllerDesign` field (filter frequency 0 = filter off).
#: The names of the ``velocity_controller`` node (``config/velocity_controller.yaml``).
CONTROLLER_PARAMETERS: Mapping[str, str] = {
    "gains.p": "kp",
    "gains.i": "ki",
    "gains.u_clamp_max": "u_clamp_max",
    "gains.u_clamp_min": "u_clamp_min",
    "gains.antiwindup_strategy": "antiwindup_strategy",
    "gains.tracking_time_constant": "tracking_time_constant",
    "notch.frequency": "notch_frequency",
    "notch.zero_damping": "notch_zero_damping",
    "notch.pole_damping": "notch_pole_damping",
    "lowpass.frequency": "lowpass_frequency",
}
_OPTIONAL_FREQUENCIES = ("notch_frequency", "lowpass_frequency")
_KINDS = ("S", "T", "PS", "CS")
OUTPUT_NAME = "motor_velocity"
INPUT_NAME = "torque"


def _json_float(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


# --------------------------------------------------------------------------------------------
# Inputs: constraints, controller parameters, plants
# --------------------------------------------------------------------------------------------


def parse_constraint(text: str) -> Constraint:
    """Parse ``'KIND:GAMMA'`` (e.g. ``'S:1.4'``, eq. 48) into an unweighted :class:`Constraint`.

    Parameters
    ----------
    text : str
        ``KIND`` one of ``S``, ``T``, ``PS``, ``CS`` (case-insensitive), ``GAMMA`` a positive
        number: the constraint ``||S_KIND||_inf < GAMMA`` (eq. 34 with ``W = 1``).

    Raises
    ------
    ControlError
        If the text does not have that form.
    """
    if not isinstance(text, str) or text.count(":") != 1:
        msg = f"A constraint must look like 'S:1.4' (KIND:GAMMA), found {text!r}."
        raise ControlError(msg)
    kind, _, value = (part.strip() for part in text.partition(":"))
    kind = kind.upper()
    if kind not in _KINDS:
        msg = f"Constraint kind must be one of {_KINDS!r}, found {kind!r} in {text!r}."
        raise ControlError(msg)
    try:
        gamma = float(value)
    except ValueError as err:
        msg = f"Constraint bound must be a number, found {value!r} in {text!r}."
        raise ControlError(msg) from err
    return Constraint(kind, gamma)  # type: ignore[arg-type]


def _flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def controller_design_from_parameters(params: Mapping[str, Any]) -> ControllerDesign:
    """Build the :class:`ControllerDesign` of ``velocity_controller`` parameters.

    Parameters
    ----------
    params : mapping
        The node's ``ros__parameters`` (e.g. ``read_ros_parameters(path,
        'velocity_controller')``) or flat ``{'gains.p': ..., 'sample_rate': ...}`` values:
        ``sample_rate`` [Hz] and every key of :data:`CONTROLLER_PARAMETERS`; missing keys
        take the :class:`ControllerDesign` defaults (``sample_rate`` 5000 Hz); a filter
        frequency of exactly 0 disables that filter.

    Raises
    ------
    ConfigError
        If a value is invalid (the message of the design's validation).
    """
    flat = _flatten(params)
    fields: dict[str, Any] = {}
    for name, attr in CONTROLLER_PARAMETERS.items():
        if name not in flat:
            continue
        value = flat[name]
        if isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if attr in _OPTIONAL_FREQUENCIES and value == 0.0:
            value = None
        fields[attr] = value
    fields.setdefault("kp", 0.0)
    fields.setdefault("ki", 0.0)
    rate = flat.get("sample_rate", 1.0 / ControllerDesign(kp=0.0, ki=0.0).dt)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not rate > 0:
        msg = f"Controller parameter sample_rate must be a positive rate in Hz, got {rate!r}."
        raise ConfigError(msg)
    try:
        return ControllerDesign(dt=1.0 / float(rate), **fields)
    except ControlError as err:
        msg = f"Invalid controller parameters: {err}"
        raise ConfigError(msg) from err


def plant_label(plant: Plant | FrfPlant, index: int = 0) -> str:
    """Label of a plant: ``metadata['name']``, else its load position (``'190 mm'``)."""
    if isinstance(plant, FrfPlant):
        return plant.name or f"plant{index}"
    meta = plant.metadata
    if meta.get("name"):
        return str(meta["name"])
    position = meta.get("load_position")
    if isinstance(position, int | float) and math.isfinite(position):
        return f"{1000.0 * float(position):g} mm"
    return f"plant{index}"


def velocity_path(
    plant: Plant, *, output_name: str = OUTPUT_NAME, input_name: str = INPUT_NAME
) -> Plant:
    """Return the SISO path ``input_name -> output_name`` without states that nothing reads.

    A state whose column is zero in both A and C (the rigid-body angle seen from the velocity)
    is unobservable and decoupled; dropping it leaves the transfer function unchanged exactly.

    Raises
    ------
    ControlError
        If the plant lacks one of the signals.
    """
    try:
        siso = plant.select(outputs=[output_name], inputs=[input_name])
    except FlexarmError as err:
        msg = f"The plant has no {input_name!r} -> {output_name!r} channel: {err}"
        raise ControlError(msg) from err
    keep = [j for j in range(siso.n_states) if np.any(siso.A[:, j]) or np.any(siso.C[:, j])]
    return Plant(
        siso.A[np.ix_(keep, keep)],
        siso.B[keep],
        siso.C[:, keep],
        siso.D,
        input_names=siso.input_names,
        output_names=siso.output_names,
        state_names=tuple(siso.state_names[j] for j in keep),
        input_units=siso.input_units,
        output_units=siso.output_units,
        metadata=dict(siso.metadata),
    )


def family_plants(
    plant_sim_config: str | Path,
    *,
    arm_file: str | Path | None = None,
    node_name: str = "plant_sim",
) -> tuple[Plant, ...]:
    """Build the ROM family of a ``plant_sim`` parameter file at its grid positions (eq. 46).

    Parameters
    ----------
    plant_sim_config : str or Path
        ``config/plant_sim.yaml`` or a file like it: its ``model`` block (``positions`` [m],
        ``n_modes``, ``damping``, ``cutoff`` [rad/s], ``actuator_bandwidth`` [rad/s],
        ``actuator_damping``, ``arm_file``) is used as ``plant_sim`` uses it.
    arm_file : str or Path, optional
        Arm parameter file; default ``model.arm_file``, or ``arm.yaml`` next to
        ``plant_sim_config`` when that is empty (the layout of ``config/`` and of the installed
        share directory).
    node_name : str
        Node block of the file.

    Returns
    -------
    tuple of Plant
        One ROM per grid position, ``metadata['load_position']`` [m] set (labels ``'180 mm'``).

    Raises
    ------
    ConfigError
        If the model block lacks an entry or holds a bad value.
    """
    path = Path(plant_sim_config)
    model = read_ros_parameters(path, node_name).get("model") or {}
    if not isinstance(model, Mapping):
        msg = f"The 'model' entry of {str(path)!r} must be a mapping, found {model!r}."
        raise ConfigError(msg)
    if arm_file is None:
        arm_file = str(model.get("arm_file") or "") or path.with_name("arm.yaml")
    try:
        family = build_family(
            load_arm_parameters(arm_file),
            tuple(float(p) for p in model["positions"]),
            n_modes=int(model["n_modes"]),
            cutoff=float(model["cutoff"]),
            damping=float(model["damping"]),
            actuator=ActuatorModel(
                bandwidth=float(model["actuator_bandwidth"]),
                damping=float(model["actuator_damping"]),
            ),
        )
    except KeyError as err:
        msg = f"The model block of {str(path)!r} lacks the entry {err.args[0]!r}."
        raise ConfigError(msg) from err
    except (TypeError, ValueError) as err:
        msg = f"The model block of {str(path)!r} holds a bad value: {err}"
        raise ConfigError(msg) from err
    return tuple(rom.plant for rom in family.members())


def _channel_index(
    names: tuple[str, ...], chosen: str | int | None, default: str, kind: str
) -> tuple[int | None, str]:
    """Index of the ``kind`` (``input``/``output``) ``chosen`` (name or index) or ``default``.

    Returns ``(index, '')``, or ``(None, problem)`` when the plant does not say which one it is;
    raises :class:`ControlError` when ``chosen`` does not exist.
    """
    count = len(names)
    prefix = {"input": "u", "output": "y"}[kind]  # Plant's default names: the file has none
    unnamed = names == tuple(f"{prefix}{i}" for i in range(count))
    if chosen is None:
        if default in names:
            return names.index(default), ""
        if unnamed and count == 1:  # another tool's SISO export: the velocity channel
            return 0, ""
        if unnamed:
            return None, f"its {count} {kind}s have no names"
        return None, f"it has no {kind} {default!r} (its {kind}s are {names!r})"
    text = str(chosen).strip()
    if text.isdigit():
        if int(text) >= count:
            msg = f"has {count} {kind}(s): {kind} index {int(text)} is out of range 0..{count - 1}"
            raise ControlError(msg)
        return int(text), ""
    if text not in names:
        msg = f"has no {kind} {text!r} (its {kind}s are {names!r})"
        raise ControlError(msg)
    return names.index(text), ""


def velocity_channel(
    plant: Plant,
    *,
    input_signal: str | int | None = None,
    output_signal: str | int | None = None,
    source: str = "The plant",
) -> Plant:
    """The SISO channel of ``plant`` that the velocity loop is tuned on, named torque -> velocity.

    Parameters
    ----------
    plant : Plant
        A plant, e.g. of a plant file (only A, B, C, D are required there).
    input_signal, output_signal : str or int, optional
        The channel's input and output by name or index. By default the input ``torque`` and
        the output ``motor_velocity``; a side without names (the defaults ``u0``/``y0``…) with a
        single signal is that signal (a SISO plant exported by another tool).
    source : str
        Subject of the error messages (``"The plant file 'p.npz'"``).

    Returns
    -------
    Plant
        The SISO plant with the input named ``torque`` and the output ``motor_velocity``;
        ``metadata['channel']`` holds the original names ``{"input": ..., "output": ...}``.

    Raises
    ------
    ControlError
        If a chosen signal does not exist, or the plant does not say which channel it is (the
        message names the arrays to add and the options that choose).
    """
    try:
        col, in_problem = _channel_index(plant.input_names, input_signal, INPUT_NAME, "input")
        row, out_problem = _channel_index(plant.output_names, output_signal, OUTPUT_NAME,
                                          "output")
    except ControlError as err:
        msg = f"{source} {err}."
        raise ControlError(msg) from err
    if col is None or row is None:
        problems = "; ".join(p for p in (in_problem, out_problem) if p)
        add = " and ".join(
            f"{array} (with {name!r})" for array, name, index in (
                ("input_names", INPUT_NAME, col), ("output_names", OUTPUT_NAME, row))
            if index is None)
        msg = (f"{source} does not say which channel is {INPUT_NAME!r} -> {OUTPUT_NAME!r}: "
               f"{problems}; add the string array(s) {add} to the file, or choose the channel "
               "by name or index (flexarm tune --input/--output).")
        raise ControlError(msg)
    siso = plant.select(outputs=[plant.output_names[row]], inputs=[plant.input_names[col]])
    metadata = dict(siso.metadata)
    metadata["channel"] = {"input": plant.input_names[col], "output": plant.output_names[row]}
    return Plant(siso.A, siso.B, siso.C, siso.D, input_names=(INPUT_NAME,),
                 output_names=(OUTPUT_NAME,), state_names=siso.state_names,
                 input_units=siso.input_units, output_units=siso.output_units,
                 metadata=metadata)


def load_model_plants(
    paths: Sequence[str | Path],
    *,
    input_signal: str | int | None = None,
    output_signal: str | int | None = None,
) -> tuple[Plant, ...]:
    """Load NPZ plant files (:func:`flexarm_ros.model.load_plant`); label: position or stem.

    Each plant is reduced to its :func:`velocity_channel` (``input_signal``/``output_signal``
    choose it by name or index; by default ``torque -> motor_velocity``, or the only channel of
    a plant without names).
    """
    plants = []
    for p in paths:
        plant = velocity_channel(load_plant(p), input_signal=input_signal,
                                 output_signal=output_signal,
                                 source=f"The plant file {str(p)!r}")
        if not plant.metadata.get("name") and not isinstance(
            plant.metadata.get("load_position"), int | float
        ):
            plant.metadata["name"] = Path(p).stem
        plants.append(plant)
    return tuple(plants)


def frf_plant(
    data: FrfData,
    *,
    name: str | None = None,
    output_name: str = OUTPUT_NAME,
    integrators: int = 1,
    confidence: float = 0.95,
    low_frequency_decades: float = 3.0,
) -> FrfPlant:
    """Make an :class:`FrfPlant` (physical frequencies) of one output of an FRF file.

    Parameters
    ----------
    data : FrfData
        Measured FRF (input ``torque``).
    name : str, optional
        Label; default ``'<load position> mm FRF'`` or ``'FRF'``.
    output_name : str
        Output used (``motor_velocity`` for the velocity loop).
    integrators : int
        Poles of the plant at ``s = 0`` (1: the rigid-body mode of a velocity plant), for the
        Nyquist stability test.
    confidence : float
        Level of the confidence discs ``|P - P_hat| <= r`` from the variances (robust mode).
    low_frequency_decades : float
        With ``integrators > 0``: the data are extended this many decades below the first
        line by the integrator asymptote ``P(w1) (w1/w)^integrators`` (0 = no extension).

    Returns
    -------
    FrfPlant
        Lines flagged ``NO_EXCITATION`` (or non-finite) dropped; ``sample_time = 1 /
        data.sample_rate`` (the data are the sampled loop's response at ``e^{j omega T}``);
        ``measured_omega`` = the measured lines (for :class:`PeakCoverage`).
    """
    row = data.output_index(output_name)
    keep = data.valid[row]
    if int(np.sum(keep)) < 3:
        msg = f"The FRF of {output_name!r} has fewer than 3 usable lines."
        raise ControlError(msg)
    if name is None:
        name = "FRF" if data.load_position is None else f"{1000.0 * data.load_position:g} mm FRF"
    omega = data.omega[keep]
    measured = omega
    values = data.frf[row, keep]
    variance = data.variance[row, keep]
    if integrators > 0 and low_frequency_decades > 0.0:
        # Below the first line the rigid-body integrators dominate: P(w) = P(w1) (w1 / w)^n.
        # The FRF-data Nyquist test needs the data to start where the loop's integrators
        # dominate, and the low-frequency |S| peak of a PI loop lies below a 2 Hz line grid.
        w1 = omega[0]
        ext = np.logspace(np.log10(w1) - low_frequency_decades, np.log10(w1), 61)[:-1]
        omega = np.concatenate([ext, omega])
        values = np.concatenate([values[0] * (w1 / ext) ** integrators, values])
        variance = np.concatenate([variance[0] * (w1 / ext) ** (2 * integrators), variance])
    return FrfPlant.from_variance(
        omega,
        values,
        variance,
        confidence=confidence,
        integrators=integrators,
        sample_time=1.0 / data.sample_rate,
        name=name,
        measured_omega=measured,
    )


def load_frf_plants(
    paths: Sequence[str | Path],
    *,
    output_name: str = OUTPUT_NAME,
    integrators: int = 1,
    confidence: float = 0.95,
) -> tuple[FrfPlant, ...]:
    """:func:`frf_plant` of every FRF file (:func:`flexarm_ros.io.load_frf`)."""
    out = []
    for p in paths:
        data = load_frf(p)
        name = None if data.load_position is not None else f"{Path(p).stem} FRF"
        out.append(
            frf_plant(data, name=name, output_name=output_name, integrators=integrators,
                      confidence=confidence)
        )
    return tuple(out)


def fit_frf_plants(
    paths: Sequence[str | Path],
    *,
    order: int,
    output_name: str = OUTPUT_NAME,
    integrators: int = 1,
    domain: str = "z",
) -> tuple[Plant, ...]:
    """Parametric models of measured FRFs (eq. 29-32) for the tuner: one plant per FRF file.

    Each file's ``output_name`` row is fitted by :func:`flexarm_ros.ident.fit_frf` in the z
    domain (the FRF is measured on the sampled system) with ``integrators`` known rigid-body
    poles imposed; the continuous plant (exact inverse ZOH) is returned, labelled with the FRF's
    load position. This is the paper's data-driven route (sec. 2.4, scenario 1) and what to use
    when the FRF grid cannot resolve the low-frequency asymptote that the FRF-data Nyquist test
    needs (the first line must lie where the loop's integrators dominate).

    Raises
    ------
    IdentificationError
        If a fit fails (named with the file).
    """
    from flexarm_ros.errors import IdentificationError
    from flexarm_ros.ident import fit_frf

    out = []
    for path in paths:
        data = load_frf(path)
        plant = None
        used = order
        # A z-domain fit can place a real pole on the negative axis (aliased dynamics), which
        # has no continuous equivalent; then the next orders are tried (at most 4 more).
        for used in range(order, order + 5):
            try:
                fit = fit_frf(data, order=used, outputs=[output_name], domain=domain,
                              integrators=integrators)
            except IdentificationError as err:
                msg = f"Fitting the FRF file {str(path)!r} (order {used}) failed: {err}"
                raise IdentificationError(msg) from err
            plant = fit.plant
            if plant is not None:
                break
        if plant is None:
            msg = (
                f"No fit of the FRF file {str(path)!r} of order {order}..{order + 4} has a "
                "continuous-time equivalent (a real discrete pole on the negative axis)."
            )
            raise IdentificationError(msg)
        meta = dict(plant.metadata)
        meta.update({"source": "fit", "frf_file": str(path), "fit_order": int(used)})
        if data.load_position is not None:
            meta["load_position"] = float(data.load_position)
        else:
            meta["name"] = f"{Path(path).stem} fit"
        names = plant.output_names if len(plant.output_names) == plant.n_outputs else ()
        out.append(
            Plant(plant.A, plant.B, plant.C, plant.D, input_names=("torque",),
                  output_names=(output_name,) if plant.n_outputs == 1 else names,
                  metadata=meta)
        )
    return tuple(out)


# --------------------------------------------------------------------------------------------
# Fixed part and the w-plane
# --------------------------------------------------------------------------------------------


def _biquad_state_space(b: FloatArray, a: FloatArray) -> tuple[FloatArray, ...]:
    """DF-II transposed state space of one biquad in z^-1 (``a[0] = 1``)."""
    am = np.array([[-a[1], 1.0], [-a[2], 0.0]])
    bm = np.array([[b[1] - a[1] * b[0]], [b[2] - a[2] * b[0]]])
    return am, bm, np.array([[1.0, 0.0]]), np.array([[b[0]]])


def _series(
    first: tuple[FloatArray, ...], second: tuple[FloatArray, ...]
) -> tuple[FloatArray, ...]:
    a1, b1, c1, d1 = first
    a2, b2, c2, d2 = second
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = a1
    a[n1:, :n1] = b2 @ c1
    a[n1:, n1:] = a2
    return a, np.vstack([b1, b2 @ d1]), np.hstack([d2 @ c1, c2]), d2 @ d1


def _continuous_section(num: list[float], den: list[float]) -> tuple[FloatArray, ...]:
    """Return the controllable canonical form of ``(n0 s^2 + n1 s + n2) / (s^2 + d1 s + d2)``."""
    n0, n1, n2 = num
    _, d1, d2 = den
    a = np.array([[0.0, 1.0], [-d2, -d1]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[n2 - n0 * d2, n1 - n0 * d1]])
    return a, b, c, np.array([[n0]])


def fixed_part(design: ControllerDesign, *, discrete: bool) -> tuple[FloatArray, ...] | None:
    """State space ``(A, B, C, D)`` of the fixed part ``F = N L`` of eq. (47), or None if F = 1.

    Parameters
    ----------
    design : ControllerDesign
        Notch and low-pass (the gains are ignored).
    discrete : bool
        The discrete filters ``F(z)`` of the implementation (two DF-II-transposed biquads in
        ``z``, the realisation of :class:`VelocityController`), or the continuous ``F(s)``.

    Returns
    -------
    tuple of ndarray or None
        Matrices (n, n), (n, 1), (1, n), (1, 1), n = 2 per enabled filter.
    """
    sections = []
    if design.notch_frequency is not None:
        if discrete:
            sections.append(_biquad_state_space(*design.notch_coefficients()))
        else:
            wn = design.notch_frequency
            sections.append(_continuous_section(
                [1.0, 2.0 * design.notch_zero_damping * wn, wn * wn],
                [1.0, 2.0 * design.notch_pole_damping * wn, wn * wn],
            ))
    if design.lowpass_frequency is not None:
        if discrete:
            sections.append(_biquad_state_space(*design.lowpass_coefficients()))
        else:
            wf = design.lowpass_frequency
            sections.append(_continuous_section(
                [0.0, 0.0, wf * wf], [1.0, 2.0 * design.lowpass_damping * wf, wf * wf]
            ))
    if not sections:
        return None
    out = sections[0]
    for sec in sections[1:]:
        out = _series(out, sec)
    return out


def w_frequency(omega: ArrayLike, sample_time: float) -> FloatArray:
    """w-plane frequency ``nu = (2/T) tan(omega T / 2)`` [rad/s] of physical ``omega`` < pi/T."""
    w = np.asarray(omega, dtype=float)
    return (2.0 / sample_time) * np.tan(0.5 * w * sample_time)


def physical_frequency(nu: ArrayLike, sample_time: float) -> FloatArray:
    """Physical ``omega = (2/T) arctan(nu T / 2)`` [rad/s] of a w-plane frequency (inverse)."""
    v = np.asarray(nu, dtype=float)
    return (2.0 / sample_time) * np.arctan(0.5 * v * sample_time)


def w_plane_state_space(
    ad: ArrayLike, bd: ArrayLike, cd: ArrayLike, dd: ArrayLike, sample_time: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    r"""Map a discrete system to the w-plane by the bilinear ``z = (1 + wT/2) / (1 - wT/2)``.

    Parameters
    ----------
    ad, bd, cd, dd : array_like
        Discrete state space (n, n), (n, m), (p, n), (p, m); ``Ad`` must not have an
        eigenvalue at ``z = -1``.
    sample_time : float
        T [s].

    Returns
    -------
    tuple of ndarray
        ``(Aw, Bw, Cw, Dw)`` with ``Cw (wI - Aw)^-1 Bw + Dw = Cd (zI - Ad)^-1 Bd + Dd``.

    Notes
    -----
    With ``a = T/2`` and ``M = I + Ad``: ``zI - Ad = ((I - Ad) + a w M) / (1 - a w)``, hence

    .. math::

        A_w = \tfrac{2}{T} M^{-1}(A_d - I), \quad B_w = (a M)^{-1} B_d, \quad
        C_w = C_d (I - a A_w), \quad D_w = D_d - a C_d B_w.

    Eigenvalues map as ``w = (2/T)(z - 1)/(z + 1)``: ``|z| < 1`` iff ``Re w < 0``, ``z = 1``
    (an integrator) to ``w = 0``.
    """
    ad = np.asarray(ad, dtype=float)
    bd = np.asarray(bd, dtype=float)
    cd = np.asarray(cd, dtype=float)
    dd = np.asarray(dd, dtype=float)
    n = ad.shape[0]
    half = 0.5 * float(sample_time)
    if n == 0:
        return ad.copy(), bd.copy(), cd.copy(), dd.copy()
    eye = np.eye(n)
    m = eye + ad
    if np.linalg.cond(m) > 1e12:
        msg = "The discrete system has a pole at z = -1 (the Nyquist frequency); no w-plane model."
        raise ControlError(msg)
    aw = np.linalg.solve(m, ad - eye) / half
    bw = np.linalg.solve(m, bd) / half
    cw = cd - half * cd @ aw
    dw = dd - half * cd @ bw
    return aw, bw, cw, dw


def _discrete_lockstep(plant: Plant, dt: float) -> tuple[DiscretePlant, tuple[FloatArray, ...]]:
    """ZOH model of a SISO plant with the lock-step output ``y[k] = Cd x[k] + Dd tau[k-1]``."""
    dp = DiscretePlant(plant, dt)
    ad, bd, cd, dd = dp.Ad, dp.Bd, dp.Cd, dp.Dd
    if np.any(dd != 0.0):  # the feedthrough acts one sample late: a delay state tau[k-1]
        n = ad.shape[0]
        a = np.zeros((n + 1, n + 1))
        a[:n, :n] = ad
        b = np.vstack([bd, [[1.0]]])
        c = np.hstack([cd, dd])
        return dp, (a, b, c, np.zeros_like(dd))
    return dp, (ad, bd, cd, dd)


# --------------------------------------------------------------------------------------------
# Result objects
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DiscreteCheck:
    """The discrete loop of one model plant checked without the w-plane (discrete designs).

    Attributes
    ----------
    plant : str
        Label.
    max_pole_radius : float
        Largest ``|z|`` of the closed-loop poles of the ZOH loop (decoupled states removed).
    stable : bool
        ``max_pole_radius < 1 - 1e-12``.
    norms : tuple of (str, float, float)
        ``(constraint, norm, omega [rad/s])``: refined sweep of ``|W S_*(e^{j omega T})|``.
    passed : bool
        Stable and every norm ``<= gamma (1 + VERIFY_RTOL)``.
    """

    plant: str
    max_pole_radius: float
    stable: bool
    norms: tuple[tuple[str, float, float], ...]
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "plant": self.plant,
            "max_pole_radius": self.max_pole_radius,
            "stable": self.stable,
            "norms": [
                {"constraint": c, "norm": _json_float(v), "frequency": _json_float(w)}
                for c, v, w in self.norms
            ],
            "passed": self.passed,
        }


@dataclass(frozen=True)
class LoopCurve:
    """Open loop and sensitivity of one plant at the chosen gains (Fig. 21), for plotting.

    Attributes
    ----------
    name : str
        Plant label.
    omega : ndarray
        Physical frequencies [rad/s], shape (k,).
    loop : ndarray
        ``L = C P`` (complex), shape (k,).
    sensitivity : ndarray
        ``S = 1 / (1 + L)`` (complex), shape (k,).
    frf : bool
        True for measured data (lines), False for a model (dense curve).
    """

    name: str
    omega: FloatArray
    loop: ComplexArray
    sensitivity: ComplexArray
    frf: bool


#: A peak of ``|W S_*| / gamma`` at the chosen gains is near-binding from ``1 - NEAR_BINDING`` on.
NEAR_BINDING = 0.01
#: Rises of ``|W S_*| / gamma`` smaller than this fraction of the peak are taken as noise when
#: the flanks of a peak are followed down to their minima.
_FLANK_TOLERANCE = 1e-3


@dataclass(frozen=True)
class PeakCoverage:
    """Whether a binding or near-binding peak of the chosen design is backed by measured lines.

    Attributes
    ----------
    plant, constraint : str
        Labels.
    frequency : float
        Frequency [rad/s] of the peak (a local maximum of ``|W S_*| / gamma`` on the plant's
        FRF grid, physical).
    ratio : float
        ``|W S_*| / gamma`` at the peak (``>= 1 - NEAR_BINDING``).
    band : tuple of float
        First and last measured line [rad/s].
    in_band : bool
        ``band[0] <= frequency <= band[1]``: False means the value comes from extrapolated data
        (e.g. the integrator asymptote below the first line).
    width : float
        Half-power width [rad/s] of the peak: the interval around it where the bump above
        its floor (the higher of the two minima that bound it) stays above ``1/sqrt(2)`` of its
        height (for a resonance on a flat floor: its half-power bandwidth ``2 zeta omega``),
        at most ``frequency / M`` (``M`` the peak value; see :func:`peak_coverage`).
    line_spacing : float or None
        Distance [rad/s] between the measured lines on either side of the peak (the larger
        one when the peak is on a line); None outside the band.
    resolved : bool
        ``in_band`` and ``line_spacing <= width / 2`` (at least two lines within the width), so
        that the true maximum between the lines cannot lie far above the sampled one.
    """

    plant: str
    constraint: str
    frequency: float
    ratio: float
    band: tuple[float, float]
    in_band: bool
    width: float
    line_spacing: float | None
    resolved: bool

    @property
    def covered(self) -> bool:
        """The peak lies inside the measured band and is resolved by its lines."""
        return self.in_band and self.resolved

    def warning(self) -> str:
        """One sentence saying why the peak is not covered ('' when it is)."""
        where = (f"{self.plant}: the {self.constraint} peak (|W S|/gamma = {self.ratio:.4f}) at "
                 f"{self.frequency:.4g} rad/s")
        if not self.in_band:
            side = ("below the first measured line" if self.frequency < self.band[0]
                    else "above the last measured line")
            edge = self.band[0] if self.frequency < self.band[0] else self.band[1]
            return (f"{where} lies {side} ({edge:.4g} rad/s): the design there rests on "
                    "extrapolated data, not on a measurement.")
        if not self.resolved:
            return (f"{where} lies between lines {self.line_spacing:.4g} rad/s apart, more than "
                    f"half its width {self.width:.4g} rad/s: the true peak may exceed the "
                    "measured one; measure finer lines there.")
        return ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (frequencies in rad/s)."""
        return {
            "plant": self.plant,
            "constraint": self.constraint,
            "frequency": self.frequency,
            "ratio": self.ratio,
            "band": list(self.band),
            "in_band": self.in_band,
            "width": _json_float(self.width),
            "line_spacing": self.line_spacing,
            "resolved": self.resolved,
            "covered": self.covered,
        }


def _flank(r: FloatArray, i: int, step: int) -> int:
    """Index of the minimum that bounds the peak ``i`` on one side (``step`` -1 or +1)."""
    tol = _FLANK_TOLERANCE * r[i]
    j = best = i
    while 0 <= j + step < r.size and r[j + step] <= r[best] + tol:
        j += step
        if r[j] < r[best]:
            best = j
    return best


def _crossing(omega: FloatArray, r: FloatArray, i: int, end: int, level: float) -> float:
    """Frequency where ``r`` falls to ``level`` between the peak ``i`` and ``end`` (linear)."""
    step = 1 if end > i else -1
    j = i
    while j != end and r[j + step] >= level:
        j += step
    if j == end:
        return float(omega[end])
    a, b = r[j], r[j + step]
    t = (a - level) / (a - b) if a != b else 0.0
    return float(omega[j] + t * (omega[j + step] - omega[j]))


def peak_coverage(
    omega: ArrayLike,
    ratio: ArrayLike,
    measured_omega: ArrayLike,
    *,
    plant: str = "",
    constraint: str = "",
    near: float = NEAR_BINDING,
    gamma: float = 1.0,
) -> tuple[PeakCoverage, ...]:
    """Check the binding and near-binding peaks of one plant/constraint against its lines.

    Parameters
    ----------
    omega : array_like
        The plant's FRF grid [rad/s], shape (k,), increasing (measured lines and any
        extrapolated points).
    ratio : array_like
        ``|W S_*| / gamma`` at the chosen gains on ``omega``, shape (k,).
    measured_omega : array_like
        The measured lines [rad/s], shape (m,), increasing.
    plant, constraint : str
        Labels.
    near : float
        Peaks (local maxima) with ``ratio >= 1 - near`` are checked.
    gamma : float
        The constraint's bound: the peak value is ``M = ratio gamma``. The width is the
        smaller of the half-power width seen on ``omega`` and ``omega_peak / M``, the
        half-power width ``2 zeta omega`` of a closed-loop pole pair whose peak is
        ``M ~ 1 / (2 zeta)``: lines too coarse for the peak show it wider than it is (the
        optimum can sit on a line next to a gap, the true peak inside the gap).

    Returns
    -------
    tuple of PeakCoverage
        One per peak, in order of frequency.
    """
    w = np.asarray(omega, dtype=float).reshape(-1)
    r = np.asarray(ratio, dtype=float).reshape(-1)
    m = np.asarray(measured_omega, dtype=float).reshape(-1)
    if w.shape != r.shape or w.size < 3 or m.size == 0:
        msg = (f"peak_coverage needs omega and ratio of one shape (>= 3 points) and measured "
               f"lines, found {w.shape}, {r.shape}, {m.shape}.")
        raise ControlError(msg)
    left = np.concatenate([[-np.inf], r[:-1]])
    right = np.concatenate([r[1:], [-np.inf]])
    peaks = np.flatnonzero((r >= left) & (r > right) & (r >= 1.0 - near) & np.isfinite(r))
    out = []
    band = (float(m[0]), float(m[-1]))
    span = 1e-9 * band[1]
    for i in peaks:
        lo, hi = _flank(r, int(i), -1), _flank(r, int(i), +1)
        floor = max(r[lo], r[hi])
        level = floor + (r[i] - floor) / math.sqrt(2.0)  # half power of the bump
        width = _crossing(w, r, int(i), hi, level) - _crossing(w, r, int(i), lo, level)
        freq = float(w[i])
        if r[i] * gamma > 1.0:
            width = min(width, freq / (r[i] * gamma))  # from the damping: 2 zeta w ~ w / M
        in_band = band[0] - span <= freq <= band[1] + span
        spacing = None
        if in_band and m.size >= 2:
            k = int(np.searchsorted(m, freq))
            if k < m.size and abs(m[k] - freq) <= span:  # on a line
                gaps = [m[k] - m[k - 1]] if k > 0 else []
                gaps += [m[k + 1] - m[k]] if k + 1 < m.size else []
                spacing = float(max(gaps))
            else:
                spacing = float(m[min(k, m.size - 1)] - m[max(k - 1, 0)])
        resolved = bool(in_band and spacing is not None and spacing <= 0.5 * width)
        out.append(PeakCoverage(plant, constraint, freq, float(r[i]), band, bool(in_band),
                                float(width), spacing, resolved))
    return tuple(out)


def _coverage(
    problem: RegionProblem,
    measured: Sequence[FloatArray | None],
    kp: float,
    ki: float,
    dt: float | None,
) -> tuple[PeakCoverage, ...]:
    """:func:`peak_coverage` of every FRF plant and constraint at ``(kp, ki)`` (nominal data)."""
    out: list[PeakCoverage] = []
    for name, plant, lines in zip(problem.plant_names, problem.plants, measured, strict=True):
        if not isinstance(plant, FrfPlant) or lines is None:
            continue
        nu = plant.omega
        fixed = problem.fixed
        f = np.ones(nu.size, dtype=complex) if fixed is None else (
            fixed.frequency_response(nu)[0, 0] if isinstance(fixed, Plant)
            else np.asarray(fixed(nu), dtype=complex))
        cf = (kp + ki / (1j * nu)) * f
        sens = 1.0 / (1.0 + cf * plant.response)
        values = {"S": sens, "T": cf * plant.response * sens, "PS": plant.response * sens,
                  "CS": cf * sens}
        omega = physical_frequency(nu, dt) if dt is not None else nu
        for con in problem.constraints:
            ratio = np.abs(con.weight_response(nu) * values[con.kind]) / con.gamma
            out.extend(peak_coverage(omega, ratio, lines, plant=name, constraint=con.name,
                                     gamma=con.gamma))
    return tuple(out)


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`tune`: the gains, why they may (not) be applied, and the evidence.

    Attributes
    ----------
    kp, ki : float
        Chosen gains [N m s/rad], [N m/rad] (for an empty region: the best-gamma point).
    feasible : bool
        The region is non-empty.
    verified : bool
        The independent verification passed (every norm ``<= gamma (1 + VERIFY_RTOL)``, every
        loop stable).
    applicable : bool
        ``feasible`` and ``verified`` and every :class:`DiscreteCheck` passed: safe to send.
    reason : str
        Why the gains are not applicable ('' when they are).
    criterion : str
        Selection rule.
    gain_margin_floor : float or None
        Upward gain-margin floor.
    robust : bool
        FRF confidence discs used.
    discrete : bool
        Designed for the discrete loop (w-plane).
    sample_time : float or None
        T [s] of the discrete design.
    constraints : tuple of Constraint
        The constraints, as posed.
    plant_names : tuple of str
        Labels.
    plant_kinds : tuple of str
        ``'model'`` or ``'frf'`` per plant.
    load_positions : tuple of float or None
        Load position [m] per plant when known.
    optimum : Optimum
        The optimum (frequencies physical).
    verification : VerificationReport or None
        The verification (frequencies physical; None for an empty region).
    region : RegionResult or None
        Admissible region on a ``kp`` grid (Fig. 20), or None when not computed.
    discrete_checks : tuple of DiscreteCheck
        Discrete designs with model plants.
    fixed : dict
        Description of the fixed part.
    timings : dict
        Wall times [s] of the stages.
    problem : RegionProblem
        The problem solved (in the w-plane for discrete designs); not serialised.
    crossover_frequency : float
        Lowest gain crossover ``|L| = 1`` of the plants' loops at the gains [rad/s] (NaN for an
        empty region).
    warnings : tuple of str
        Sentences about applicable gains of little use, e.g. a crossover below
        :data:`MIN_USEFUL_CROSSOVER`.
    peak_coverage : tuple of PeakCoverage
        For every FRF plant and constraint: the binding and near-binding peaks at the chosen
        gains and whether measured lines back them (empty for an empty region).
    """

    kp: float
    ki: float
    feasible: bool
    verified: bool
    applicable: bool
    reason: str
    criterion: str
    gain_margin_floor: float | None
    robust: bool
    discrete: bool
    sample_time: float | None
    constraints: tuple[Constraint, ...]
    plant_names: tuple[str, ...]
    plant_kinds: tuple[str, ...]
    load_positions: tuple[float | None, ...]
    optimum: Optimum
    verification: VerificationReport | None
    region: RegionResult | None
    discrete_checks: tuple[DiscreteCheck, ...]
    fixed: dict[str, Any]
    timings: dict[str, float]
    problem: RegionProblem = field(repr=False, compare=False)
    crossover_frequency: float = math.nan
    warnings: tuple[str, ...] = ()
    peak_coverage: tuple[PeakCoverage, ...] = ()

    @property
    def coverage_warnings(self) -> tuple[str, ...]:
        """One sentence per binding/near-binding peak not backed by measured lines."""
        return tuple(p.warning() for p in self.peak_coverage if not p.covered)

    def region_envelope(self, plant: int | None = None) -> dict[str, list[float | None]]:
        """``{'kp', 'ki_low', 'ki_high'}`` of the region (None where empty) for JSON/plots."""
        if self.region is None:
            return {"kp": [], "ki_low": [], "ki_high": []}
        kp, low, high = self.region.envelope(plant)
        return {
            "kp": [_json_float(v) for v in kp],
            "ki_low": [_json_float(v) for v in low],
            "ki_high": [_json_float(v) for v in high],
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (NaN and inf as None); frequencies in rad/s."""
        ver = self.verification
        norms = []
        stability = []
        margins = []
        if ver is not None:
            norms = [
                {
                    "plant": n.plant,
                    "constraint": n.constraint,
                    "kind": n.kind,
                    "gamma": n.gamma,
                    "norm": _json_float(n.norm),
                    "ratio": _json_float(n.ratio),
                    "frequency": _json_float(n.frequency),
                    "satisfied": n.satisfied,
                    "method": n.method,
                }
                for n in ver.norms
            ]
            stability = [
                {"plant": s.plant, "stable": s.stable, "method": s.method,
                 "unstable_count": s.unstable_count}
                for s in ver.stability
            ]
            margins = [m.to_dict() for m in ver.margins]
        opt = self.optimum
        region: dict[str, Any] | None = None
        if self.region is not None:
            region = {
                **self.region_envelope(),
                "empty": self.region.is_empty,
                "plants": [
                    {"name": name, **{k: v for k, v in self.region_envelope(i).items()
                                      if k != "kp"}}
                    for i, name in enumerate(self.plant_names)
                ],
            }
        return {
            "kp": _json_float(self.kp),
            "ki": _json_float(self.ki),
            "feasible": self.feasible,
            "verified": self.verified,
            "applicable": self.applicable,
            "reason": self.reason,
            "criterion": self.criterion,
            "gain_margin_floor": self.gain_margin_floor,
            "robust": self.robust,
            "discrete": self.discrete,
            "sample_time": self.sample_time,
            "constraints": [{"kind": c.kind, "gamma": c.gamma, "name": c.name}
                            for c in self.constraints],
            "plants": [
                {"name": n, "kind": k, "load_position": _json_float(p)}
                for n, k, p in zip(self.plant_names, self.plant_kinds, self.load_positions,
                                   strict=True)
            ],
            "fixed": self.fixed,
            "norms": norms,
            "max_ratio": None if ver is None else _json_float(ver.max_ratio),
            "stability": stability,
            "margins": margins,
            "discrete_checks": [c.to_dict() for c in self.discrete_checks],
            "binding": {
                "plant": opt.binding_plant,
                "constraint": opt.binding_constraint,
                "frequency": _json_float(opt.binding_frequency),
            },
            "active": [a.to_dict() for a in opt.active],
            "infeasibility": (
                None if opt.infeasibility is None else opt.infeasibility.to_dict()
            ),
            "region": region,
            "crossover_frequency": _json_float(self.crossover_frequency),
            "warnings": list(self.warnings),
            "peak_coverage": [p.to_dict() for p in self.peak_coverage],
            "coverage_warnings": list(self.coverage_warnings),
            "timings": dict(self.timings),
        }


# --------------------------------------------------------------------------------------------
# Problem set-up
# --------------------------------------------------------------------------------------------


@dataclass
class _Setup:
    problem: RegionProblem
    discrete: bool
    sample_time: float | None
    design: ControllerDesign | None
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    positions: tuple[float | None, ...]
    models: list[tuple[str, Plant, DiscretePlant | None]]  # name, velocity path, ZOH model
    fixed_info: dict[str, Any]
    measured: tuple[FloatArray | None, ...]  # measured lines [rad/s] of each FRF plant


def _weight_in_w_plane(con: Constraint, dt: float) -> Constraint:
    """Weights are functions of the physical frequency: evaluate them at omega(nu)."""
    if con.weight is None:
        return con
    weight = con.weight

    def response(nu: FloatArray, weight: Any = weight) -> ComplexArray:
        w = physical_frequency(nu, dt)
        if isinstance(weight, Plant):
            return weight.frequency_response(w)[0, 0]
        return np.asarray(weight(w), dtype=complex)

    return Constraint(con.kind, con.gamma, response, name=con.name)


def _omega_limits(plants: Sequence[Plant], fixed: Plant | None) -> tuple[float, float] | None:
    """Model grid range: 5 decades below the slowest non-zero pole, 20x above the fastest.

    The region core's default starts 2 decades below; the low-frequency sensitivity peak of a
    low-gain PI (crossover ``~ sqrt(ki / J)``) can lie below that and would be missed.
    """
    feats = [np.linalg.eigvals(p.A) for p in plants if p.n_states]
    if fixed is not None and fixed.n_states:
        feats.append(np.linalg.eigvals(fixed.A))
    if not feats:
        return None
    mags = np.abs(np.concatenate(feats))
    top = float(np.max(mags))
    nonzero = mags[mags > 1e-9 * max(top, 1.0)]
    if nonzero.size == 0:
        return None
    return float(np.min(nonzero)) * 1e-5, top * 20.0


def _unique_names(plants: Sequence[Plant | FrfPlant], plant_names: Sequence[str]) -> list[str]:
    names = list(plant_names) if plant_names else [plant_label(p, k) for k, p in enumerate(plants)]
    if len(names) != len(plants):
        msg = f"plant_names has {len(names)} entries for {len(plants)} plants."
        raise ControlError(msg)
    seen: dict[str, int] = {}
    for k, name in enumerate(names):
        if name in seen:
            seen[name] += 1
            names[k] = f"{name} #{seen[name]}"
        else:
            seen[name] = 1
    return names


def _design_fixed_part(
    design: ControllerDesign | None, fixed: Plant | None, dt: float | None
) -> tuple[Plant | None, dict[str, Any]]:
    """F in the design domain (the w-plane when ``dt`` is given) and its description."""
    if dt is not None and design is not None:
        f_ss = fixed_part(design, discrete=True)
        fw = None if f_ss is None else Plant(*w_plane_state_space(*f_ss, dt))
        return fw, {"source": "design", "discrete": True, **_design_info(design)}
    if fixed is not None:
        if fixed.n_inputs != 1 or fixed.n_outputs != 1:
            msg = (
                f"The fixed part must be single-input single-output, found {fixed.n_inputs} "
                f"inputs and {fixed.n_outputs} outputs."
            )
            raise ControlError(msg)
        return fixed, {"source": "state_space", "discrete": False, "order": fixed.n_states}
    if design is not None:
        f_ss = fixed_part(design, discrete=False)
        return (None if f_ss is None else Plant(*f_ss)), {
            "source": "design", "discrete": False, **_design_info(design)}
    return None, {"source": "none", "discrete": False}


def _design_frf(plant: FrfPlant, name: str, dt: float | None) -> FrfPlant:
    """Return an FRF in the design domain (w-plane frequencies for a discrete design)."""
    if dt is None:  # continuous design: the data are taken as P(j omega)
        return dataclasses.replace(plant, sample_time=None, name=name)
    if plant.sample_time is None or not math.isclose(plant.sample_time, dt, rel_tol=1e-9):
        rate = None if plant.sample_time is None else 1.0 / plant.sample_time
        msg = (
            f"The FRF {name!r} was measured at {rate!r} Hz, but the discrete design is for the "
            f"controller's {1.0 / dt!r} Hz; design continuous (discrete=False) or measure at "
            "the loop rate."
        )
        raise ControlError(msg)
    return dataclasses.replace(plant, omega=w_frequency(plant.omega, dt), sample_time=None,
                               name=name)


def _setup(
    plants: Sequence[Plant | FrfPlant],
    constraints: Sequence[Constraint],
    *,
    design: ControllerDesign | None,
    fixed: Plant | None,
    discrete: bool,
    robust: bool,
    plant_names: Sequence[str],
) -> _Setup:
    if not plants:
        msg = "tune needs at least one plant, found none."
        raise ControlError(msg)
    if not constraints:
        msg = "tune needs at least one constraint, found none."
        raise ControlError(msg)
    names = _unique_names(plants, plant_names)
    dt = design.dt if (discrete and design is not None) else None
    fixed_w, fixed_info = _design_fixed_part(design, fixed, dt)
    converted: list[Plant | FrfPlant] = []
    models: list[tuple[str, Plant, DiscretePlant | None]] = []
    kinds: list[str] = []
    positions: list[float | None] = []
    measured: list[FloatArray | None] = []
    for name, plant in zip(names, plants, strict=True):
        measured.append(None)
        if isinstance(plant, FrfPlant):
            kinds.append("frf")
            positions.append(None)
            measured[-1] = plant.omega if plant.measured_omega is None else plant.measured_omega
            converted.append(_design_frf(plant, name, dt))
            continue
        if not isinstance(plant, Plant):
            msg = f"Plants must be Plant or FrfPlant objects, found {type(plant).__name__!r}."
            raise ControlError(msg)
        kinds.append("model")
        pos = plant.metadata.get("load_position")
        positions.append(float(pos) if isinstance(pos, int | float) else None)
        vp = velocity_path(plant)
        if dt is None:
            converted.append(vp)
            models.append((name, vp, None))
        else:
            dp, ss = _discrete_lockstep(vp, dt)
            converted.append(Plant(*w_plane_state_space(*ss, dt), metadata=dict(vp.metadata)))
            models.append((name, vp, dp))
    cons = tuple(constraints)
    if dt is not None:
        cons = tuple(_weight_in_w_plane(c, dt) for c in cons)
    problem = RegionProblem(
        plants=tuple(converted),
        constraints=cons,
        fixed=fixed_w,
        plant_names=tuple(names),
        robust=robust,
        omega_limits=_omega_limits([p for p in converted if isinstance(p, Plant)], fixed_w),
    )
    return _Setup(problem, dt is not None, dt, design, tuple(names), tuple(kinds),
                  tuple(positions), models, fixed_info, tuple(measured))


def _design_info(design: ControllerDesign) -> dict[str, Any]:
    return {
        "sample_time": design.dt,
        "notch_frequency": design.notch_frequency,
        "notch_zero_damping": design.notch_zero_damping,
        "notch_pole_damping": design.notch_pole_damping,
        "lowpass_frequency": design.lowpass_frequency,
        "lowpass_damping": design.lowpass_damping,
        "prewarp": design.prewarp,
    }


# --------------------------------------------------------------------------------------------
# Frequency mapping of the core's results
# --------------------------------------------------------------------------------------------


def _map_active(items: Sequence[ActiveConstraint], dt: float) -> tuple[ActiveConstraint, ...]:
    return tuple(
        dataclasses.replace(a, frequency=float(physical_frequency(a.frequency, dt)))
        for a in items
    )


def _physical_optimum(opt: Optimum, dt: float | None) -> Optimum:
    if dt is None:
        return opt
    report = opt.infeasibility
    if report is not None:
        report = dataclasses.replace(report, limiting=_map_active(report.limiting, dt))
    freq = opt.binding_frequency
    return dataclasses.replace(
        opt,
        binding_frequency=float(physical_frequency(freq, dt)) if math.isfinite(freq) else freq,
        active=_map_active(opt.active, dt),
        infeasibility=report,
    )


def _physical_report(rep: VerificationReport, dt: float | None) -> VerificationReport:
    if dt is None:
        return rep

    def phys(w: float) -> float:
        return float(physical_frequency(w, dt)) if math.isfinite(w) else math.pi / dt

    norms = tuple(dataclasses.replace(n, frequency=phys(n.frequency)) for n in rep.norms)
    return dataclasses.replace(rep, norms=norms, binding_frequency=phys(rep.binding_frequency))


# --------------------------------------------------------------------------------------------
# Independent discrete check
# --------------------------------------------------------------------------------------------


def _closed_loop_value(kind: str, resp: Any) -> ComplexArray:
    return {"S": resp.S, "T": resp.T, "PS": resp.PS, "CS": resp.CS}[kind]


def _zoomed_peak(
    fun: Any, omega: FloatArray, values: FloatArray, *, rounds: int = 5, points: int = 41
) -> tuple[float, float]:
    """Largest value of ``fun`` on ``omega``, refined by zooming around the local maxima.

    Every local maximum above half the largest is bracketed by its neighbours and re-sampled
    on ``points`` points, ``rounds`` times, keeping +-2 samples around the best each time (all
    brackets in one vectorised call per round).
    """
    i_max = int(np.argmax(values))
    best, best_w = float(values[i_max]), float(omega[i_max])
    left = np.concatenate([[-np.inf], values[:-1]])
    right = np.concatenate([values[1:], [-np.inf]])
    cand = np.flatnonzero((values >= left) & (values >= right) & (values >= 0.5 * best))
    cand = cand[np.argsort(-values[cand])][:12]
    lo = omega[np.maximum(cand - 1, 0)]
    hi = omega[np.minimum(cand + 1, omega.size - 1)]
    u = np.linspace(0.0, 1.0, points)
    for _ in range(rounds):
        grid = lo[:, None] + (hi - lo)[:, None] * u[None, :]  # (c, points)
        vals = np.asarray(fun(grid.ravel())).reshape(grid.shape)
        arg = np.argmax(vals, axis=1)
        rows = np.arange(grid.shape[0])
        top = vals[rows, arg]
        k = int(np.argmax(top))
        if top[k] > best:
            best, best_w = float(top[k]), float(grid[k, arg[k]])
        step = (hi - lo) / (points - 1)
        centre = grid[rows, arg]
        lo, hi = centre - 2.0 * step, centre + 2.0 * step
        lo = np.maximum(lo, omega[0])
        hi = np.minimum(hi, omega[-1])
    return best, best_w


def _discrete_check(
    name: str,
    dp: DiscretePlant,
    design: ControllerDesign,
    constraints: Sequence[Constraint],
    peaks: Sequence[float],
) -> DiscreteCheck:
    """ZOH loop of one model plant: poles in z and a refined sweep up to pi/T."""
    poles = closed_loop_poles(dp, design, include_hidden=True)
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    stable = radius < 1.0 - MARGINAL_TOLERANCE
    nyq = math.pi / design.dt
    finite = [w for w in peaks if math.isfinite(w) and 0 < w < nyq]
    lo = min([1e-3, *[0.01 * w for w in finite]])
    grid = [np.geomspace(lo, nyq * (1 - 1e-9), 6000)]
    zc = np.linalg.eigvals(dp.Ad) if dp.Ad.size else np.zeros(0)
    for z in zc[np.abs(zc) > 0]:  # clusters at the (aliased) frequencies of lightly damped poles
        s = np.log(z) / design.dt
        w0 = abs(s.imag)
        if 0 < w0 < nyq:
            zeta = max(-s.real / abs(s), 1e-4)
            grid.append(w0 * (1.0 + zeta * np.linspace(-6.0, 6.0, 61)))
    grid.extend(w * (1.0 + np.linspace(-1e-2, 1e-2, 21)) for w in finite)
    omega = np.unique(np.concatenate(grid))
    omega = omega[(omega > 0) & (omega < nyq)]
    results = []
    passed = stable
    for con in constraints:

        def values(w: FloatArray, con: Constraint = con) -> FloatArray:
            resp = sensitivity_functions(dp, design, w)
            return np.abs(con.weight_response(w)) * np.abs(_closed_loop_value(con.kind, resp))

        v = values(omega)
        best, best_w = _zoomed_peak(values, omega, v)
        if not stable:
            best = math.inf
        results.append((con.name, best, best_w))
        passed = passed and best <= con.gamma * (1.0 + VERIFY_RTOL)
    return DiscreteCheck(name, radius, bool(stable), tuple(results), bool(passed))


def check_discrete_loop(
    plant: Plant,
    design: ControllerDesign,
    constraints: Sequence[Constraint | str] = DEFAULT_CONSTRAINTS,
    *,
    name: str = "",
) -> DiscreteCheck:
    """Norms and poles of the discrete loop that runs: ``design`` (with its gains) on ``plant``.

    The ZOH model of the ``torque -> motor_velocity`` path at ``design.dt`` (the lock-step
    loop), swept on a dense grid up to pi/T with clusters at every lightly damped pole and
    zoomed at the peaks: the model's values, independent of any FRF line grid.

    Returns
    -------
    DiscreteCheck
        ``norms`` = ``(constraint name, max |W S_*|, frequency [rad/s])`` per constraint.
    """
    cons = tuple(parse_constraint(c) if isinstance(c, str) else c for c in constraints)
    dp, _ = _discrete_lockstep(velocity_path(plant), design.dt)
    return _discrete_check(name or plant_label(plant), dp, design, cons, [])


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------


def tune(
    plants: Sequence[Plant | FrfPlant],
    constraints: Sequence[Constraint | str] = DEFAULT_CONSTRAINTS,
    *,
    design: ControllerDesign | None = None,
    fixed: Plant | None = None,
    discrete: bool | None = None,
    criterion: Criterion = "max_ki",
    gain_margin_floor: float | None = None,
    robust: bool = False,
    plant_names: Sequence[str] = (),
    region: bool = True,
    n_kp: int = 201,
) -> TuningResult:
    """Tune the PI gains of eq. (33) for a plant set by the H-infinity region (sec. 3.7).

    Builds the :class:`RegionProblem`, finds the optimum (:func:`find_optimum`, eq. 35),
    verifies it independently (:func:`verify_optimum`; discrete designs also by
    :class:`DiscreteCheck`) and computes the admissible region (Fig. 20).

    Parameters
    ----------
    plants : sequence of Plant or FrfPlant
        Plant set (eq. 46): state-space models with a ``torque -> motor_velocity`` channel
        (physical, continuous time) and/or measured FRFs (:func:`frf_plant`).
    constraints : sequence of Constraint or str
        ``||W S_*||_inf < gamma`` (eq. 34); strings as for :func:`parse_constraint`.
        Default ``('S:1.4',)`` (eq. 48). In discrete designs a weight is a function of the
        physical frequency omega.
    design : ControllerDesign, optional
        The controller whose notch and low-pass are the fixed part F (its gains are ignored);
        required for discrete designs.
    fixed : Plant, optional
        A continuous SISO fixed part ``F(s)`` instead of ``design``'s filters (continuous
        designs only).
    discrete : bool, optional
        Design against the discrete loop ``C(e^{j omega T}) P_ZOH(e^{j omega T})``; default: True
        when ``design`` is given and ``fixed`` is not.
    criterion : {'max_ki', 'max_ki_gain_margin', 'center'}
        Selection rule of :func:`find_optimum`.
    gain_margin_floor : float, optional
        Upward gain-margin floor (factor > 1); with ``'max_ki'`` the criterion becomes
        ``'max_ki_gain_margin'``.
    robust : bool
        Use the FRF confidence discs (needs FRF plants with variances).
    plant_names : sequence of str, optional
        Labels (default :func:`plant_label`).
    region : bool
        Also compute the region on ``n_kp`` values of kp (for plots and JSON).
    n_kp : int
        kp grid of the region.

    Returns
    -------
    TuningResult

    Raises
    ------
    ControlError
        For inconsistent inputs (e.g. ``discrete`` without a design, an FRF at another rate).
    """
    t_start = time.perf_counter()
    cons = tuple(parse_constraint(c) if isinstance(c, str) else c for c in constraints)
    if not all(isinstance(c, Constraint) for c in cons):
        msg = f"constraints must be Constraint objects or 'KIND:GAMMA' strings, found {cons!r}."
        raise ControlError(msg)
    if design is not None and not isinstance(design, ControllerDesign):
        msg = f"design must be a ControllerDesign, found {type(design).__name__!r}."
        raise ControlError(msg)
    if fixed is not None and not isinstance(fixed, Plant):
        msg = f"fixed must be a Plant (state space F(s)), found {type(fixed).__name__!r}."
        raise ControlError(msg)
    if discrete is None:
        discrete = design is not None and fixed is None
    if discrete and (design is None or fixed is not None):
        msg = (
            "A discrete design needs the controller's discrete filters (design=...) and no "
            "continuous fixed part (fixed=None)."
        )
        raise ControlError(msg)
    if criterion not in CRITERIA:
        msg = f"criterion must be one of {CRITERIA!r}, found {criterion!r}."
        raise ControlError(msg)
    if gain_margin_floor is not None and criterion == "max_ki":
        criterion = "max_ki_gain_margin"
    setup = _setup(plants, cons, design=design, fixed=fixed, discrete=bool(discrete),
                   robust=robust, plant_names=plant_names)
    problem, dt = setup.problem, setup.sample_time
    t_setup = time.perf_counter()
    optimum = find_optimum(problem, criterion=criterion, gain_margin_floor=gain_margin_floor)
    t_opt = time.perf_counter()
    verification = None
    checks: list[DiscreteCheck] = []
    if optimum.feasible:
        verification = verify_optimum(problem, optimum, rtol=VERIFY_RTOL)
    t_ver = time.perf_counter()
    optimum_p = _physical_optimum(optimum, dt)
    verification_p = None if verification is None else _physical_report(verification, dt)
    if setup.design is not None and verification_p is not None and setup.discrete:
        tuned = setup.design.with_gains(max(optimum.kp, 0.0), max(optimum.ki, 0.0))
        checks = [
            _discrete_check(name, dp, tuned, cons,
                            [n.frequency for n in verification_p.norms if n.plant == name])
            for name, _, dp in setup.models
            if dp is not None
        ]
    t_check = time.perf_counter()
    region_result = None
    if region:
        lo, hi = optimum.kp_range
        if math.isfinite(lo) and math.isfinite(hi) and hi > lo:
            region_result = compute_region(
                problem, kp_range=(lo, hi), n_kp=n_kp,
                gain_margin_floor=optimum.gain_margin_floor,
            )
    t_region = time.perf_counter()
    coverage = (_coverage(problem, setup.measured, optimum.kp, optimum.ki, dt)
                if optimum.feasible else ())
    verified = verification is not None and verification.feasible
    reason = _reason(optimum_p, verification_p, checks)
    result = TuningResult(
        kp=float(optimum.kp),
        ki=float(optimum.ki),
        feasible=bool(optimum.feasible),
        verified=bool(verified),
        applicable=not reason,
        reason=reason,
        criterion=criterion,
        gain_margin_floor=optimum.gain_margin_floor,
        robust=robust,
        discrete=setup.discrete,
        sample_time=dt,
        constraints=cons,
        plant_names=setup.names,
        plant_kinds=setup.kinds,
        load_positions=setup.positions,
        optimum=optimum_p,
        verification=verification_p,
        region=region_result,
        discrete_checks=tuple(checks),
        fixed=setup.fixed_info,
        timings={
            "setup_s": t_setup - t_start,
            "optimum_s": t_opt - t_setup,
            "verification_s": t_ver - t_opt + t_check - t_ver,
            "region_s": t_region - t_check,
            "total_s": t_region - t_start,
        },
        problem=problem,
        peak_coverage=coverage,
    )
    return _with_bandwidth_warning(result)


def _with_bandwidth_warning(result: TuningResult) -> TuningResult:
    """Add the crossover frequency and, below :data:`MIN_USEFUL_CROSSOVER`, a warning."""
    if not result.feasible or not (math.isfinite(result.kp) and math.isfinite(result.ki)):
        return result
    wc = math.inf
    for curve in loop_curves(result, n_points=8000):
        mag = np.abs(curve.loop)
        down = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
        if down.size == 0:
            if mag.size and mag[0] < 1.0:  # below the grid: its first frequency bounds it
                wc = min(wc, float(curve.omega[0]))
            continue
        i = int(down[0])  # log-linear interpolation of |L| = 1
        lw = np.log(curve.omega[i:i + 2])
        lm = np.log(mag[i:i + 2])
        wc = min(wc, float(np.exp(lw[0] + (0.0 - lm[0]) * (lw[1] - lw[0]) / (lm[1] - lm[0]))))
    if not math.isfinite(wc):
        return result
    warnings = ()
    if wc < MIN_USEFUL_CROSSOVER:
        floor = ""
        ver = result.verification
        if result.gain_margin_floor is not None and ver is not None and ver.margins:
            floor = (f" with the gain margin floor {result.gain_margin_floor:g} (smallest gain "
                     f"margin {min(m.gain_margin for m in ver.margins):.6g})")
        warnings = (
            f"The gains meet the constraints only with a useless bandwidth: crossover {wc:.6g} "
            f"rad/s (below {MIN_USEFUL_CROSSOVER:g} rad/s, a velocity step settles in about "
            f"{4.0 / wc:.3g} s), bound by {result.optimum.binding_constraint} on "
            f"{result.optimum.binding_plant}{floor}.",
        )
    return dataclasses.replace(result, crossover_frequency=wc, warnings=warnings)


def _reason(
    opt: Optimum,
    ver: VerificationReport | None,
    checks: Sequence[DiscreteCheck],
) -> str:
    if not opt.feasible:
        rep: InfeasibilityReport | None = opt.infeasibility
        if rep is None:
            return "The admissible region is empty."
        if not math.isfinite(rep.best_gamma_scale):  # the gain-margin floor, not a gamma
            return (
                f"The admissible region is empty: the gain margin floor "
                f"{opt.gain_margin_floor:g} alone admits no stabilising gains on "
                f"{rep.emptying_plant}; relaxing the gammas cannot help."
            )
        alone = ", ".join(f"{p} with {c}" for p, c in rep.individually_empty)
        gammas = ", ".join(f"{g:.6g}" for g in rep.best_gammas)
        text = (
            f"The admissible region is empty: {rep.emptying_plant} with "
            f"{rep.emptying_constraint} closes it; the constraints would need gamma scaled by "
            f"{rep.best_gamma_scale:.6g} (best gamma {gammas}, at kp = {rep.best_kp:.6g}, "
            f"ki = {rep.best_ki:.6g})."
        )
        if alone:
            text += f" Empty on their own: {alone}."
        return text
    if ver is None:
        return "The optimum was not verified."
    if not ver.feasible:
        bad = [f"{n.plant} {n.constraint}: {n.norm:.9g}" for n in ver.norms if not n.satisfied]
        unstable = [s.plant for s in ver.stability if not s.stable]
        parts = []
        if unstable:
            parts.append(f"unstable on {', '.join(unstable)}")
        if bad:
            parts.append(f"norms above gamma (1 + {VERIFY_RTOL:g}): {'; '.join(bad)}")
        return (
            f"The optimum kp = {opt.kp:.9g}, ki = {opt.ki:.9g} failed verification: "
            f"{', '.join(parts)}."
        )
    failed = [c for c in checks if not c.passed]
    if failed:
        desc = "; ".join(
            f"{c.plant}: max |z| = {c.max_pole_radius:.9g}, norms "
            + ", ".join(f"{n} {v:.9g}" for n, v, _ in c.norms)
            for c in failed
        )
        return (
            f"The optimum kp = {opt.kp:.9g}, ki = {opt.ki:.9g} failed the discrete-loop check: "
            f"{desc}."
        )
    return ""


# --------------------------------------------------------------------------------------------
# Curves for plots (Fig. 21)
# --------------------------------------------------------------------------------------------


def loop_curves(
    result: TuningResult,
    *,
    kp: float | None = None,
    ki: float | None = None,
    n_points: int = 4000,
) -> tuple[LoopCurve, ...]:
    """Open loop ``L`` and ``S`` of every plant at the chosen (or given) gains, Fig. 21.

    Model plants on a log grid of ``n_points`` (plus the verified peak frequencies) from
    1e-2 rad/s (or 100x below the lowest peak) to 1e5 rad/s (continuous) or to pi/T (discrete);
    FRF plants on their lines. Frequencies are physical [rad/s].
    """
    kp = result.kp if kp is None else float(kp)
    ki = result.ki if ki is None else float(ki)
    problem = result.problem
    dt = result.sample_time
    peaks = []
    if result.verification is not None:
        peaks = [n.frequency for n in result.verification.norms if math.isfinite(n.frequency)]
    lo = min([1e-2, *[0.01 * w for w in peaks if w > 0]])
    hi = math.pi / dt * (1 - 1e-6) if dt is not None else 1e5
    base = np.unique(np.concatenate([np.geomspace(lo, hi, int(n_points)),
                                     np.array([w for w in peaks if lo < w < hi])]))
    fixed = problem.fixed
    curves = []
    for name, plant in zip(problem.plant_names, problem.plants, strict=True):
        if isinstance(plant, FrfPlant):
            nu = plant.omega
            p = plant.response
            omega = physical_frequency(nu, dt) if dt is not None else nu
            is_frf = True
        else:
            omega = base
            nu = w_frequency(omega, dt) if dt is not None else omega
            p = plant.frequency_response(nu)[0, 0]
            is_frf = False
        if fixed is None:
            f = np.ones(nu.size, dtype=complex)
        elif isinstance(fixed, Plant):
            f = fixed.frequency_response(nu)[0, 0]
        else:
            f = np.asarray(fixed(nu), dtype=complex) if callable(fixed) else np.asarray(fixed)
        loop = (kp + ki / (1j * nu)) * f * p
        curves.append(LoopCurve(name, np.asarray(omega, dtype=float), loop, 1.0 / (1.0 + loop),
                                is_frf))
    return tuple(curves)
