"""H-infinity admissible region of a PI controller with a fixed filter part (sec. 2.5, 3.7 of [1]).

The controller is ``C = (kp + ki * I(omega)) * F(omega)`` with ``I = 1/(j omega)`` (eq. 33; or
the frequency response of a discrete integrator) and a fixed part ``F`` (the notch and low-pass
of eq. 47). For a set of plants and a set of constraints ``||W S_*||_inf < gamma`` (eq. 34;
``S_*`` one of S, T, PS, CS) :func:`compute_region` gives every internally stabilising
``(kp, ki)`` (the admissible set ``K`` of Fig. 8 / Fig. 20) and :func:`find_optimum` picks one
point of it (largest ``ki``, eq. 35; largest ``ki`` with a gain-margin floor; or the point
farthest inside the region).

Geometry (the notes' ``hinf-region-math.md``; exact, no gridding of the controller plane).
Write ``z = kp + ki * I`` (complex), ``P~ = F P``. At one frequency every constraint reads

    |1 + z P~|  <=  b |z| + c        (violation),                                (*)

with ``b, c >= 0`` depending on the kind, the weight, gamma and (robust mode) the FRF confidence
radius. With ``b c = 0`` the boundary is a circle in the ``z`` plane, hence a conic in
``(kp, ki)`` (the axis-aligned ellipse of the notes for S; any complex ``I(omega)`` keeps it a
conic, because ``(kp, ki) -> z`` is linear). Along a line ``kp = const`` (``z = kp + t I``),
(*) is a quadratic (for robust S and PS a quartic) inequality in ``t = ki``: every frequency
forbids at most a few intervals of ``ki`` and the admissible ``ki`` at that ``kp`` is the
complement of their union, exact in ``ki``. The optimum is then found by a 1-D zoom search over
``kp`` (the largest-ki point is usually a corner of two peaks, narrower than any (kp, ki) grid).

Frequency sampling. For state-space plants the frequencies are chosen per plant from the poles
and zeros of ``P``, ``F`` and the weights: a log-spaced background (``points_per_decade``) plus,
around every lightly damped pole or zero ``omega_k`` (damping ``zeta_k``), ``points_per_mode``
points over ``omega_k (1 +- 12 zeta_k)`` with a sinh spacing (about ``0.2 zeta_k`` apart at the
centre), so that no resonance peak of ``|P~|`` or ``|1/P~|`` slips between samples. After the
optimum is found, every local maximum of ``|W S_*| / gamma`` above 0.95 at the optimum is located
on the model and inserted into the grid together with a local cluster of points, and the search is
repeated until the exact peaks exceed ``gamma`` by less than ``peak_rtol``. FRF data are used on
their own lines (no refinement is possible there).

Internal stability. Stability can only change across the D-decomposition curve
``z = -1/P~(j omega)`` (the centres of the discs, inside the forbidden set), the line ``ki = 0``
and nothing at infinity (strictly proper loops), so it is constant on every admissible interval
and on the chains of one-to-one overlapping intervals of neighbouring ``kp`` lines. It is tested
at both ends of every chain (chains whose ends disagree are split until they agree):
closed-loop poles of the state-space loop for models with a state-space ``F`` and the continuous
integrator, otherwise the Nyquist/argument criterion with indentation around the integrators
at ``omega = 0`` (``Z = P - Delta arg(1 + L) / pi + nu / 2`` over ``0 < omega < inf`` or up to
``pi / T`` for discrete data).

Robust FRF mode. With a confidence radius ``r`` per line (``|P - P_hat| <= r``) the worst case
of ``|1 + C P|`` over the disc is ``|1 + C P_hat| - |C| r`` (exact); for S and CS the condition
used is the exact worst case per line, for T and PS a sufficient bound (``|P| <= |P_hat| + r``).

References
----------
.. [1] M. Goubej, T. Vyhlidal, ..., "Employing Finite Element Analysis and Robust Control Concepts
   in Mechatronic System Design - Flexible Manipulator Case Study", Appl. Sci. 11 (2021) 3689.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import control
import numpy as np
import scipy.linalg
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ControlError
from flexarm_ros.model.plant import Plant

__all__ = [
    "ActiveConstraint",
    "Constraint",
    "FrfPlant",
    "InfeasibilityReport",
    "Optimum",
    "PlantRegion",
    "RegionProblem",
    "RegionResult",
    "compute_region",
    "find_optimum",
    "tustin_integrator",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
SensitivityKind = Literal["S", "T", "PS", "CS"]
Criterion = Literal["max_ki", "max_ki_gain_margin", "center"]
#: ``omega [rad/s] (k,) -> complex response (k,)``.
ResponseFunction = Callable[[FloatArray], ArrayLike]

_KINDS = ("S", "T", "PS", "CS")
_CRITERIA = ("max_ki", "max_ki_gain_margin", "center")
_GM = -1  # constraint index of gain-margin slots
_BOUND = -2  # constraint index of a ki_range bound


def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def tustin_integrator(sample_time: float) -> Callable[[FloatArray], ComplexArray]:
    """Frequency response of the Tustin integrator ``T/2 (z + 1)/(z - 1)``, ``z = e^{j omega T}``.

    Parameters
    ----------
    sample_time : float
        Sample time T [s].

    Returns
    -------
    callable
        ``omega [rad/s] (k,) -> -j T/2 cot(omega T / 2)`` (k,), to pass as ``integrator_response``.
    """
    if not (math.isfinite(sample_time) and sample_time > 0):
        msg = f"sample_time must be a positive number of seconds, found {sample_time!r}."
        raise ControlError(msg)
    half = 0.5 * float(sample_time)

    def response(omega: FloatArray) -> ComplexArray:
        w = np.asarray(omega, dtype=float)
        return -1j * half / np.tan(w * half)

    return response


def _siso_plant(plant: Plant, what: str) -> Plant:
    if plant.n_inputs != 1 or plant.n_outputs != 1:
        msg = (
            f"{what} must be single-input single-output, found {plant.n_inputs} inputs and "
            f"{plant.n_outputs} outputs."
        )
        raise ControlError(msg)
    return plant


def _evaluate(source: Plant | ResponseFunction, omega: FloatArray, what: str) -> ComplexArray:
    if isinstance(source, Plant):
        return source.frequency_response(omega)[0, 0]
    try:
        values = np.asarray(source(omega), dtype=complex)
    except (TypeError, ValueError) as err:
        msg = f"{what} could not be evaluated at {omega.size} frequencies: {err}."
        raise ControlError(msg) from err
    if values.ndim == 0:
        values = np.full(omega.shape, complex(values))
    values = values.reshape(-1)
    if values.shape != omega.shape:
        msg = f"{what} returned shape {values.shape} for {omega.size} frequencies."
        raise ControlError(msg)
    if not np.all(np.isfinite(values)):
        msg = f"{what} returned NaN or infinite values."
        raise ControlError(msg)
    return values


@dataclass(frozen=True)
class Constraint:
    """One loop-shaping inequality ``||W S_*||_inf < gamma`` (eq. 34).

    Parameters
    ----------
    kind : {'S', 'T', 'PS', 'CS'}
        Closed-loop function: sensitivity ``1/(1+CP)``, complementary ``CP/(1+CP)``, input
        (process) sensitivity ``P/(1+CP)`` or controller sensitivity ``C/(1+CP)``.
    gamma : float
        Bound, > 0 (``Ms = 1.4`` in eq. 48).
    weight : Plant or callable or None
        ``W``: a SISO state-space :class:`Plant`, a callable ``omega [rad/s] (k,) -> W (k,)``
        (e.g. a discrete weight's response), or None for ``W = 1``.
    name : str
        Label used in results; default ``'<kind><gamma'``.
    """

    kind: SensitivityKind
    gamma: float
    weight: Plant | ResponseFunction | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            msg = f"Constraint kind must be one of {_KINDS!r}, found {self.kind!r}."
            raise ControlError(msg)
        gamma = float(self.gamma)
        if not (math.isfinite(gamma) and gamma > 0):
            msg = f"Constraint gamma must be a positive finite number, found {self.gamma!r}."
            raise ControlError(msg)
        object.__setattr__(self, "gamma", gamma)
        if isinstance(self.weight, Plant):
            _siso_plant(self.weight, "Constraint weight")
        elif self.weight is not None and not callable(self.weight):
            msg = f"Constraint weight must be a Plant, a callable or None, found {self.weight!r}."
            raise ControlError(msg)
        if not self.name:
            object.__setattr__(self, "name", f"{self.kind}<{gamma:g}")

    def weight_response(self, omega: ArrayLike) -> ComplexArray:
        """``W(j omega)`` at ``omega`` [rad/s] (k,) -> complex (k,)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        if self.weight is None:
            return np.ones(w.shape, dtype=complex)
        return _evaluate(self.weight, w, f"Weight of constraint {self.name!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description (the weight only by type)."""
        if self.weight is None:
            weight = "none"
        elif isinstance(self.weight, Plant):
            weight = f"plant(order {self.weight.n_states})"
        else:
            weight = "callable"
        return {"kind": self.kind, "gamma": self.gamma, "weight": weight, "name": self.name}


@dataclass(frozen=True)
class FrfPlant:
    """A measured (or sampled) frequency response of the plant ``torque -> motor_velocity``.

    Parameters
    ----------
    omega : array_like
        Frequencies [rad/s], shape (k,), strictly increasing, > 0. For the Nyquist test they must
        start where the loop's integrators dominate and end where ``|L| < 1`` (continuous) or at
        the Nyquist frequency ``pi / sample_time`` (discrete).
    response : array_like
        Complex ``P(j omega)`` (or ``P(e^{j omega T})``), shape (k,).
    radius : array_like, optional
        Confidence radius per line, shape (k,), ``|P - P_hat| <= radius`` (used with
        ``robust=True``).
    integrators : int
        Number of poles of ``P`` at ``s = 0`` (``z = 1``): 1 for a velocity plant with a rigid-body
        mode.
    unstable_poles : int
        Number of open-loop poles in the open right half plane (outside the unit circle).
    sample_time : float, optional
        Sample time [s] if the data are a discrete (ZOH) response at ``e^{j omega T}``.
    name : str
        Label used in results.
    measured_omega : array_like, optional
        The frequencies [rad/s] that were measured, shape (m,), when ``omega`` also holds
        extrapolated points (e.g. the integrator asymptote below the first line); None = all of
        ``omega``. Physical frequencies; kept as given when ``omega`` is mapped.
    """

    omega: FloatArray
    response: ComplexArray
    radius: FloatArray | None = None
    integrators: int = 0
    unstable_poles: int = 0
    sample_time: float | None = None
    name: str = ""
    measured_omega: FloatArray | None = None

    def __post_init__(self) -> None:
        w = np.array(self.omega, dtype=float, copy=True).reshape(-1)
        if w.size < 3 or not np.all(np.isfinite(w)) or np.any(w <= 0) or np.any(np.diff(w) <= 0):
            msg = (
                "FrfPlant omega must hold at least 3 positive, finite, strictly increasing "
                f"frequencies [rad/s], found {self.omega!r}."
            )
            raise ControlError(msg)
        r = np.array(self.response, dtype=complex, copy=True).reshape(-1)
        if r.shape != w.shape or not np.all(np.isfinite(r)):
            msg = f"FrfPlant response must be finite with shape {w.shape}, found {r.shape}."
            raise ControlError(msg)
        radius = None
        if self.radius is not None:
            radius = np.array(self.radius, dtype=float, copy=True).reshape(-1)
            if radius.shape != w.shape or not np.all(np.isfinite(radius)) or np.any(radius < 0):
                msg = f"FrfPlant radius must be finite, >= 0, with shape {w.shape}."
                raise ControlError(msg)
            radius.setflags(write=False)
        if int(self.integrators) != self.integrators or self.integrators < 0:
            msg = (
                "FrfPlant integrators must be a non-negative integer, found "
                f"{self.integrators!r}."
            )
            raise ControlError(msg)
        if int(self.unstable_poles) != self.unstable_poles or self.unstable_poles < 0:
            msg = (
                "FrfPlant unstable_poles must be a non-negative integer, found "
                f"{self.unstable_poles!r}."
            )
            raise ControlError(msg)
        if self.sample_time is not None:
            t = float(self.sample_time)
            if not (math.isfinite(t) and t > 0):
                msg = f"FrfPlant sample_time must be positive, found {self.sample_time!r}."
                raise ControlError(msg)
            if w[-1] > math.pi / t * (1 + 1e-9):
                msg = (
                    f"FrfPlant omega ends at {w[-1]!r} rad/s, above the Nyquist frequency "
                    f"{math.pi / t!r} rad/s of sample_time {t!r}."
                )
                raise ControlError(msg)
            object.__setattr__(self, "sample_time", t)
        if self.measured_omega is not None:
            m = np.array(self.measured_omega, dtype=float, copy=True).reshape(-1)
            if m.size == 0 or not np.all(np.isfinite(m)) or np.any(m <= 0) \
                    or np.any(np.diff(m) <= 0):
                msg = ("FrfPlant measured_omega must hold positive, finite, strictly "
                       "increasing frequencies [rad/s].")
                raise ControlError(msg)
            m.setflags(write=False)
            object.__setattr__(self, "measured_omega", m)
        w.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "omega", w)
        object.__setattr__(self, "response", r)
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "integrators", int(self.integrators))
        object.__setattr__(self, "unstable_poles", int(self.unstable_poles))

    @classmethod
    def from_variance(
        cls,
        omega: ArrayLike,
        response: ArrayLike,
        variance: ArrayLike,
        *,
        confidence: float = 0.95,
        integrators: int = 0,
        unstable_poles: int = 0,
        sample_time: float | None = None,
        name: str = "",
        measured_omega: ArrayLike | None = None,
    ) -> FrfPlant:
        """Build from per-line variances ``E|P_hat - P|^2`` (circular complex Gaussian error).

        The confidence disc of level ``p`` has radius ``sigma sqrt(-ln(1 - p))``.
        """
        if not (0.0 < confidence < 1.0):
            msg = f"confidence must lie in (0, 1), found {confidence!r}."
            raise ControlError(msg)
        var = np.asarray(variance, dtype=float).reshape(-1)
        if np.any(var < 0) or not np.all(np.isfinite(var)):
            msg = "variance must be finite and >= 0."
            raise ControlError(msg)
        radius = np.sqrt(var * -math.log1p(-confidence))
        return cls(
            np.asarray(omega, dtype=float),
            np.asarray(response, dtype=complex),
            radius,
            integrators=integrators,
            unstable_poles=unstable_poles,
            sample_time=sample_time,
            name=name,
            measured_omega=None if measured_omega is None else np.asarray(measured_omega,
                                                                          dtype=float),
        )


@dataclass(frozen=True)
class RegionProblem:
    """Plants, constraints and the fixed controller part of one H-infinity region problem.

    Parameters
    ----------
    plants : sequence of Plant or FrfPlant
        The plant set (eq. 46). A state-space :class:`Plant` with several signals is reduced to
        ``input_name -> output_name``.
    constraints : sequence of Constraint
        Inequalities (eq. 34) that must hold for every plant (intersection of the regions).
    fixed : Plant or callable or array_like or None
        Fixed part ``F`` of the controller (eq. 47): SISO state space, callable
        ``omega -> F (k,)`` (e.g. a discrete filter's ``F(e^{j omega T})``), or, when every plant
        is an :class:`FrfPlant` on one grid, the values on that grid; None means ``F = 1``.
    integrator_response : callable, optional
        ``omega -> I(omega)`` replacing ``1/(j omega)`` (e.g. :func:`tustin_integrator`); must
        have a pole at ``omega = 0`` and ``Im I < 0``.
    plant_names : sequence of str, optional
        Labels of the plants (default: ``FrfPlant.name``, ``metadata['name']`` or ``plant<k>``).
    robust : bool
        With FRF radii, require the constraints for every plant in the per-line confidence discs:
        exact worst case for S and CS, a sufficient bound for T and PS.
    omega_limits : (float, float), optional
        Frequency range [rad/s] of the model grids (default from the poles and zeros).
    points_per_decade, points_per_mode : int
        Density of the model grids (see the module docstring).
    ki_range : (float, float)
        Range of ``ki`` searched [same unit as ``kp`` per second]; default ``(0, inf)``.
    output_name, input_name : str
        Signals used from multi-signal plants.
    """

    plants: tuple[Plant | FrfPlant, ...]
    constraints: tuple[Constraint, ...]
    fixed: Plant | ResponseFunction | ComplexArray | None = None
    integrator_response: ResponseFunction | None = None
    plant_names: tuple[str, ...] = ()
    robust: bool = False
    omega_limits: tuple[float, float] | None = None
    points_per_decade: int = 80
    points_per_mode: int = 41
    ki_range: tuple[float, float] = (0.0, math.inf)
    output_name: str = "motor_velocity"
    input_name: str = "torque"

    def __post_init__(self) -> None:
        plants = tuple(self.plants)
        if not plants:
            msg = "RegionProblem needs at least one plant, found none."
            raise ControlError(msg)
        converted: list[Plant | FrfPlant] = []
        for k, plant in enumerate(plants):
            if isinstance(plant, FrfPlant):
                converted.append(plant)
            elif isinstance(plant, Plant):
                if plant.n_inputs != 1 or plant.n_outputs != 1:
                    try:
                        plant = plant.select(outputs=[self.output_name], inputs=[self.input_name])
                    except ValueError as err:
                        msg = (
                            f"plants[{k}] has no {self.input_name!r} -> {self.output_name!r} "
                            f"channel: {err}"
                        )
                        raise ControlError(msg) from err
                converted.append(plant)
            else:
                msg = (
                    f"plants[{k}] must be a Plant or an FrfPlant, found "
                    f"{type(plant).__name__!r}."
                )
                raise ControlError(msg)
        object.__setattr__(self, "plants", tuple(converted))
        constraints = tuple(self.constraints)
        if not constraints or not all(isinstance(c, Constraint) for c in constraints):
            msg = f"constraints must be a non-empty sequence of Constraint, found {constraints!r}."
            raise ControlError(msg)
        object.__setattr__(self, "constraints", constraints)
        if isinstance(self.fixed, Plant):
            _siso_plant(self.fixed, "The fixed controller part")
        elif self.fixed is not None and not callable(self.fixed):
            values = np.asarray(self.fixed, dtype=complex).reshape(-1)
            grids = {p.omega.size for p in converted if isinstance(p, FrfPlant)}
            if len(grids) != 1 or not all(isinstance(p, FrfPlant) for p in converted):
                msg = "fixed given as values needs every plant to be an FrfPlant on one grid."
                raise ControlError(msg)
            if values.size != grids.pop():
                msg = f"fixed holds {values.size} values, the FRF grids {converted[0].omega.size}."
                raise ControlError(msg)
            object.__setattr__(self, "fixed", values)
        if self.integrator_response is not None and not callable(self.integrator_response):
            msg = f"integrator_response must be callable, found {self.integrator_response!r}."
            raise ControlError(msg)
        names = tuple(self.plant_names)
        if names and len(names) != len(converted):
            msg = f"plant_names has {len(names)} entries for {len(converted)} plants: {names!r}."
            raise ControlError(msg)
        if not names:
            auto = []
            for k, plant in enumerate(converted):
                if isinstance(plant, FrfPlant) and plant.name:
                    auto.append(plant.name)
                elif isinstance(plant, Plant) and plant.metadata.get("name"):
                    auto.append(str(plant.metadata["name"]))
                else:
                    auto.append(f"plant{k}")
            names = tuple(auto)
        object.__setattr__(self, "plant_names", names)
        lo, hi = (float(v) for v in self.ki_range)
        if not (lo < hi) or math.isnan(lo) or math.isnan(hi):
            msg = f"ki_range must be an increasing pair, found {self.ki_range!r}."
            raise ControlError(msg)
        object.__setattr__(self, "ki_range", (lo, hi))
        if self.omega_limits is not None:
            a, b = (float(v) for v in self.omega_limits)
            if not (0 < a < b < math.inf):
                msg = (
                    "omega_limits must be 0 < low < high < inf rad/s, found "
                    f"{self.omega_limits!r}."
                )
                raise ControlError(msg)
            object.__setattr__(self, "omega_limits", (a, b))
        if int(self.points_per_decade) < 10 or int(self.points_per_mode) < 5:
            msg = (
                "points_per_decade must be >= 10 and points_per_mode >= 5, found "
                f"{self.points_per_decade!r} and {self.points_per_mode!r}."
            )
            raise ControlError(msg)
        if self.robust and not any(
            isinstance(p, FrfPlant) and p.radius is not None for p in converted
        ):
            msg = "robust=True needs at least one FrfPlant with a confidence radius."
            raise ControlError(msg)


# --------------------------------------------------------------------------------------------
# Result objects
# --------------------------------------------------------------------------------------------

Intervals = tuple[tuple[float, float], ...]


def _intervals_to_json(rows: Sequence[Intervals]) -> list[list[list[float | None]]]:
    return [[[_json_float(a), _json_float(b)] for a, b in row] for row in rows]


@dataclass(frozen=True)
class PlantRegion:
    """Admissible, stabilising ``ki`` intervals of one plant (all constraints) on a ``kp`` grid.

    Attributes
    ----------
    name : str
        Plant label.
    intervals : tuple
        One entry per ``kp`` grid value: tuple of open intervals ``(ki_low, ki_high)``.
    """

    name: str
    intervals: tuple[Intervals, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (infinite ends as None)."""
        return {"name": self.name, "intervals": _intervals_to_json(self.intervals)}


@dataclass(frozen=True)
class RegionResult:
    """The H-infinity region on a ``kp`` grid (Fig. 20): per plant and the intersection.

    Attributes
    ----------
    kp : ndarray
        ``kp`` grid, shape (n,).
    plants : tuple of PlantRegion
        Region of each plant (intersection over the constraints).
    intersection : tuple
        Per ``kp``: admissible ``ki`` intervals for all plants (the admissible set).
    constraints : tuple of str
        Constraint labels.
    gamma_scale : float
        Factor applied to every gamma (1 for the problem as posed).
    gain_margin_floor : float or None
        Upward gain-margin floor included in the region.
    n_frequencies : tuple of int
        Number of frequency samples per plant.
    """

    kp: FloatArray
    plants: tuple[PlantRegion, ...]
    intersection: tuple[Intervals, ...]
    constraints: tuple[str, ...]
    gamma_scale: float = 1.0
    gain_margin_floor: float | None = None
    n_frequencies: tuple[int, ...] = ()

    @property
    def is_empty(self) -> bool:
        """True if no grid ``kp`` has an admissible ``ki``."""
        return not any(self.intersection)

    def envelope(self, plant: int | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Lower and upper admissible ``ki`` per ``kp`` (NaN where empty), for plotting.

        Parameters
        ----------
        plant : int, optional
            Plant index; None for the intersection.

        Returns
        -------
        kp, ki_low, ki_high : ndarray
            Shapes (n,).
        """
        rows = self.intersection if plant is None else self.plants[plant].intervals
        low = np.array([min(a for a, _ in r) if r else np.nan for r in rows])
        high = np.array([max(b for _, b in r) if r else np.nan for r in rows])
        return np.asarray(self.kp), low, high

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (infinite ends as None)."""
        return {
            "kp": [float(v) for v in self.kp],
            "plants": [p.to_dict() for p in self.plants],
            "intersection": _intervals_to_json(self.intersection),
            "constraints": list(self.constraints),
            "gamma_scale": self.gamma_scale,
            "gain_margin_floor": self.gain_margin_floor,
            "n_frequencies": list(self.n_frequencies),
            "empty": self.is_empty,
        }


@dataclass(frozen=True)
class ActiveConstraint:
    """A plant/constraint pair whose ``max |W S_*| / gamma`` at a point is close to 1.

    Attributes
    ----------
    plant, constraint : str
        Labels.
    frequency : float
        Frequency of the peak [rad/s].
    ratio : float
        ``max_omega |W S_*| / gamma`` on the (refined) grid.
    """

    plant: str
    constraint: str
    frequency: float
    ratio: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "plant": self.plant,
            "constraint": self.constraint,
            "frequency": self.frequency,
            "ratio": self.ratio,
        }


@dataclass(frozen=True)
class InfeasibilityReport:
    """Why the region is empty and how far the gammas would have to be relaxed.

    Attributes
    ----------
    best_gamma_scale : float
        Smallest factor ``tau`` for which all constraints with ``tau * gamma`` have a
        stabilising solution (bisection on ``tau``, relative accuracy ~1e-5); ``inf`` (and the
        best point NaN) when the gain-margin floor, which no ``tau`` relaxes, empties it.
    best_gammas : tuple of float
        ``tau * gamma`` per constraint (the best achievable gamma for a single constraint).
    best_kp, best_ki : float
        Controller achieving ``best_gamma_scale``.
    emptying_plant, emptying_constraint : str
        The plant/constraint pair that empties the region: the one whose forbidden set closes
        the last admissible point (an individually empty pair if there is one).
    limiting : tuple of ActiveConstraint
        Pairs bounding the last admissible point at ``best_gamma_scale`` (ratio = 1).
    individually_empty : tuple of (str, str)
        Plant/constraint pairs whose own region is empty at the posed gammas: each constraint
        alone, and the gain-margin floor alone as the constraint ``'gain_margin'``.
    """

    best_gamma_scale: float
    best_gammas: tuple[float, ...]
    best_kp: float
    best_ki: float
    emptying_plant: str
    emptying_constraint: str
    limiting: tuple[ActiveConstraint, ...]
    individually_empty: tuple[tuple[str, str], ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form."""
        return {
            "best_gamma_scale": _json_float(self.best_gamma_scale),
            "best_gammas": [_json_float(g) for g in self.best_gammas],
            "best_kp": _json_float(self.best_kp),
            "best_ki": _json_float(self.best_ki),
            "emptying_plant": self.emptying_plant,
            "emptying_constraint": self.emptying_constraint,
            "limiting": [a.to_dict() for a in self.limiting],
            "individually_empty": [list(p) for p in self.individually_empty],
        }


@dataclass(frozen=True)
class Optimum:
    """The chosen point of the region (eq. 35 for ``criterion='max_ki'``).

    Attributes
    ----------
    kp, ki : float
        PI gains (for an empty region: the point achieving the best gamma scale).
    feasible : bool
        False if the region is empty.
    criterion : str
        ``'max_ki'``, ``'max_ki_gain_margin'`` or ``'center'``.
    binding_plant, binding_constraint : str
        Pair that bounds the optimum (for max ki: the forbidden interval just above it).
    binding_frequency : float
        Frequency of the binding sample [rad/s] (NaN for a ki_range bound).
    active : tuple of ActiveConstraint
        Pairs with ``max |W S_*| / gamma >= 1 - 1e-3`` at the optimum.
    distance : float
        For ``'center'``: distance to the region boundary in the scaled plane (kp and ki divided
        by the region's extents); NaN otherwise.
    gain_margin_floor : float or None
        Upward gain-margin floor used.
    kp_range : (float, float)
        ``kp`` interval searched.
    refinements : int
        Frequency-refinement rounds performed.
    n_frequencies : tuple of int
        Final number of frequency samples per plant.
    infeasibility : InfeasibilityReport or None
        Present when ``feasible`` is False.
    """

    kp: float
    ki: float
    feasible: bool
    criterion: str
    binding_plant: str
    binding_constraint: str
    binding_frequency: float
    active: tuple[ActiveConstraint, ...] = ()
    distance: float = math.nan
    gain_margin_floor: float | None = None
    kp_range: tuple[float, float] = (math.nan, math.nan)
    refinements: int = 0
    n_frequencies: tuple[int, ...] = ()
    infeasibility: InfeasibilityReport | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (NaN as None)."""
        return {
            "kp": _json_float(self.kp),
            "ki": _json_float(self.ki),
            "feasible": self.feasible,
            "criterion": self.criterion,
            "binding_plant": self.binding_plant,
            "binding_constraint": self.binding_constraint,
            "binding_frequency": _json_float(self.binding_frequency),
            "active": [a.to_dict() for a in self.active],
            "distance": _json_float(self.distance),
            "gain_margin_floor": self.gain_margin_floor,
            "kp_range": [_json_float(v) for v in self.kp_range],
            "refinements": self.refinements,
            "n_frequencies": list(self.n_frequencies),
            "infeasibility": None if self.infeasibility is None else self.infeasibility.to_dict(),
        }


# --------------------------------------------------------------------------------------------
# Preparation: frequency samples and stability engines per plant
# --------------------------------------------------------------------------------------------


def _transmission_zeros(plant: Plant) -> ComplexArray:
    n = plant.n_states
    if n == 0:
        return np.zeros(0, dtype=complex)
    top = np.hstack([plant.A, plant.B])
    bottom = np.hstack([plant.C, plant.D])
    pencil_a = np.vstack([top, bottom])
    pencil_b = np.zeros_like(pencil_a)
    pencil_b[:n, :n] = np.eye(n)
    with np.errstate(all="ignore"):
        values = scipy.linalg.eigvals(pencil_a, pencil_b)
    values = values[np.isfinite(values)]
    return values[np.abs(values) < 1e12]


def _features(plants: Sequence[Plant]) -> ComplexArray:
    parts = []
    for plant in plants:
        parts.append(np.linalg.eigvals(plant.A) if plant.n_states else np.zeros(0))
        parts.append(_transmission_zeros(plant))
    return np.concatenate(parts) if parts else np.zeros(0, dtype=complex)


def _model_grid(
    features: ComplexArray,
    limits: tuple[float, float] | None,
    points_per_decade: int,
    points_per_mode: int,
) -> FloatArray:
    """Background log grid plus sinh-spaced clusters around lightly damped poles and zeros."""
    mags = np.abs(features)
    nonzero = mags[mags > 1e-9]
    if limits is None:
        lo = float(np.min(nonzero)) / 100.0 if nonzero.size else 1e-2
        hi = float(np.max(nonzero)) * 20.0 if nonzero.size else 1e4
    else:
        lo, hi = limits
    n_bg = max(int(math.ceil(points_per_decade * math.log10(hi / lo))), 2)
    parts = [np.logspace(math.log10(lo), math.log10(hi), n_bg)]
    u = np.linspace(-1.0, 1.0, points_per_mode)
    spread = 12.0 * np.sinh(3.0 * u) / math.sinh(3.0)
    for lam in features:
        w = abs(lam)
        if w <= 1e-9:
            continue
        zeta = -lam.real / w
        if abs(zeta) < 0.5:
            z = max(abs(zeta), 1e-4)
            parts.append(w * (1.0 + z * spread))
    grid = np.concatenate(parts)
    grid = np.unique(grid[(grid >= lo) & (grid <= hi)])
    keep = np.concatenate([[True], np.diff(grid) > 1e-12 * grid[1:]])
    return grid[keep]


@dataclass
class _Stability:
    """Stability engine of one plant: closed-loop poles or the Nyquist criterion."""

    method: str
    # poles method: series G = F P as state space
    ag: FloatArray | None = None
    bg: FloatArray | None = None
    cg: FloatArray | None = None
    dg: float = 0.0
    # nyquist method
    omega: FloatArray | None = None
    ptilde: ComplexArray | None = None
    integ: ComplexArray | None = None
    n_integrators: int = 0
    n_unstable: int = 0
    discrete: bool = False

    def stable(self, kp: FloatArray, ki: FloatArray) -> NDArray[np.bool_]:
        """Internal stability at gain pairs ``(kp, ki)`` (N,) -> bool (N,)."""
        kp = np.atleast_1d(np.asarray(kp, dtype=float))
        ki = np.atleast_1d(np.asarray(ki, dtype=float))
        if kp.size == 0:
            return np.zeros(0, dtype=bool)
        if self.method == "poles":
            return self._stable_poles(kp, ki)
        return self._stable_nyquist(kp, ki)

    def _stable_poles(self, kp: FloatArray, ki: FloatArray) -> NDArray[np.bool_]:
        ag, bg, cg, dg = self.ag, self.bg, self.cg, self.dg
        assert ag is not None and bg is not None and cg is not None
        n = ag.shape[0]
        out = np.zeros(kp.size, dtype=bool)
        denom = 1.0 + kp * dg
        ok = np.abs(denom) > 1e-12
        h = np.where(ok, 1.0 / np.where(ok, denom, 1.0), 0.0)
        bc = np.outer(bg, cg)  # (n, n)
        with_pi = ki != 0
        for mask, size in ((with_pi & ok, n + 1), (~with_pi & ok, n)):
            idx = np.flatnonzero(mask)
            if idx.size == 0:
                continue
            mats = np.zeros((idx.size, size, size))
            hk = h[idx] * kp[idx]
            mats[:, :n, :n] = ag[None] - hk[:, None, None] * bc[None]
            if size == n + 1:
                hi = h[idx] * ki[idx]
                mats[:, :n, n] = hi[:, None] * bg[None]
                mats[:, n, :n] = -cg[None] * (1.0 - dg * hk)[:, None]
                mats[:, n, n] = -dg * hi
            for start in range(0, idx.size, 512):
                sub = mats[start : start + 512]
                eig = np.linalg.eigvals(sub)
                out[idx[start : start + 512]] = np.max(eig.real, axis=1) < 0.0
        return out

    def _stable_nyquist(self, kp: FloatArray, ki: FloatArray) -> NDArray[np.bool_]:
        assert self.ptilde is not None and self.integ is not None
        out = np.zeros(kp.size, dtype=bool)
        for start in range(0, kp.size, 64):
            k1 = kp[start : start + 64, None]
            k2 = ki[start : start + 64, None]
            loop = (k1 + k2 * self.integ[None, :]) * self.ptilde[None, :]
            one = 1.0 + loop
            phase = np.unwrap(np.angle(one), axis=1)
            nu = self.n_integrators + (k2[:, 0] != 0).astype(int)
            # start: the integrators dominate, arg(1 + L) -> arg K - nu pi/2, arg K in {0, pi}
            base = -nu * (math.pi / 2)
            start_phase = base + np.round((phase[:, 0] - base) / math.pi) * math.pi
            if self.discrete:
                end_phase = np.round(phase[:, -1] / math.pi) * math.pi
                reliable = np.ones(k1.shape[0], dtype=bool)
            else:
                end_phase = np.round(phase[:, -1] / (2 * math.pi)) * (2 * math.pi)
                reliable = np.abs(loop[:, -1]) < 1.0
            delta = end_phase - start_phase
            z = self.n_unstable - delta / math.pi + nu / 2.0
            zi = np.round(z)
            near_zero = np.min(np.abs(one), axis=1) > 1e-12
            out[start : start + 64] = (zi == 0) & reliable & near_zero
        return out


class _SisoResponse:
    """Fast ``C (j omega I - A)^-1 B + D`` of a SISO plant from one eigendecomposition.

    ``G(j omega) = D + sum_i r_i / (j omega - lambda_i)`` with residues from ``A = V L V^-1``;
    used when a spot check against :meth:`Plant.frequency_response` (Hessenberg solves) at every
    natural frequency agrees to 1e-7 relative, otherwise the plant's own method is used.
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.modal = False
        if plant.n_states == 0:
            return
        lam, vec = np.linalg.eig(plant.A)
        if np.linalg.cond(vec) > 1e8:
            return
        self.lam = lam
        self.res = (plant.C @ vec)[0] * np.linalg.solve(vec, plant.B[:, 0])
        self.d = complex(plant.D[0, 0])
        mags = np.abs(lam)
        probe = np.concatenate([mags[mags > 0] * 1.003, [1.0, 1e3]])
        exact = plant.frequency_response(probe)[0, 0]
        self.modal = True
        approx = self(probe)
        err = np.max(np.abs(approx - exact) / np.maximum(np.abs(exact), 1e-300))
        self.modal = bool(err < 1e-7)

    def __call__(self, omega: FloatArray) -> ComplexArray:
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        if not self.modal:
            return self.plant.frequency_response(omega)[0, 0]
        out = np.full(omega.size, self.d, dtype=complex)
        for start in range(0, omega.size, 4096):
            s = 1j * omega[start : start + 4096]
            out[start : start + 4096] += np.sum(
                self.res[None, :] / (s[:, None] - self.lam[None, :]), axis=1
            )
        return out


def _minimal(plant: Plant) -> Plant:
    """Controllable and observable part of a SISO plant (SLICOT TB01PD via python-control).

    Hidden modes (e.g. the motor angle, unobservable from the velocity output) cannot be moved
    by feedback and do not enter S, T, PS, CS; they are removed before the closed-loop poles
    are checked. The reduction is kept only if the frequency response is unchanged (1e-6).
    """
    if plant.n_states == 0:
        return plant
    try:
        reduced = control.minreal(control.ss(plant.A, plant.B, plant.C, plant.D), verbose=False)
    except (ValueError, np.linalg.LinAlgError, ImportError):  # pragma: no cover - slycot missing
        return plant
    if reduced.nstates >= plant.n_states:
        return plant
    candidate = Plant(reduced.A, reduced.B, reduced.C, reduced.D)
    mags = np.abs(np.linalg.eigvals(plant.A))
    probe = np.concatenate([mags[mags > 0] * 1.01, [1e-2, 1.0, 1e2, 1e4]])
    a = plant.frequency_response(probe)[0, 0]
    b = candidate.frequency_response(probe)[0, 0]
    if np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-300)) > 1e-6:
        return plant
    return candidate


def _series_state_space(plant: Plant, fixed: Plant | None) -> tuple[FloatArray, ...]:
    """State space of ``G = F P`` (F first): matrices (n,n), (n,), (n,), scalar."""
    ap, bp, cp, dp = plant.A, plant.B[:, 0], plant.C[0], float(plant.D[0, 0])
    if fixed is None:
        return ap, bp, cp, np.float64(dp)
    af, bf, cf, df = fixed.A, fixed.B[:, 0], fixed.C[0], float(fixed.D[0, 0])
    n_p, n_f = ap.shape[0], af.shape[0]
    a = np.zeros((n_p + n_f, n_p + n_f))
    a[:n_p, :n_p] = ap
    a[:n_p, n_p:] = np.outer(bp, cf)
    a[n_p:, n_p:] = af
    b = np.concatenate([bp * df, bf])
    c = np.concatenate([cp, dp * cf])
    return a, b, c, np.float64(dp * df)


@dataclass
class _Sampled:
    """Frequency samples of one plant and everything the line computation needs."""

    name: str
    omega: FloatArray
    p: ComplexArray
    f: ComplexArray
    integ: ComplexArray
    w: list[ComplexArray]  # per constraint W(j omega)
    radius: FloatArray
    stability: _Stability
    refinable: bool
    evaluator: Callable[[FloatArray], tuple[ComplexArray, ...]] | None = None

    @property
    def ptilde(self) -> ComplexArray:
        return self.f * self.p


class _Prepared:
    """Problem data sampled on the frequency grids."""

    def __init__(self, problem: RegionProblem) -> None:
        self.problem = problem
        self.constraints = problem.constraints
        self.plants: list[_Sampled] = []
        fixed = problem.fixed
        fixed_plant = fixed if isinstance(fixed, Plant) else None
        integ_fn = problem.integrator_response
        for k, plant in enumerate(problem.plants):
            name = problem.plant_names[k]
            if isinstance(plant, FrfPlant):
                omega = plant.omega
                p = plant.response
                radius = plant.radius if plant.radius is not None else np.zeros(omega.size)
                evaluator = None
            else:
                plant = _minimal(plant)
                feats = [plant]
                if fixed_plant is not None:
                    feats.append(fixed_plant)
                feats.extend(c.weight for c in problem.constraints if isinstance(c.weight, Plant))
                omega = _model_grid(
                    _features(feats),
                    problem.omega_limits,
                    int(problem.points_per_decade),
                    int(problem.points_per_mode),
                )
                response = _SisoResponse(plant)
                p = response(omega)
                radius = np.zeros(omega.size)
                evaluator = self._make_evaluator(response)
            f, integ, w = self._controller_parts(omega)
            if not problem.robust:
                radius = np.zeros(omega.size)
            stability = self._stability(plant, omega, p * f, integ, fixed_plant, integ_fn)
            self.plants.append(
                _Sampled(
                    name=name,
                    omega=np.asarray(omega, dtype=float),
                    p=np.asarray(p, dtype=complex),
                    f=f,
                    integ=integ,
                    w=w,
                    radius=np.asarray(radius, dtype=float),
                    stability=stability,
                    refinable=evaluator is not None,
                    evaluator=evaluator,
                )
            )

    def _controller_parts(self, omega: FloatArray) -> tuple[ComplexArray, ComplexArray, list]:
        problem = self.problem
        fixed = problem.fixed
        if fixed is None:
            f = np.ones(omega.size, dtype=complex)
        elif isinstance(fixed, Plant) or callable(fixed):
            f = _evaluate(fixed, omega, "The fixed controller part")
        else:
            f = np.asarray(fixed, dtype=complex)
        if problem.integrator_response is None:
            integ = 1.0 / (1j * omega)
        else:
            integ = _evaluate(problem.integrator_response, omega, "integrator_response")
        w = [c.weight_response(omega) for c in problem.constraints]
        return f, integ, w

    def _make_evaluator(
        self, response: _SisoResponse
    ) -> Callable[[FloatArray], tuple[ComplexArray, ...]]:
        def evaluate(omega: FloatArray) -> tuple[ComplexArray, ...]:
            omega = np.atleast_1d(np.asarray(omega, dtype=float))
            p = response(omega)
            f, integ, w = self._controller_parts(omega)
            return p, f, integ, w

        return evaluate

    def _stability(
        self,
        plant: Plant | FrfPlant,
        omega: FloatArray,
        ptilde: ComplexArray,
        integ: ComplexArray,
        fixed_plant: Plant | None,
        integ_fn: ResponseFunction | None,
    ) -> _Stability:
        problem = self.problem
        if isinstance(plant, Plant):
            fixed_ok = problem.fixed is None or fixed_plant is not None
            visible = plant  # already reduced to its minimal part
            if fixed_ok and integ_fn is None:
                a, b, c, d = _series_state_space(visible, fixed_plant)
                return _Stability("poles", ag=a, bg=b, cg=c, dg=float(d))
            # Nyquist on an extended model grid (callable F or a custom integrator)
            eig = np.linalg.eigvals(visible.A) if visible.n_states else np.zeros(0)
            scale = max(1.0, float(np.max(np.abs(eig)))) if eig.size else 1.0
            n_int = int(np.sum(np.abs(eig) < 1e-9 * scale))
            n_unst = int(np.sum(eig.real > 1e-9 * scale))
            if fixed_plant is not None:
                eig_f = np.linalg.eigvals(fixed_plant.A)
                n_unst += int(np.sum(eig_f.real > 1e-12))
            lo, hi = omega[0], omega[-1]
            ext = np.concatenate(
                [np.logspace(math.log10(lo) - 3, math.log10(lo), 40)[:-1], omega,
                 np.logspace(math.log10(hi), math.log10(hi) + 2, 40)[1:]]
            )
            p_ext = plant.frequency_response(ext)[0, 0]
            f_ext, integ_ext, _ = self._controller_parts(ext)
            return _Stability(
                "nyquist",
                omega=ext,
                ptilde=p_ext * f_ext,
                integ=integ_ext,
                n_integrators=n_int,
                n_unstable=n_unst,
            )
        return _Stability(
            "nyquist",
            omega=omega,
            ptilde=ptilde,
            integ=integ,
            n_integrators=plant.integrators,
            n_unstable=plant.unstable_poles,
            discrete=plant.sample_time is not None,
        )

    def insert(self, k: int, new_omega: FloatArray) -> None:
        """Insert frequencies into the grid of plant ``k`` (models only)."""
        sp = self.plants[k]
        assert sp.evaluator is not None
        new_omega = np.atleast_1d(np.asarray(new_omega, dtype=float))
        near = np.min(np.abs(sp.omega[None, :] - new_omega[:, None]), axis=1)
        new_omega = new_omega[near > 1e-12 * new_omega]
        if new_omega.size == 0:
            return
        p, f, integ, w = sp.evaluator(new_omega)
        omega = np.concatenate([sp.omega, new_omega])
        order = np.argsort(omega)
        sp.omega = omega[order]
        sp.p = np.concatenate([sp.p, p])[order]
        sp.f = np.concatenate([sp.f, f])[order]
        sp.integ = np.concatenate([sp.integ, integ])[order]
        sp.w = [np.concatenate([a, b])[order] for a, b in zip(sp.w, w, strict=True)]
        sp.radius = np.concatenate([sp.radius, np.zeros(new_omega.size)])[order]


# --------------------------------------------------------------------------------------------
# Per-line forbidden intervals
# --------------------------------------------------------------------------------------------


def _kind_coefficients(
    kind: str, w_abs: FloatArray, p: ComplexArray, f: ComplexArray, radius: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(b0, b1, c1)`` with ``b = b0 + b1/gamma``, ``c = c1/gamma`` of condition (*).

    Violation of ``|W S_*| < gamma`` at one frequency is ``|1 + z P~| <= b |z| + c`` with
    (nominal, ``r = 0``; robust with ``|P - P_hat| <= r``):

    * S:  ``b = |F| r``, ``c = |W| / gamma``  (exact worst case);
    * CS: ``b = |F| (r + |W| / gamma)``, ``c = 0``  (exact worst case);
    * T:  ``b = |F| (|W| (|P| + r) / gamma + r)``, ``c = 0``  (sufficient for r > 0);
    * PS: ``b = |F| r``, ``c = |W| (|P| + r) / gamma``  (sufficient for r > 0).
    """
    fa = np.abs(f)
    pa = np.abs(p)
    if kind == "S":
        return fa * radius, np.zeros_like(fa), w_abs
    if kind == "CS":
        return fa * radius, fa * w_abs, np.zeros_like(fa)
    if kind == "T":
        return fa * radius, fa * w_abs * (pa + radius), np.zeros_like(fa)
    return fa * radius, np.zeros_like(fa), w_abs * (pa + radius)


def _quadratic_slots(
    a2: FloatArray, a1: FloatArray, a0: FloatArray, scale2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Intervals of ``t`` with ``a2 t^2 + a1 t + a0 <= 0``; empty slots are ``(-inf, -inf)``.

    Inputs of shape (L, K); returns lo, hi of shape (L, K, 1) when every ``a2 > 0`` (discs:
    one bounded interval or none), else (L, K, 2) (complements of intervals, half-lines).
    """
    disc = a1 * a1 - 4.0 * a2 * a0
    sq = np.sqrt(np.maximum(disc, 0.0))
    qq = -0.5 * (a1 + np.where(a1 >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = qq / a2
        r2 = np.where(qq != 0, a0 / qq, 0.0)
    rl = np.minimum(r1, r2)
    rh = np.maximum(r1, r2)
    tiny = np.abs(a2) <= 1e-13 * scale2
    pos = (a2 > 0) & ~tiny
    if np.all(pos):
        hit = disc >= 0
        lo = np.where(hit, rl, -np.inf)[..., None]
        hi = np.where(hit, rh, -np.inf)[..., None]
        return lo, hi
    shape = a2.shape
    lo = np.full(shape + (2,), -np.inf)
    hi = np.full(shape + (2,), -np.inf)
    first = pos & (disc >= 0)
    lo[..., 0] = np.where(first, rl, -np.inf)
    hi[..., 0] = np.where(first, rh, -np.inf)
    neg = (a2 < 0) & ~tiny
    neg_two = neg & (disc > 0)
    neg_all = neg & (disc <= 0)
    hi[..., 0] = np.where(neg_two, rl, hi[..., 0])
    lo[..., 1] = np.where(neg_two, rh, lo[..., 1])
    hi[..., 1] = np.where(neg_two, np.inf, hi[..., 1])
    hi[..., 0] = np.where(neg_all, np.inf, hi[..., 0])
    # linear: a1 t + a0 <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        root = -a0 / a1
    lin_up = tiny & (a1 > 0)
    lin_down = tiny & (a1 < 0)
    lin_all = tiny & (a1 == 0) & (a0 <= 0)
    hi[..., 0] = np.where(lin_up, root, hi[..., 0])
    lo[..., 0] = np.where(lin_down, root, lo[..., 0])
    hi[..., 0] = np.where(lin_down | lin_all, np.inf, hi[..., 0])
    return lo, hi


def _quartic_slots(
    e0: ComplexArray,
    e1: ComplexArray,
    z0: ComplexArray,
    d: ComplexArray,
    b: FloatArray,
    c: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Intervals of ``t`` with ``|e0 + t e1| - b |z0 + t d| - c <= 0`` (robust S/PS), 5 slots.

    The boundary satisfies ``(Qe - b^2 Qz - c^2)^2 = 4 b^2 c^2 Qz`` (a quartic in ``t``); the sign
    of the unsquared function is tested between its real roots. Inputs are 1-D of equal length.
    """
    n = e0.size
    qe2 = np.abs(e1) ** 2
    qe1 = 2.0 * np.real(np.conj(e1) * e0)
    qe0 = np.abs(e0) ** 2
    qz2 = np.abs(d) ** 2
    qz1 = 2.0 * np.real(np.conj(d) * z0)
    qz0 = np.abs(z0) ** 2
    b2, c2 = b * b, c * c
    g2 = qe2 - b2 * qz2
    g1 = qe1 - b2 * qz1
    g0 = qe0 - b2 * qz0 - c2
    k4 = 4.0 * b2 * c2
    coef = np.stack(
        [
            g2 * g2,
            2.0 * g2 * g1,
            g1 * g1 + 2.0 * g2 * g0 - k4 * qz2,
            2.0 * g1 * g0 - k4 * qz1,
            g0 * g0 - k4 * qz0,
        ],
        axis=1,
    )  # (n, 5), highest power first
    roots = np.full((n, 4), np.nan)
    # natural scale of t at this sample (where |e0| ~ |t e1|), for conditioning and the test
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.sqrt(np.maximum(qe0, 1e-300) / np.maximum(qe2, 1e-300))
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    scaled = coef * scale[:, None] ** np.arange(4, -1, -1)[None, :]
    big = np.max(np.abs(scaled), axis=1)
    regular = np.abs(scaled[:, 0]) > 1e-10 * big
    idx = np.flatnonzero(regular)
    if idx.size:
        mon = scaled[idx] / scaled[idx, :1]
        comp = np.zeros((idx.size, 4, 4))
        comp[:, 0, :] = -mon[:, 1:]
        comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
        eig = np.linalg.eigvals(comp)
        real = np.abs(eig.imag) <= 1e-6 * np.maximum(np.abs(eig), 1.0)
        roots[idx] = np.where(real, eig.real, np.nan) * scale[idx, None]
    for i in np.flatnonzero(~regular & (big > 0)):
        r = np.roots(scaled[i] / big[i])
        r = r[np.abs(r.imag) <= 1e-6 * np.maximum(np.abs(r), 1.0)].real * scale[i]
        roots[i, : min(r.size, 4)] = r[:4]
    roots = np.sort(roots, axis=1)  # NaN last
    count = np.sum(np.isfinite(roots), axis=1)
    lo = np.full((n, 5), -np.inf)
    hi = np.full((n, 5), -np.inf)

    def fval(t: FloatArray) -> FloatArray:
        return np.abs(e0[:, None] + t * e1[:, None]) - b[:, None] * np.abs(
            z0[:, None] + t * d[:, None]
        ) - c[:, None]

    with np.errstate(invalid="ignore"):
        _quartic_segments(roots, count, lo, hi, fval)
    return lo, hi


def _quartic_segments(
    roots: FloatArray,
    count: NDArray[np.int64],
    lo: FloatArray,
    hi: FloatArray,
    fval: Callable[[FloatArray], FloatArray],
) -> None:
    """Mark the violating segments between consecutive real roots (in place)."""
    n = roots.shape[0]
    for seg in range(5):
        # segment seg lies between root seg-1 and root seg (with -inf, +inf at the ends)
        left = roots[:, seg - 1] if seg > 0 else np.full(n, -np.inf)
        right = roots[:, seg] if seg < 4 else np.full(n, np.inf)
        left = np.where(seg - 1 < count, left, np.nan) if seg > 0 else left
        right = np.where(seg < count, right, np.inf)
        valid = (seg == 0) | (seg <= count)
        finite_l, finite_r = np.isfinite(left), np.isfinite(right)
        mid = np.where(
            finite_l & finite_r,
            0.5 * (left + right),
            np.where(
                finite_r,
                right - 1.0 - np.abs(right),
                np.where(finite_l, left + 1.0 + np.abs(left), 0.0),
            ),
        )
        viol = valid & (fval(mid[:, None])[:, 0] <= 0)
        lo[:, seg] = np.where(viol, left, -np.inf)
        hi[:, seg] = np.where(viol, right, -np.inf)


@dataclass
class _Gaps:
    """Admissible intervals of one plant on one line, with the sources of their ends."""

    lo: FloatArray
    hi: FloatArray
    src_lo: NDArray[np.int64]  # slot column or -1 (ki_range bound)
    src_hi: NDArray[np.int64]

    def take(self, idx: list[int]) -> _Gaps:
        """The intervals at positions ``idx``."""
        return _Gaps(self.lo[idx], self.hi[idx], self.src_lo[idx], self.src_hi[idx])


def _complement(
    lo: FloatArray, hi: FloatArray, a: float, b: float
) -> list[_Gaps]:
    """Complement within ``(a, b)`` of the union of intervals ``[lo, hi]`` per row (L, N)."""
    n_rows, n = lo.shape
    order = np.argsort(lo, axis=1, kind="stable")
    lo_s = np.take_along_axis(lo, order, axis=1)
    hi_s = np.take_along_axis(hi, order, axis=1)
    runmax = np.maximum.accumulate(hi_s, axis=1)
    positions = np.broadcast_to(np.arange(n), (n_rows, n))
    arg = np.maximum.accumulate(np.where(hi_s >= runmax, positions, -1), axis=1)
    prev = np.concatenate([np.full((n_rows, 1), -np.inf), runmax], axis=1)  # (L, N+1)
    prev_arg = np.concatenate([np.full((n_rows, 1), -1), arg], axis=1)
    nxt = np.concatenate([lo_s, np.full((n_rows, 1), np.inf)], axis=1)
    nxt_arg = np.concatenate([positions, np.full((n_rows, 1), -1)], axis=1)
    g_lo = np.maximum(prev, a)
    g_hi = np.minimum(nxt, b)
    with np.errstate(invalid="ignore"):
        width_tol = 1e-12 * np.maximum(1.0, np.abs(np.where(np.isfinite(g_hi), g_hi, g_lo)))
        valid = (g_hi - g_lo > width_tol) & (nxt > prev)
    out = []
    for r in range(n_rows):
        cols = np.flatnonzero(valid[r])
        src_lo = np.where(
            (prev[r, cols] >= a) & (prev_arg[r, cols] >= 0),
            order[r, np.maximum(prev_arg[r, cols], 0)],
            -1,
        )
        src_hi = np.where(
            (nxt[r, cols] <= b) & (nxt_arg[r, cols] >= 0),
            order[r, np.maximum(nxt_arg[r, cols], 0)],
            -1,
        )
        out.append(_Gaps(g_lo[r, cols], g_hi[r, cols], src_lo, src_hi))
    return out


@dataclass
class _LineResult:
    """Per line: stable gaps of every plant and of the intersection, with end sources."""

    plants: list[list[_Gaps]]  # [plant][line]
    inter: list[list[tuple[float, float, tuple[int, int], tuple[int, int]]]]  # [line]
    sources: list[tuple[NDArray[np.int64], NDArray[np.int64]]]  # per plant: (constraint, sample)


class _Lines:
    """Evaluation of the admissible ``ki`` sets on lines ``kp = const``."""

    def __init__(self, prep: _Prepared) -> None:
        self.prep = prep
        # line geometry per (plant, kp values): reused across gamma-scale bisection steps
        self._cache: dict[tuple, tuple] = {}

    def plant_slots(
        self,
        k: int,
        kp: FloatArray,
        tau: FloatArray,
        constraint_mask: Sequence[bool] | None,
        gm: float | None,
        ki_zero_line: bool = False,
    ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64]]:
        """Forbidden slots of plant ``k`` on the lines: lo, hi (L, N) and sources (N,)."""
        sp = self.prep.plants[k]
        ptilde = sp.ptilde
        n_k = sp.omega.size
        if ki_zero_line:
            # the line ki = 0, parametrised by t = kp: z = t
            z0 = np.zeros((1, 1), dtype=complex)
            d = np.ones((1, n_k), dtype=complex)
            tau_col = np.asarray(tau, dtype=float).reshape(-1)[:1].reshape(1, 1)
        else:
            z0 = kp[:, None].astype(complex)
            d = sp.integ[None, :]
            tau_col = np.broadcast_to(np.asarray(tau, dtype=float), (kp.size,)).reshape(-1, 1)
        rows = z0.shape[0]
        shape = (rows, n_k)
        key = (k, ki_zero_line, id(sp.omega), n_k, kp.tobytes())
        cached = self._cache.get(key)
        if cached is None:
            e0 = np.broadcast_to(1.0 + z0 * ptilde[None, :], shape)
            e1 = np.broadcast_to(d * ptilde[None, :], shape)
            z0b = np.broadcast_to(z0, shape)
            db = np.broadcast_to(d, shape)
            cached = (
                e0, e1, z0b, db,
                np.abs(e1) ** 2, 2.0 * np.real(np.conj(e1) * e0), np.abs(e0) ** 2,
                np.abs(db) ** 2, 2.0 * np.real(np.conj(db) * z0b), np.abs(z0b) ** 2,
            )
            if len(self._cache) > 4 * len(self.prep.plants):
                self._cache.clear()
            self._cache[key] = cached
        e0, e1, z0b, db, qe2, qe1, qe0, qz2, qz1, qz0 = cached
        los, his, src_c, src_s = [], [], [], []
        k_idx = np.arange(n_k)
        for ci, con in enumerate(self.prep.constraints):
            if constraint_mask is not None and not constraint_mask[ci]:
                continue
            b0, b1, c1 = _kind_coefficients(con.kind, np.abs(sp.w[ci]), sp.p, sp.f, sp.radius)
            gamma = con.gamma * tau_col  # (rows, 1)
            b = np.broadcast_to(b0[None, :] + b1[None, :] / gamma, shape)
            c = np.broadcast_to(c1[None, :] / gamma, shape)
            b2 = b * b
            lo, hi = _quadratic_slots(
                qe2 - b2 * qz2, qe1 - b2 * qz1, qe0 - b2 * qz0 - c * c, qe2 + b2 * qz2
            )
            quart = (b > 0) & (c > 0)
            if np.any(quart):
                lo, hi = self._robust_slots(lo, hi, quart, ptilde, e0, e1, z0b, db, b, c)
            nslot = lo.shape[2]
            los.append(lo.reshape(rows, -1))
            his.append(hi.reshape(rows, -1))
            src_c.append(np.full(n_k * nslot, ci))
            src_s.append(np.repeat(k_idx, nslot))
        if gm is not None and not ki_zero_line:
            glo, ghi = self._gain_margin_slots(sp, kp, gm)
            los.append(glo)
            his.append(ghi)
            src_c.append(np.full(glo.shape[1], _GM))
            src_s.append(np.arange(glo.shape[1]))
        if not los:
            empty = np.full((rows, 1), -np.inf)
            return empty, empty, np.array([_BOUND]), np.array([0])
        return (
            np.concatenate(los, axis=1),
            np.concatenate(his, axis=1),
            np.concatenate(src_c),
            np.concatenate(src_s),
        )

    @staticmethod
    def _robust_slots(
        lo: FloatArray,
        hi: FloatArray,
        quart: NDArray[np.bool_],
        ptilde: ComplexArray,
        e0: ComplexArray,
        e1: ComplexArray,
        z0: ComplexArray,
        d: ComplexArray,
        b: FloatArray,
        c: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """Exact slots of ``|1 + z P~| <= b |z| + c`` (b, c > 0) where needed, discs elsewhere.

        The violation set lies between the discs ``|z - q| <= R_in`` and ``|z - q| <= R_out``
        (``q = -1/P~``, ``R = (c + b|q|) / (|P~| +- b)``). Samples whose outer interval on a line
        lies inside the union of the inner intervals cannot change the union and keep their
        inner interval; the others get the exact intervals from the quartic.
        """
        shape = quart.shape
        qe2 = np.abs(e1) ** 2
        qe1 = 2.0 * np.real(np.conj(e1) * e0)
        qe0 = np.abs(e0) ** 2
        pa = np.broadcast_to(np.abs(ptilde)[None, :], shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            qa = np.where(pa > 0, 1.0 / pa, np.inf)
            c_in = pa * (c + b * qa) / (pa + b)
            c_out = np.where(pa > b, pa * (c + b * qa) / (pa - b), np.inf)
            in_lo, in_hi = _quadratic_slots(qe2, qe1, qe0 - c_in**2, qe2)
            out_lo, out_hi = _quadratic_slots(qe2, qe1, qe0 - np.where(
                np.isfinite(c_out), c_out**2, 0.0), qe2)
        in_lo, in_hi = in_lo[..., 0], in_hi[..., 0]
        out_lo, out_hi = out_lo[..., 0], out_hi[..., 0]
        unbounded = quart & ~np.isfinite(c_out)
        has_out = quart & (out_hi > out_lo) & ~unbounded
        need = unbounded.copy()
        for r in range(shape[0]):
            cols = np.flatnonzero(quart[r] & (in_hi[r] > in_lo[r]))
            cand = np.flatnonzero(has_out[r])
            if cand.size == 0:
                continue
            if cols.size == 0:
                need[r, cand] = True
                continue
            order = np.argsort(in_lo[r, cols])
            starts = in_lo[r, cols][order]
            ends = np.maximum.accumulate(in_hi[r, cols][order])
            new = np.concatenate([[True], starts[1:] > ends[:-1]])
            first = np.flatnonzero(new)
            u_start = starts[first]
            u_end = ends[np.concatenate([first[1:] - 1, [starts.size - 1]])]
            j = np.searchsorted(u_start, out_lo[r, cand], side="right") - 1
            inside = (j >= 0) & (u_end[np.maximum(j, 0)] >= out_hi[r, cand])
            need[r, cand[~inside]] = True
        lo = lo.copy()
        hi = hi.copy()
        lo[quart] = -np.inf
        hi[quart] = -np.inf
        lo[..., 0] = np.where(quart, in_lo, lo[..., 0])
        hi[..., 0] = np.where(quart, in_hi, hi[..., 0])
        if np.any(need):
            r_i, c_i = np.nonzero(need)
            qlo, qhi = _quartic_slots(
                e0[r_i, c_i], e1[r_i, c_i], z0[r_i, c_i], d[r_i, c_i], b[r_i, c_i], c[r_i, c_i]
            )
            extra_lo = np.full(shape + (5,), -np.inf)
            extra_hi = np.full(shape + (5,), -np.inf)
            extra_lo[r_i, c_i] = qlo
            extra_hi[r_i, c_i] = qhi
            lo = np.concatenate([lo, extra_lo], axis=2)
            hi = np.concatenate([hi, extra_hi], axis=2)
        return lo, hi

    @staticmethod
    def _gain_margin_slots(
        sp: _Sampled, kp: FloatArray, gm: float
    ) -> tuple[FloatArray, FloatArray]:
        """Forbidden ``ki`` of the gain-margin floor on each line (L, K-1).

        The loop keeps stable for every gain factor in ``[1, gm]`` iff ``t (kp, ki)`` avoids the
        D-decomposition curve ``D(omega)`` (``kp + ki I = -1/P~``) for ``t in [1, gm]``, i.e. the
        point avoids the trapezoids ``{s D : s in [1/gm, 1]}`` swept between consecutive samples.
        """
        ptilde = sp.ptilde
        with np.errstate(divide="ignore", invalid="ignore"):
            q = -1.0 / ptilde
            ki_d = q.imag / sp.integ.imag
        kp_d = q.real - ki_d * sp.integ.real
        ok = np.isfinite(kp_d) & np.isfinite(ki_d)
        ux, uy = kp_d[:-1], ki_d[:-1]
        vx, vy = kp_d[1:], ki_d[1:]
        seg_ok = ok[:-1] & ok[1:]
        s = 1.0 / gm
        # vertices of the trapezoid: U, V, sV, sU (edges U-V, V-sV, sV-sU, sU-U)
        px = np.stack([ux, vx, s * vx, s * ux], axis=1)  # (K-1, 4)
        py = np.stack([uy, vy, s * vy, s * uy], axis=1)
        qx = np.roll(px, -1, axis=1)
        qy = np.roll(py, -1, axis=1)
        x = kp[:, None, None]
        dx = qx - px
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (x - px[None]) / dx[None]
        hit = (lam >= 0) & (lam <= 1) & (dx[None] != 0)
        y = py[None] + lam * (qy - py)[None]
        y_lo = np.min(np.where(hit, y, np.inf), axis=2)
        y_hi = np.max(np.where(hit, y, -np.inf), axis=2)
        any_hit = np.any(hit, axis=2) & seg_ok[None, :]
        lo = np.where(any_hit, y_lo, -np.inf)
        hi = np.where(any_hit, y_hi, -np.inf)
        return lo, hi

    def evaluate(
        self,
        kp: ArrayLike,
        *,
        tau: float | ArrayLike = 1.0,
        gm: float | None = None,
        plant_mask: Sequence[bool] | None = None,
        constraint_mask: Sequence[bool] | None = None,
        mode: Literal["all", "top"] = "all",
    ) -> _LineResult:
        """Stable admissible ``ki`` intervals per plant and intersection on lines ``kp``.

        ``mode='all'`` tests every interval of every plant (for the region map); ``mode='top'``
        returns per line only the highest stabilising interval of the intersection, testing the
        candidates from the top down with an early exit at the first destabilised plant.
        """
        kp = np.atleast_1d(np.asarray(kp, dtype=float))
        n_lines = kp.size
        tau_arr = np.broadcast_to(np.asarray(tau, dtype=float), (n_lines,))
        a, b = self.prep.problem.ki_range
        raw: list[list[_Gaps]] = []
        sources = []
        active = [k for k in range(len(self.prep.plants)) if plant_mask is None or plant_mask[k]]
        for k in range(len(self.prep.plants)):
            if k not in active:
                raw.append([])
                sources.append((np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)))
                continue
            lo, hi, sc, ss = self.plant_slots(k, kp, tau_arr, constraint_mask, gm)
            # drop slots that are empty on every line (most samples miss a given kp window)
            keep = np.flatnonzero(np.any(hi > lo, axis=0))
            if keep.size == 0:
                keep = np.array([0])
            sources.append((sc[keep], ss[keep]))
            raw.append(_complement(lo[:, keep], hi[:, keep], a, b))
        chains = {k: _chains(raw[k]) for k in active}
        if mode == "all":
            per_plant: list[list[_Gaps]] = []
            for k in range(len(self.prep.plants)):
                if k not in active:
                    per_plant.append([])
                    continue
                result = self._resolve_chains(k, kp, raw[k], chains[k][1])
                per_plant.append(
                    [
                        g.take([j for j in range(g.lo.size) if result[(r, j)]])
                        for r, g in enumerate(raw[k])
                    ]
                )
            inter = [self._intersection(per_plant, active, r) for r in range(n_lines)]
            return _LineResult(per_plant, [[it[:4] for it in row] for row in inter], sources)
        # top mode: candidates of the raw intersection, from the highest down; one stability
        # test per chain of one-to-one overlapping intervals on neighbouring lines
        cands = [self._intersection(raw, active, r) for r in range(n_lines)]
        pos = [len(c) - 1 for c in cands]
        cache: dict[tuple[int, int, int], bool] = {}  # (plant, line, interval)
        answer: list[list] = [[] for _ in range(n_lines)]
        pending = [r for r in range(n_lines) if pos[r] >= 0]
        while pending:
            rejected: set[int] = set()
            for k in active:
                ids = chains[k][0]
                wanted: dict[int, list[tuple[int, int]]] = {}  # chain -> [(line, interval)]
                for r in pending:
                    if r in rejected:
                        continue
                    key = (r, cands[r][pos[r]][4][k])
                    if (k, *key) not in cache:
                        wanted.setdefault(ids[key], []).append(key)
                # test the first and last requested member of each chain, all if they differ
                ends = []
                for items in wanted.values():
                    ends.append(items[0])
                    if len(items) > 1:
                        ends.append(items[-1])
                flags = self._test(k, kp, raw[k], ends)
                rest = []
                for items in wanted.values():
                    a, b = flags[items[0]], flags[items[-1]]
                    if a == b:
                        for key in items:
                            cache[(k, *key)] = a
                    else:
                        rest.extend(items)
                for key, flag in self._test(k, kp, raw[k], rest).items():
                    cache[(k, *key)] = flag
                for r in pending:
                    if r not in rejected and not cache[(k, r, cands[r][pos[r]][4][k])]:
                        rejected.add(r)
            nxt = []
            for r in pending:
                if r in rejected:
                    pos[r] -= 1
                    if pos[r] >= 0:
                        nxt.append(r)
                else:
                    answer[r] = [cands[r][pos[r]][:4]]
            pending = nxt
        return _LineResult([], answer, sources)

    def _resolve_chains(
        self,
        k: int,
        kp: FloatArray,
        gaps: list[_Gaps],
        members: list[list[tuple[int, int]]],
    ) -> dict[tuple[int, int], bool]:
        """Stability of every interval of plant ``k``: test the ends of each chain; where they
        disagree, split the chain at its middle and repeat (batched over chains)."""
        result: dict[tuple[int, int], bool] = {}
        todo = [chain for chain in members if chain]
        known: dict[tuple[int, int], bool] = {}
        while todo:
            need = {key for chain in todo for key in (chain[0], chain[-1]) if key not in known}
            known.update(self._test(k, kp, gaps, sorted(need)))
            nxt = []
            for chain in todo:
                first, last = known[chain[0]], known[chain[-1]]
                if first == last or len(chain) <= 2:
                    if first == last:
                        result.update(dict.fromkeys(chain, first))
                    else:
                        result[chain[0]], result[chain[-1]] = first, last
                else:
                    mid = len(chain) // 2
                    nxt.extend([chain[: mid + 1], chain[mid:]])
            todo = nxt
        return result

    def _test(
        self, k: int, kp: FloatArray, gaps: list[_Gaps], which: list[tuple[int, int]]
    ) -> dict[tuple[int, int], bool]:
        """Stability of plant ``k`` at the midpoints of the intervals ``(line, index)``."""
        if not which:
            return {}
        mids = np.array([_midpoint(gaps[r].lo[j], gaps[r].hi[j]) for r, j in which])
        flags = self.prep.plants[k].stability.stable(np.array([kp[r] for r, _ in which]), mids)
        return {key: bool(f) for key, f in zip(which, flags, strict=True)}

    @staticmethod
    def _intersection(gaps: list[list[_Gaps]], active: list[int], r: int) -> list[tuple]:
        """Intersection of the plants' intervals on line ``r``; items carry per-plant indices."""
        cur: list[tuple] | None = None
        for k in active:
            g = gaps[k][r]
            items = [
                (float(g.lo[j]), float(g.hi[j]), (k, int(g.src_lo[j])), (k, int(g.src_hi[j])),
                 {k: j})
                for j in range(g.lo.size)
            ]
            cur = items if cur is None else _intersect(cur, items)
            if not cur:
                return []
        return cur or []

    def source_info(
        self, result: _LineResult, src: tuple[int, int]
    ) -> tuple[str, str, float]:
        """(plant, constraint, frequency) of an interval end source ``(plant, column)``."""
        k, col = src
        name = self.prep.plants[k].name
        if col < 0:
            return name, "ki_range", math.nan
        ci, si = result.sources[k][0][col], result.sources[k][1][col]
        sp = self.prep.plants[k]
        if ci == _GM:
            return name, GAIN_MARGIN, float(sp.omega[min(si + 1, sp.omega.size - 1)])
        return name, self.prep.constraints[ci].name, float(sp.omega[si])


def _chains(
    gaps: list[_Gaps],
) -> tuple[dict[tuple[int, int], int], list[list[tuple[int, int]]]]:
    """Chains of intervals linked one-to-one between neighbouring lines (sorted kp).

    Interval ``j`` on line ``r`` continues interval ``j'`` on line ``r - 1`` if each overlaps
    only the other. Stability is constant on a connected piece of the admissible set (its
    boundary lies in the forbidden discs), so one test per chain suffices; the callers test both
    ends of a chain and fall back to testing every member where they disagree.
    """
    ids: dict[tuple[int, int], int] = {}
    members: list[list[tuple[int, int]]] = []
    for r, g in enumerate(gaps):
        for j in range(g.lo.size):
            parent = None
            if r > 0:
                prev = gaps[r - 1]
                over = np.flatnonzero((prev.lo < g.hi[j]) & (prev.hi > g.lo[j]))
                if over.size == 1:
                    jp = int(over[0])
                    back = np.flatnonzero((g.lo < prev.hi[jp]) & (g.hi > prev.lo[jp]))
                    if back.size == 1:
                        parent = ids[(r - 1, jp)]
            if parent is None:
                parent = len(members)
                members.append([])
            ids[(r, j)] = parent
            members[parent].append((r, j))
    return ids, members


def _intersect(x: list[tuple], y: list[tuple]) -> list[tuple]:
    """Intersection of two sorted lists of disjoint intervals (with end sources, indices)."""
    out = []
    i = j = 0
    while i < len(x) and j < len(y):
        lo = max(x[i][0], y[j][0])
        hi = min(x[i][1], y[j][1])
        if hi > lo:
            slo = x[i][2] if x[i][0] >= y[j][0] else y[j][2]
            shi = x[i][3] if x[i][1] <= y[j][1] else y[j][3]
            out.append((lo, hi, slo, shi, {**x[i][4], **y[j][4]}))
        if x[i][1] < y[j][1]:
            i += 1
        else:
            j += 1
    return out


def _midpoint(lo: float, hi: float) -> float:
    """A point inside the open interval (lo, hi), also for infinite ends."""
    if math.isfinite(lo) and math.isfinite(hi):
        return 0.5 * (lo + hi)
    if math.isfinite(lo):
        return lo + max(1.0, abs(lo))
    if math.isfinite(hi):
        return hi - max(1.0, abs(hi))
    return 0.0


# --------------------------------------------------------------------------------------------
# Ratios |W S_*| / gamma at a point (for the refinement and the active list)
# --------------------------------------------------------------------------------------------


def _ratios(
    con: Constraint,
    kp: float,
    ki: float,
    p: ComplexArray,
    f: ComplexArray,
    integ: ComplexArray,
    w: ComplexArray,
    radius: FloatArray,
    tau: float = 1.0,
) -> FloatArray:
    """``|W S_*| / gamma`` (worst case over the discs in robust mode) at the samples."""
    c_resp = (kp + ki * integ) * f
    one = np.abs(1.0 + c_resp * p)
    ca = np.abs(c_resp)
    wa = np.abs(w)
    pa = np.abs(p)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = np.maximum(one - ca * radius, 0.0)
        if con.kind == "S":
            val = wa / den
        elif con.kind == "CS":
            val = wa * ca / den
        elif con.kind == "T":
            val = wa * ca * (pa + radius) / den
        else:
            val = wa * (pa + radius) / den
    return np.where(np.isfinite(val), val, np.inf) / (con.gamma * tau)


# --------------------------------------------------------------------------------------------
# Searches
# --------------------------------------------------------------------------------------------


def _top(result: _LineResult) -> tuple[FloatArray, list]:
    tops = np.full(len(result.inter), -np.inf)
    info: list = [None] * len(result.inter)
    for r, items in enumerate(result.inter):
        if items:
            lo, hi, slo, shi = items[-1]
            tops[r] = hi
            info[r] = (lo, hi, slo, shi)
    return tops, info


def _auto_kp_range(lines: _Lines, gm: float | None) -> tuple[float, float]:
    """``(0, 1.25 kp_max)`` from the admissible set on the line ``ki = 0`` (P control)."""
    prep = lines.prep
    for tau in 2.0 ** np.arange(0, 11):
        tops = []
        for k, sp in enumerate(prep.plants):
            lo, hi, _, _ = lines.plant_slots(k, np.zeros(1), np.array([tau]), None, None, True)
            gaps = _complement(lo, hi, 0.0, math.inf)[0]
            best = -math.inf
            for j in range(gaps.lo.size):
                g_lo, g_hi = gaps.lo[j], gaps.hi[j]
                mid = 0.5 * (g_lo + g_hi) if np.isfinite(g_hi) else g_lo + max(1.0, g_lo)
                if sp.stability.stable(np.array([mid]), np.array([0.0]))[0]:
                    best = max(best, g_hi)
            tops.append(best)
        if all(t > 0 for t in tops):
            kp_max = min(tops)
            if not math.isfinite(kp_max):
                finite = [t for t in tops if math.isfinite(t)]
                if not finite:
                    msg = (
                        "The admissible proportional gain is unbounded for every plant; "
                        "give kp_range explicitly."
                    )
                    raise ControlError(msg)
                kp_max = max(finite)
            return 0.0, 1.25 * float(kp_max)
    msg = "No proportional gain stabilises every plant; give kp_range explicitly."
    raise ControlError(msg)


def _zoom_max(
    fun: Callable[[FloatArray], FloatArray],
    grid: FloatArray,
    values: FloatArray,
    *,
    n_sub: int = 11,
    xtol: float,
    n_candidates: int = 2,
) -> tuple[float, float]:
    """Maximise a piecewise-smooth 1-D function given its values on a grid, by zooming."""
    finite = np.isfinite(values)
    if not np.any(finite):
        return math.nan, -math.inf
    interior = np.zeros(values.size, dtype=bool)
    v = np.where(finite, values, -np.inf)
    left = np.concatenate([[-np.inf], v[:-1]])
    right = np.concatenate([v[1:], [-np.inf]])
    interior = finite & (v >= left) & (v >= right)
    cands = np.flatnonzero(interior)
    cands = cands[np.argsort(-v[cands])][:n_candidates]
    # further local maxima only if their grid value is within 10 % of the best
    cands = cands[v[cands] >= v[cands[0]] - 0.1 * abs(v[cands[0]])] if cands.size else cands
    best_x, best_v = float(grid[int(np.argmax(v))]), float(np.max(v))
    for j in cands:
        lo = grid[max(j - 1, 0)]
        hi = grid[min(j + 1, grid.size - 1)]
        x_best, v_best = float(grid[j]), float(v[j])
        for _ in range(60):
            if hi - lo <= xtol:
                break
            sub = np.linspace(lo, hi, n_sub)
            vals = fun(sub)
            vals = np.where(np.isfinite(vals), vals, -np.inf)
            i = int(np.argmax(vals))
            if vals[i] >= v_best:
                x_best, v_best = float(sub[i]), float(vals[i])
            lo, hi = sub[max(i - 1, 0)], sub[min(i + 1, n_sub - 1)]
        if v_best > best_v:
            best_x, best_v = x_best, v_best
    return best_x, best_v


def _validate_options(criterion: str, gain_margin_floor: float | None) -> float | None:
    if criterion not in _CRITERIA:
        msg = f"criterion must be one of {_CRITERIA!r}, found {criterion!r}."
        raise ControlError(msg)
    if criterion == "max_ki_gain_margin" and gain_margin_floor is None:
        msg = "criterion 'max_ki_gain_margin' needs gain_margin_floor (a factor > 1)."
        raise ControlError(msg)
    if gain_margin_floor is not None:
        g = float(gain_margin_floor)
        if not (math.isfinite(g) and g > 1.0):
            msg = f"gain_margin_floor must be a finite factor > 1, found {gain_margin_floor!r}."
            raise ControlError(msg)
        return g
    return None


def _validate_kp_range(kp_range: tuple[float, float] | None) -> tuple[float, float] | None:
    if kp_range is None:
        return None
    lo, hi = (float(v) for v in kp_range)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        msg = f"kp_range must be a finite increasing pair, found {kp_range!r}."
        raise ControlError(msg)
    return lo, hi


def compute_region(
    problem: RegionProblem,
    *,
    kp_range: tuple[float, float] | None = None,
    n_kp: int = 201,
    gamma_scale: float = 1.0,
    gain_margin_floor: float | None = None,
) -> RegionResult:
    """Compute the admissible set (Fig. 20): stabilising ``ki`` intervals on a ``kp`` grid.

    Implements eqs. (34)-(38) of [1] in the exact per-line form described in the module
    docstring: for every ``kp`` of the grid the admissible ``ki`` are exact for the sampled
    frequencies (the union of the forbidden intervals of every frequency is removed).

    Parameters
    ----------
    problem : RegionProblem
        Plants, constraints and fixed controller part.
    kp_range : (float, float), optional
        ``kp`` interval; default ``(0, 1.25 kp_max)`` with ``kp_max`` the largest admissible
        proportional gain of plain P control (``ki = 0``), widened while the region touches it.
    n_kp : int
        Number of ``kp`` grid values (>= 3).
    gamma_scale : float
        Factor applied to every constraint's gamma (> 0).
    gain_margin_floor : float, optional
        Additionally require an upward gain margin >= this factor for every plant.

    Returns
    -------
    RegionResult

    Raises
    ------
    ControlError
        For invalid options or when no ``kp`` range can be found automatically.
    """
    if int(n_kp) < 3:
        msg = f"n_kp must be >= 3, found {n_kp!r}."
        raise ControlError(msg)
    if not (math.isfinite(gamma_scale) and gamma_scale > 0):
        msg = f"gamma_scale must be a positive number, found {gamma_scale!r}."
        raise ControlError(msg)
    gm = _validate_options("max_ki", gain_margin_floor)
    kp_range = _validate_kp_range(kp_range)
    prep = _Prepared(problem)
    lines = _Lines(prep)
    auto = kp_range is None
    lo, hi = kp_range if kp_range is not None else _auto_kp_range(lines, gm)
    for _ in range(5):
        kp = np.linspace(lo, hi, int(n_kp))
        result = lines.evaluate(kp, tau=gamma_scale, gm=gm)
        if not auto or not result.inter[-1]:
            break
        hi = lo + 1.5 * (hi - lo)
    return _region_result(prep, kp, result, gamma_scale, gm)


def _region_result(
    prep: _Prepared, kp: FloatArray, result: _LineResult, tau: float, gm: float | None
) -> RegionResult:
    plants = tuple(
        PlantRegion(
            name=sp.name,
            intervals=tuple(
                tuple((float(a), float(b)) for a, b in zip(g.lo, g.hi, strict=True))
                for g in result.plants[k]
            ),
        )
        for k, sp in enumerate(prep.plants)
    )
    inter = tuple(tuple((float(a), float(b)) for a, b, _, _ in row) for row in result.inter)
    kp_out = np.array(kp, dtype=float)
    kp_out.setflags(write=False)
    return RegionResult(
        kp=kp_out,
        plants=plants,
        intersection=inter,
        constraints=tuple(c.name for c in prep.constraints),
        gamma_scale=float(tau),
        gain_margin_floor=gm,
        n_frequencies=tuple(int(sp.omega.size) for sp in prep.plants),
    )


def _active_at(
    prep: _Prepared, kp: float, ki: float, *, threshold: float = 1e-3, tau: float = 1.0
) -> tuple[ActiveConstraint, ...]:
    out = []
    for sp in prep.plants:
        for ci, con in enumerate(prep.constraints):
            r = _ratios(con, kp, ki, sp.p, sp.f, sp.integ, sp.w[ci], sp.radius, tau)
            i = int(np.argmax(r))
            if r[i] >= 1.0 - threshold:
                out.append(ActiveConstraint(sp.name, con.name, float(sp.omega[i]), float(r[i])))
    return tuple(sorted(out, key=lambda a: -a.ratio))


def _refine_peaks(
    prep: _Prepared,
    kp: float,
    ki: float,
    tau: float,
    peak_rtol: float,
    gm: float | None = None,
) -> bool:
    """Insert exact peaks of ``|W S_*|`` (and phase crossovers) into the model grids.

    Every local maximum of ``|W S_*| / gamma`` above 0.95 at ``(kp, ki)`` is located on the model
    (two stages of vectorised local sampling and a parabola) and inserted with a cluster of
    points around it (the peak drifts as the optimum moves); with a gain-margin floor the phase
    crossovers are located too (Brent). Returns True if an exact value violates its bound by more
    than ``peak_rtol``.
    """
    exceeded = False
    for k, sp in enumerate(prep.plants):
        if not sp.refinable:
            continue
        assert sp.evaluator is not None
        new: list[float] = []
        brackets: list[tuple[int, float, float, float]] = []  # (constraint, a, b, grid peak)
        for ci, con in enumerate(prep.constraints):
            r = _ratios(con, kp, ki, sp.p, sp.f, sp.integ, sp.w[ci], sp.radius, tau)
            n = r.size
            left = np.concatenate([[-np.inf], r[:-1]])
            right = np.concatenate([r[1:], [-np.inf]])
            for i in np.flatnonzero((r >= left) & (r >= right) & (r > 0.95)):
                a = sp.omega[max(i - 1, 0)]
                b = sp.omega[min(i + 1, n - 1)]
                if b > a:
                    brackets.append((ci, float(a), float(b), float(r[i])))
                if i == 0 and sp.omega[0] > 0.0:
                    # rising towards the grid's lowest frequency: the peak may lie below it
                    # (small gains cross over there, e.g. T < 1.0001): extend the grid down
                    below = np.geomspace(1e-3 * sp.omega[0], sp.omega[0], 61)[:-1]
                    p, f, integ, ww = sp.evaluator(below)
                    vals = _ratios(con, kp, ki, p, f, integ, ww[ci], np.zeros(below.size), tau)
                    if np.max(vals) > r[0] * (1 + 1e-12):
                        new.extend(below.tolist())
                        if np.max(vals) > 1.0 + peak_rtol:
                            exceeded = True
        if brackets:
            # two vectorised stages of local sampling (41 then 21 points per bracket) and a
            # parabola through the best three points locate every peak to ~1e-9 relative
            for stage, n_pts in enumerate((41, 21)):
                grids = [np.linspace(a, b, n_pts) for _, a, b, _ in brackets]
                p, f, integ, ww = sp.evaluator(np.concatenate(grids))
                found = []
                for m, (ci, a, b, peak0) in enumerate(brackets):
                    sl = slice(m * n_pts, (m + 1) * n_pts)
                    vals = _ratios(prep.constraints[ci], kp, ki, p[sl], f[sl], integ[sl],
                                   ww[ci][sl], np.zeros(n_pts), tau)
                    j = int(np.argmax(vals))
                    g = grids[m]
                    jl, jr = max(j - 1, 0), min(j + 1, n_pts - 1)
                    found.append((ci, float(g[jl]), float(g[jr]), peak0, float(vals[j]),
                                  float(g[j]), g, vals, j))
                if stage == 0:
                    brackets = [(ci, a, b, peak0) for ci, a, b, peak0, *_ in found]
            for ci, a, b, peak0, vmax, wmax, g, vals, j in found:
                w_best, v_best = wmax, vmax
                if 0 < j < g.size - 1:
                    y0, y1, y2 = vals[j - 1], vals[j], vals[j + 1]
                    den = y0 - 2 * y1 + y2
                    if den < 0:
                        w_best = float(g[j] + 0.5 * (y0 - y2) / den * (g[1] - g[0]))
                if v_best > peak0 * (1 + 1e-12):
                    new.append(w_best)
                    new.extend(np.linspace(*_neighbours(sp.omega, w_best), 12)[1:-1].tolist())
                if v_best > 1.0 + peak_rtol:
                    exceeded = True
        if gm is not None:
            crossings, worst = _phase_crossings(sp, kp, ki)
            new.extend(crossings)
            if worst < gm * (1.0 - peak_rtol):
                exceeded = True
        if new:
            prep.insert(k, np.array(new))
    return exceeded


def _neighbours(omega: FloatArray, w: float) -> tuple[float, float]:
    """The grid frequencies just below and above ``w``."""
    i = int(np.searchsorted(omega, w))
    return float(omega[max(i - 1, 0)]), float(omega[min(i, omega.size - 1)])


def _phase_crossings(sp: _Sampled, kp: float, ki: float) -> tuple[list[float], float]:
    """Exact phase crossovers of ``L`` near the grid's (model plants) and the gain margin.

    Returns the crossover frequencies with ``-1 < L < 0`` (located with Brent's method on
    ``Im L``) and the smallest ``1/|L|`` there (``inf`` if none).
    """
    assert sp.evaluator is not None
    loop = (kp + ki * sp.integ) * sp.ptilde
    im = loop.imag
    idx = np.flatnonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0) & (loop.real[:-1] < 0))
    out: list[float] = []
    worst = math.inf

    def im_loop(w: float) -> float:
        p, f, integ, _ = sp.evaluator(np.array([w]))  # type: ignore[misc]
        return float(((kp + ki * integ) * f * p)[0].imag)

    for i in idx:
        if not (-1.0 < loop.real[i] < 0.0 or -1.0 < loop.real[i + 1] < 0.0):
            continue
        try:
            w = scipy.optimize.brentq(im_loop, sp.omega[i], sp.omega[i + 1], xtol=1e-12)
        except ValueError:
            continue
        p, f, integ, _ = sp.evaluator(np.array([w]))
        value = complex(((kp + ki * integ) * f * p)[0])
        if -1.0 < value.real < 0.0:
            out.append(float(w))
            worst = min(worst, -1.0 / value.real)
    return out, worst


def _max_ki_search(
    lines: _Lines,
    kp_lo: float,
    kp_hi: float,
    n_kp: int,
    tau: float,
    gm: float | None,
    auto_range: bool,
    previous: tuple[FloatArray, FloatArray, float] | None = None,
) -> tuple[float, float, Any, float, float, tuple[FloatArray, FloatArray, float]]:
    """Zoom search of ``max_kp ki_top(kp)``.

    With ``previous = (grid, tops, kp_best)`` from an earlier round on a coarser frequency grid
    (whose tops are upper bounds now), only a window around ``kp_best`` is searched again unless
    its new maximum falls below a previous top elsewhere.
    """

    def fun(x: FloatArray) -> FloatArray:
        return _top(lines.evaluate(x, tau=tau, gm=gm, mode="top"))[0]

    xtol = 1e-6 * (kp_hi - kp_lo)
    if previous is not None:
        grid0, tops0, kp0 = previous
        i0 = int(np.searchsorted(grid0, kp0))  # local spacing (the grid is not uniform near 0)
        step = 0.5 * (grid0[min(i0 + 1, grid0.size - 1)] - grid0[max(i0 - 1, 0)])
        window = np.linspace(max(kp0 - 3 * step, kp_lo), min(kp0 + 3 * step, kp_hi), 13)
        wtops = fun(window)
        kp_best, ki_best = _zoom_max(fun, window, wtops, xtol=xtol)
        outside = np.abs(grid0 - kp0) > 3 * step
        if math.isfinite(ki_best) and not np.any(tops0[outside] > ki_best):
            res = lines.evaluate(np.array([kp_best]), tau=tau, gm=gm, mode="top")
            _, info = _top(res)
            if info[0] is not None:
                return kp_best, ki_best, (res, info[0]), kp_lo, kp_hi, (grid0, tops0, kp_best)
    for _ in range(5):
        grid = _search_grid(kp_lo, kp_hi, n_kp)
        tops = fun(grid)
        if not auto_range or not np.isfinite(tops[-1]):
            break
        kp_hi = kp_lo + 1.5 * (kp_hi - kp_lo)
        xtol = 1e-6 * (kp_hi - kp_lo)
    if np.any(tops == np.inf):
        msg = (
            "The admissible integral gain is unbounded (a stable admissible interval reaches "
            "ki = inf); give a finite ki_range."
        )
        raise ControlError(msg)
    kp_best, ki_best = _zoom_max(fun, grid, tops, xtol=xtol)
    if not math.isfinite(ki_best):
        return math.nan, -math.inf, None, kp_lo, kp_hi, (grid, tops, math.nan)
    res = lines.evaluate(np.array([kp_best]), tau=tau, gm=gm, mode="top")
    _, info = _top(res)
    return kp_best, ki_best, (res, info[0]), kp_lo, kp_hi, (grid, tops, kp_best)


def find_optimum(
    problem: RegionProblem,
    *,
    criterion: Criterion = "max_ki",
    gain_margin_floor: float | None = None,
    kp_range: tuple[float, float] | None = None,
    n_kp: int = 61,
    refine: bool = True,
    peak_rtol: float = 1e-7,
    max_refinements: int = 4,
) -> Optimum:
    """Pick one point of the admissible set; report infeasibility when it is empty.

    Implements the selection of eq. (35) of [1] (``criterion='max_ki'``: the largest integral
    gain, which minimises the integrated error) by a 1-D zoom search over ``kp`` of the exact
    largest admissible ``ki`` per ``kp``; ``'max_ki_gain_margin'`` does the same inside the region
    that also guarantees an upward gain margin ``>= gain_margin_floor``; ``'center'`` returns the
    point farthest from the region boundary in the plane scaled by the region's extents
    (a Chebyshev centre, resolved to ~1 % of the extents).

    For model plants the binding peaks are then located exactly and inserted into the frequency
    grids until the exact ``max |W S_*| / gamma`` at the optimum is below ``1 + peak_rtol``.

    Parameters
    ----------
    problem : RegionProblem
        Plants, constraints, fixed controller part.
    criterion : {'max_ki', 'max_ki_gain_margin', 'center'}
        Selection rule.
    gain_margin_floor : float, optional
        Upward gain-margin floor (factor > 1); required for ``'max_ki_gain_margin'``.
    kp_range : (float, float), optional
        ``kp`` interval searched (default as in :func:`compute_region`).
    n_kp : int
        ``kp`` grid of the first search stage (>= 5).
    refine : bool
        Insert the exact peak frequencies (model plants) and repeat.
    peak_rtol : float
        Tolerance of the refinement loop.
    max_refinements : int
        Maximum number of refinement rounds.

    Returns
    -------
    Optimum
        With ``feasible=False`` and an :class:`InfeasibilityReport` when the region is empty.
    """
    gm = _validate_options(criterion, gain_margin_floor)
    kp_range = _validate_kp_range(kp_range)
    if int(n_kp) < 5:
        msg = f"n_kp must be >= 5, found {n_kp!r}."
        raise ControlError(msg)
    prep = _Prepared(problem)
    lines = _Lines(prep)
    auto = kp_range is None
    try:
        kp_lo, kp_hi = kp_range if kp_range is not None else _auto_kp_range(lines, gm)
    except ControlError:
        if kp_range is not None:
            raise
        kp_lo, kp_hi = _auto_kp_range_any(lines)
    if criterion == "center":
        return _center_optimum(prep, lines, kp_lo, kp_hi, gm, auto)
    rounds = 0
    previous = None
    empty: Optimum | None = None
    while True:
        kp_best, ki_best, binding, kp_lo, kp_hi, previous = _max_ki_search(
            lines, kp_lo, kp_hi, int(n_kp), 1.0, gm, auto, previous
        )
        if binding is None:
            if empty is not None:
                return empty
            # empty on the kp grid: find the best gamma scale; if it is <= 1 the region is only
            # narrower than the grid, so search again around the best point
            empty = _infeasible(prep, lines, kp_lo, kp_hi, gm, criterion)
            report = empty.infeasibility
            if report is None or report.best_gamma_scale > 1.0:
                return empty
            previous = (previous[0], np.full(previous[0].size, -np.inf), report.best_kp)
            continue
        if not refine or rounds >= max_refinements:
            break
        if not _refine_peaks(prep, kp_best, ki_best, 1.0, peak_rtol, gm):
            break
        rounds += 1
    res, (lo, hi, slo, shi) = binding
    plant, con, freq = lines.source_info(res, shi)
    return Optimum(
        kp=float(kp_best),
        ki=float(ki_best),
        feasible=True,
        criterion=criterion,
        binding_plant=plant,
        binding_constraint=con,
        binding_frequency=freq,
        active=_active_at(prep, kp_best, ki_best),
        gain_margin_floor=gm,
        kp_range=(float(kp_lo), float(kp_hi)),
        refinements=rounds,
        n_frequencies=tuple(int(sp.omega.size) for sp in prep.plants),
    )


def _auto_kp_range_any(lines: _Lines) -> tuple[float, float]:
    """kp range for a problem that is empty at the posed gammas: from a relaxed problem."""
    prep = lines.prep
    for tau in 2.0 ** np.arange(1, 16):
        try:
            scaled = _scaled_problem(prep.problem, tau)
            return _auto_kp_range(_Lines(_Prepared(scaled)), None)
        except ControlError:
            continue
    msg = "No proportional gain stabilises every plant; give kp_range explicitly."
    raise ControlError(msg)


def _scaled_problem(problem: RegionProblem, tau: float) -> RegionProblem:
    cons = tuple(
        Constraint(c.kind, c.gamma * tau, c.weight, name=c.name) for c in problem.constraints
    )
    return RegionProblem(
        plants=problem.plants,
        constraints=cons,
        fixed=problem.fixed,
        integrator_response=problem.integrator_response,
        plant_names=problem.plant_names,
        robust=problem.robust,
        omega_limits=problem.omega_limits,
        points_per_decade=problem.points_per_decade,
        points_per_mode=problem.points_per_mode,
        ki_range=problem.ki_range,
        output_name=problem.output_name,
        input_name=problem.input_name,
    )


# --------------------------------------------------------------------------------------------
# Empty region: best gamma scale by bisection
# --------------------------------------------------------------------------------------------


def _shared_min_tau(
    lines: _Lines, kp: FloatArray, lo: float, hi: float, gm: float | None, iterations: int
) -> tuple[float, NDArray[np.bool_]]:
    """Smallest gamma scale in ``(lo, hi]`` at which some line is feasible (log bisection).

    ``hi`` must be feasible and ``lo`` infeasible for every line; returns the feasible upper
    bracket and the lines feasible there.
    """
    ok_hi = np.array([bool(r) for r in lines.evaluate(kp, tau=hi, gm=gm, mode="top").inter])
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        ok = np.array([bool(r) for r in lines.evaluate(kp, tau=mid, gm=gm, mode="top").inter])
        if np.any(ok):
            hi, ok_hi = mid, ok
        else:
            lo = mid
    return hi, ok_hi


#: Constraint label of the upward gain-margin floor in reports.
GAIN_MARGIN = "gain_margin"


def _search_grid(kp_lo: float, kp_hi: float, n: int) -> FloatArray:
    """``n`` equally spaced ``kp`` lines, plus lines geometrically down to ``1e-9 kp_hi``.

    A problem whose admissible set exists only at small gains (a gain-margin floor of 1000, a
    sensitivity bound near 1) has it in a sliver near ``kp = 0`` narrower than the linear step;
    the geometric lines (4 per decade below the first step) find it, as the sliver reaches
    down to ``kp = 0``.
    """
    linear = np.linspace(kp_lo, kp_hi, int(n))
    if kp_lo > 0.0 or kp_hi <= 0.0:
        return linear
    first = linear[1]
    small = np.geomspace(1e-9 * kp_hi, first, 9 * 4 + 1)[:-1]
    return np.unique(np.concatenate([small, linear]))


def _individually_empty(
    lines: _Lines, kp_lo: float, kp_hi: float, gm: float | None
) -> list[tuple[str, str]]:
    """Plant/constraint pairs whose own admissible set is empty at the posed gammas.

    Each constraint alone (without the gain-margin floor), and the gain-margin floor alone as
    the constraint :data:`GAIN_MARGIN`, with the exact stabilising ``ki`` intervals per line
    (:meth:`_Lines.evaluate`, the region's own computation) on :func:`_search_grid`.
    """
    prep = lines.prep
    n_con = len(prep.constraints)
    grid = _search_grid(kp_lo, kp_hi, 61)
    out = []
    for k, sp in enumerate(prep.plants):
        pm = [j == k for j in range(len(prep.plants))]
        cases = [([j == ci for j in range(n_con)], None, c.name)
                 for ci, c in enumerate(prep.constraints)]
        if gm is not None:
            cases.append(([False] * n_con, gm, GAIN_MARGIN))
        for cm, floor, label in cases:
            res = lines.evaluate(grid, gm=floor, plant_mask=pm, constraint_mask=cm, mode="top")
            if not any(res.inter):
                out.append((sp.name, label))
    return out


def _gain_margin_empty(
    prep: _Prepared,
    kp_lo: float,
    kp_hi: float,
    gm: float,
    criterion: str,
    alone: list[tuple[str, str]],
) -> Optimum:
    """The report of a region emptied by the gain-margin floor (no gamma scale helps)."""
    plant = next(p for p, c in alone if c == GAIN_MARGIN)
    report = InfeasibilityReport(
        best_gamma_scale=math.inf,
        best_gammas=tuple(math.inf for _ in prep.constraints),
        best_kp=math.nan,
        best_ki=math.nan,
        emptying_plant=plant,
        emptying_constraint=GAIN_MARGIN,
        limiting=(),
        individually_empty=tuple(alone),
    )
    return Optimum(
        kp=math.nan,
        ki=math.nan,
        feasible=False,
        criterion=criterion,
        binding_plant=plant,
        binding_constraint=GAIN_MARGIN,
        binding_frequency=math.nan,
        gain_margin_floor=gm,
        kp_range=(float(kp_lo), float(kp_hi)),
        n_frequencies=tuple(int(sp.omega.size) for sp in prep.plants),
        infeasibility=report,
    )


def _infeasible(
    prep: _Prepared,
    lines: _Lines,
    kp_lo: float,
    kp_hi: float,
    gm: float | None,
    criterion: str,
) -> Optimum:
    grid = np.linspace(kp_lo, kp_hi, 31)
    alone = _individually_empty(lines, kp_lo, kp_hi, gm)
    # smallest feasible gamma scale: bracket by doubling, shared bisection, zoom over kp
    tau_hi = 1.0
    for _ in range(30):
        tau_hi *= 2.0
        if any(lines.evaluate(grid, tau=tau_hi, gm=gm, mode="top").inter):
            break
    else:
        if gm is None or not any(c == GAIN_MARGIN for _, c in alone):
            msg = "The region stays empty for every gamma scale up to 2^30; check the problem."
            raise ControlError(msg)
        # the gain-margin floor is not scaled by gamma: no relaxation of the gammas helps
        return _gain_margin_empty(prep, kp_lo, kp_hi, gm, criterion, alone)
    tau_best, ok = _shared_min_tau(lines, grid, tau_hi / 2.0, tau_hi, gm, 12)
    feasible_idx = np.flatnonzero(ok)
    x_best = float(grid[feasible_idx[feasible_idx.size // 2]])
    step = grid[1] - grid[0]

    def zoom(x_best: float, step: float, tau_best: float, levels: int) -> tuple[float, float]:
        for _ in range(levels):
            window = np.linspace(x_best - step, x_best + step, 13)
            window = window[(window >= kp_lo) & (window <= kp_hi)]
            lo = 0.8 * tau_best
            while any(lines.evaluate(window, tau=lo, gm=gm, mode="top").inter):
                lo *= 0.8
            top = tau_best
            if not any(lines.evaluate(window, tau=top, gm=gm, mode="top").inter):
                top = tau_best * 1.25  # finer frequency grid raised the minimum
            tau_best, ok = _shared_min_tau(lines, window, lo, top, gm, 15)
            feasible_idx = np.flatnonzero(ok)
            x_best = float(window[feasible_idx[feasible_idx.size // 2]])
            step = window[1] - window[0]
        return x_best, tau_best

    x_best, tau_best = zoom(x_best, step, tau_best, 3)
    for _ in range(2):
        items = lines.evaluate(np.array([x_best]), tau=tau_best, gm=gm).inter[0]
        if not items:
            break
        lo_i, hi_i, _, _ = max(items, key=lambda it: it[1] - it[0])
        ki_mid = 0.5 * (lo_i + hi_i) if math.isfinite(hi_i) else lo_i
        if not _refine_peaks(prep, x_best, ki_mid, tau_best, 1e-7):
            break
        x_best, tau_best = zoom(x_best, step / 6.0**3, tau_best, 2)
    res = lines.evaluate(np.array([x_best]), tau=tau_best, gm=gm)
    items = res.inter[0]
    ends: list[tuple[str, str, float]] = []
    if items:
        lo, hi, slo, shi = max(items, key=lambda it: it[1] - it[0])
        ki_best = 0.5 * (lo + hi) if math.isfinite(hi) else lo
        ends = [lines.source_info(res, src) for src in (shi, slo)]
        ends = [e for e in ends if e[1] != "ki_range"]
    else:
        ki_best = math.nan
    limiting = _active_at(prep, x_best, ki_best, tau=tau_best) if items else ()
    emptying = next(
        ((a.plant, a.constraint) for a in limiting if (a.plant, a.constraint) in alone), None
    )
    if emptying is None and alone:
        emptying = alone[0]
    if emptying is None and limiting:
        emptying = (limiting[0].plant, limiting[0].constraint)
    if emptying is None and ends:
        emptying = ends[0][:2]
    if emptying is None:
        emptying = ("", "")
    limiting_t = limiting
    report = InfeasibilityReport(
        best_gamma_scale=tau_best,
        best_gammas=tuple(c.gamma * tau_best for c in prep.constraints),
        best_kp=float(x_best),
        best_ki=float(ki_best),
        emptying_plant=emptying[0],
        emptying_constraint=emptying[1],
        limiting=limiting_t,
        individually_empty=tuple(alone),
    )
    return Optimum(
        kp=float(x_best),
        ki=float(ki_best),
        feasible=False,
        criterion=criterion,
        binding_plant=emptying[0],
        binding_constraint=emptying[1],
        binding_frequency=limiting_t[0].frequency if limiting_t else math.nan,
        gain_margin_floor=gm,
        kp_range=(float(kp_lo), float(kp_hi)),
        n_frequencies=tuple(int(sp.omega.size) for sp in prep.plants),
        infeasibility=report,
    )


# --------------------------------------------------------------------------------------------
# Chebyshev-like centre
# --------------------------------------------------------------------------------------------


def _center_optimum(
    prep: _Prepared,
    lines: _Lines,
    kp_lo: float,
    kp_hi: float,
    gm: float | None,
    auto: bool,
) -> Optimum:
    n_lines = 201
    for _ in range(5):
        kp = np.linspace(kp_lo, kp_hi, n_lines)
        res = lines.evaluate(kp, gm=gm)
        if not auto or not res.inter[-1]:
            break
        kp_hi = kp_lo + 1.5 * (kp_hi - kp_lo)
    rows = [[(a, b) for a, b, _, _ in row] for row in res.inter]
    if not any(rows):
        return _infeasible(prep, lines, kp_lo, kp_hi, gm, "center")
    nonempty = [r for r, row in enumerate(rows) if row]
    all_ends = [v for row in rows for iv in row for v in iv]
    if not all(math.isfinite(v) for v in all_ends):
        msg = "The region is unbounded in ki; give a finite ki_range for criterion 'center'."
        raise ControlError(msg)
    kp_min, kp_max = kp[nonempty[0]], kp[nonempty[-1]]
    ki_min, ki_max = min(all_ends), max(all_ends)
    step = kp[1] - kp[0]
    sx = max(kp_max - kp_min, step)
    sy = max(ki_max - ki_min, 1e-12 * max(1.0, abs(ki_max)))

    def distance(line_kp: FloatArray, line_rows: list, x: float, y: float) -> tuple[float, int]:
        best, arg = math.inf, -1
        for r, row in enumerate(line_rows):
            dx = (line_kp[r] - x) / sx
            d = abs(dx)
            for a, b in row:
                if a < y < b:
                    d = math.hypot(dx, min(y - a, b - y) / sy)
                    break
            if d < best:
                best, arg = d, r
        # beyond the grid everything is outside the region
        best = min(best, abs(x - (line_kp[0] - step)) / sx, abs(line_kp[-1] + step - x) / sx)
        return best, arg

    # candidates: interval midpoints on every line
    best = (-1.0, math.nan, math.nan)
    for r in nonempty:
        for a, b in rows[r]:
            for frac in (0.25, 0.5, 0.75):
                y = a + frac * (b - a)
                d, _ = distance(kp, rows, kp[r], y)
                if d > best[0]:
                    best = (d, float(kp[r]), float(y))
    d0, x0, y0 = best
    # refine on a finer local set of lines
    half = max(d0 * sx * 1.5, 3 * step)
    kp_fine = np.linspace(x0 - half, x0 + half, 61)
    res_f = lines.evaluate(kp_fine, gm=gm)
    rows_f = [[(a, b) for a, b, _, _ in row] for row in res_f.inter]
    kp_all = np.concatenate([kp, kp_fine])
    order = np.argsort(kp_all)
    rows_all = [(rows + rows_f)[i] for i in order]
    kp_all = kp_all[order]

    def neg(v: FloatArray) -> float:
        return -distance(kp_all, rows_all, float(v[0]), float(v[1]))[0]

    sol = scipy.optimize.minimize(
        neg,
        np.array([x0, y0]),
        method="Nelder-Mead",
        options={"xatol": 1e-4 * sx, "fatol": 1e-6, "initial_simplex": np.array(
            [[x0, y0], [x0 + 0.1 * half, y0], [x0, y0 + 0.05 * sy]])},
    )
    x1, y1 = float(sol.x[0]), float(sol.x[1])
    d1 = -float(sol.fun)
    if d1 < d0:
        x1, y1, d1 = x0, y0, d0
    # binding: the interval end nearest to the centre on the line of the nearest boundary point
    _, r = distance(kp_all, rows_all, x1, y1)
    res_b = lines.evaluate(np.array([kp_all[r]]), gm=gm)
    plant, con, freq = "", "region edge", math.nan
    ends = [(abs(v - y1), src) for a, b, slo, shi in res_b.inter[0] for v, src in
            ((a, slo), (b, shi))]
    if ends:
        plant, con, freq = lines.source_info(res_b, min(ends, key=lambda e: e[0])[1])
    return Optimum(
        kp=x1,
        ki=y1,
        feasible=True,
        criterion="center",
        binding_plant=plant,
        binding_constraint=con,
        binding_frequency=freq,
        active=_active_at(prep, x1, y1),
        distance=d1,
        gain_margin_floor=gm,
        kp_range=(float(kp_lo), float(kp_hi)),
        n_frequencies=tuple(int(sp.omega.size) for sp in prep.plants),
    )
