"""Figures of merit of closed-loop responses: prediction-error indices (eq. 50) and step figures.

* :func:`prediction_error_indices` — ``e_rms = sqrt(Σ e²/N)`` and ``e_pk-pk = max e − min e`` of
  the difference of two responses on the same time grid (Table 3 of the paper);
* :func:`step_response_metrics` — overshoot, rise time, settling time, peak of a set-point step
  (Fig. 22 left, Fig. 23);
* :func:`disturbance_response_metrics` — peak deviation, settling time and the integral error
  ``IE = ∫ e dt`` (eq. 35: ``IE = −d/ki`` for a PI loop and an input step ``d``) of an
  input-disturbance step (Fig. 22 right, Fig. 24);
* :func:`resample` — linear interpolation of a response onto another time grid (use it before
  comparing records of different rates: the indices refuse misaligned grids).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ControlError

__all__ = [
    "DisturbanceMetrics",
    "PredictionErrorIndices",
    "StepMetrics",
    "disturbance_response_metrics",
    "prediction_error",
    "prediction_error_indices",
    "resample",
    "step_response_metrics",
]

FloatArray = NDArray[np.float64]

#: Relative tolerance (of the sample time) for two time grids to count as the same.
TIME_TOLERANCE = 1e-6


def _series(values: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        msg = f"{name} must be a non-empty 1-D array, got shape {arr.shape}."
        raise ControlError(msg)
    if not np.all(np.isfinite(arr)):
        msg = f"{name} contains NaN or infinite samples."
        raise ControlError(msg)
    return arr


def _time(time: ArrayLike, n: int, name: str) -> FloatArray:
    t = _series(time, name)
    if t.size != n:
        msg = f"{name} has {t.size} samples but the response has {n}."
        raise ControlError(msg)
    if t.size > 1 and not np.all(np.diff(t) > 0.0):
        msg = f"{name} must be strictly increasing."
        raise ControlError(msg)
    return t


@dataclass(frozen=True)
class PredictionErrorIndices:
    """Indices of eq. (50) of a prediction error e = measured − predicted.

    Attributes
    ----------
    rms : float
        ``sqrt(Σ e² / N)`` (unit of the responses).
    peak_to_peak : float
        ``max e − min e``.
    n_samples : int
        N.
    """

    rms: float
    peak_to_peak: float
    n_samples: int


def prediction_error(
    measured: ArrayLike,
    predicted: ArrayLike,
    *,
    time: ArrayLike | None = None,
    predicted_time: ArrayLike | None = None,
) -> FloatArray:
    """``e[k] = measured[k] − predicted[k]`` after checking that both share one time grid.

    Parameters
    ----------
    measured, predicted : array_like
        Responses, shape (N,) each.
    time, predicted_time : array_like, optional
        Their time stamps [s], shape (N,); when both are given they must agree to
        ``TIME_TOLERANCE`` of the sample time (otherwise :func:`resample` first).

    Raises
    ------
    ControlError
        On different lengths, non-finite samples or misaligned time grids.
    """
    a = _series(measured, "Measured response")
    b = _series(predicted, "Predicted response")
    if a.size != b.size:
        msg = (
            f"Responses have different lengths ({a.size} and {b.size} samples); resample one onto "
            "the other's time grid first."
        )
        raise ControlError(msg)
    if (time is None) != (predicted_time is None):
        msg = "Give both time and predicted_time, or neither."
        raise ControlError(msg)
    if time is not None and predicted_time is not None:
        ta = _time(time, a.size, "Measured time")
        tb = _time(predicted_time, b.size, "Predicted time")
        step = float(np.min(np.diff(ta))) if ta.size > 1 else 1.0
        worst = float(np.max(np.abs(ta - tb)))
        if worst > TIME_TOLERANCE * step:
            msg = (
                f"Time grids are not aligned (largest offset {worst!r} s, sample time "
                f"{step!r} s); resample one response onto the other's grid first."
            )
            raise ControlError(msg)
    return a - b


def prediction_error_indices(
    measured: ArrayLike,
    predicted: ArrayLike,
    *,
    time: ArrayLike | None = None,
    predicted_time: ArrayLike | None = None,
) -> PredictionErrorIndices:
    """e_rms and e_pk-pk of eq. (50) for ``e = measured − predicted``.

    Implements eq. (50): ``e_rms = sqrt(Σ_k e²(k) / N)``, ``e_pk-pk = max_k e(k) − min_k e(k)``.
    Arguments and errors as for :func:`prediction_error`.
    """
    e = prediction_error(measured, predicted, time=time, predicted_time=predicted_time)
    return PredictionErrorIndices(
        rms=float(np.sqrt(np.mean(e * e))),
        peak_to_peak=float(np.max(e) - np.min(e)),
        n_samples=int(e.size),
    )


def resample(time: ArrayLike, values: ArrayLike, new_time: ArrayLike) -> FloatArray:
    """Linear interpolation of ``values(time)`` onto ``new_time`` (inside the record only).

    Raises :class:`ControlError` if ``new_time`` leaves ``[time[0], time[-1]]``.
    """
    v = _series(values, "Values")
    t = _time(time, v.size, "Time")
    tn = _series(new_time, "New time")
    if tn.min() < t[0] or tn.max() > t[-1]:
        msg = (
            f"New time grid [{tn.min()!r}, {tn.max()!r}] s leaves the record "
            f"[{t[0]!r}, {t[-1]!r}] s; no extrapolation."
        )
        raise ControlError(msg)
    return np.interp(tn, t, v)


# ------------------------------------------------------------------- step figures
@dataclass(frozen=True)
class StepMetrics:
    """Figures of a step response (times from the step instant) [s, response unit].

    Attributes
    ----------
    initial_value, final_value : float
        Levels before and after the step; ``amplitude = final − initial``.
    peak_value : float
        Extreme value in the direction of the step.
    peak_time : float
        Time of the peak after the step [s].
    overshoot : float
        ``max(0, (peak − final)/amplitude)`` as a fraction (0.1 = 10 %).
    undershoot : float
        ``max(0, −(min − initial)/amplitude)`` (excursion opposite to the step), fraction.
    rise_time : float
        From the first crossing of ``initial + lo·amplitude`` to that of ``hi·amplitude`` [s],
        linearly interpolated; NaN if not reached.
    settling_time : float
        Last exit of the band ``|y − final| ≤ threshold·|amplitude|`` [s], interpolated; NaN if
        the response is still outside at the end of the record.
    """

    initial_value: float
    final_value: float
    peak_value: float
    peak_time: float
    overshoot: float
    undershoot: float
    rise_time: float
    settling_time: float


def _crossing(t: FloatArray, y: FloatArray, level: float) -> float:
    """First time ``y`` reaches ``level`` (from below), linearly interpolated; NaN if never."""
    above = np.nonzero(y >= level)[0]
    if above.size == 0:
        return math.nan
    j = int(above[0])
    if j == 0:
        return float(t[0])
    y0, y1 = y[j - 1], y[j]
    return float(t[j - 1] + (level - y0) / (y1 - y0) * (t[j] - t[j - 1]))


def _after_step(
    time: ArrayLike, response: ArrayLike, step_time: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    y_all = _series(response, "Response")
    t_all = _time(time, y_all.size, "Time")
    if not math.isfinite(step_time):
        msg = f"Step time must be finite, got {step_time!r}."
        raise ControlError(msg)
    keep = t_all >= step_time - TIME_TOLERANCE * (t_all[1] - t_all[0] if t_all.size > 1 else 1.0)
    if np.count_nonzero(keep) < 2:
        msg = f"Response needs at least 2 samples after the step time {step_time!r} s."
        raise ControlError(msg)
    return t_all, y_all, t_all[keep] - step_time, y_all[keep]


def _settling(t: FloatArray, dev: FloatArray, band: float) -> float:
    outside = np.nonzero(dev > band)[0]
    if outside.size == 0:
        return 0.0
    j = int(outside[-1])
    if j == dev.size - 1:
        return math.nan
    d0, d1 = dev[j], dev[j + 1]
    return float(t[j] + (d0 - band) / (d0 - d1) * (t[j + 1] - t[j]))


def step_response_metrics(
    time: ArrayLike,
    response: ArrayLike,
    *,
    step_time: float = 0.0,
    initial_value: float | None = None,
    final_value: float | None = None,
    settling_threshold: float = 0.02,
    rise_time_limits: tuple[float, float] = (0.1, 0.9),
) -> StepMetrics:
    """Overshoot, rise time, settling time and peak of a step response.

    Parameters
    ----------
    time, response : array_like
        Time stamps [s] and response, shape (N,) each.
    step_time : float
        Instant of the step [s]; times in the result are counted from it.
    initial_value : float, optional
        Level before the step; the last sample before ``step_time`` (or the first sample).
    final_value : float, optional
        Level after the step; the last sample by default.
    settling_threshold : float
        Band half-width as a fraction of ``|amplitude|`` (0.02 = 2 %).
    rise_time_limits : (float, float)
        Fractions of the amplitude between which the rise time is measured.

    Raises
    ------
    ControlError
        On malformed data, a zero amplitude, or out-of-range options.
    """
    t_all, y_all, t, y = _after_step(time, response, step_time)
    lo, hi = rise_time_limits
    if not (0.0 <= lo < hi <= 1.0):
        msg = f"Rise time limits must satisfy 0 <= lo < hi <= 1, got {rise_time_limits!r}."
        raise ControlError(msg)
    if not (math.isfinite(settling_threshold) and 0.0 < settling_threshold < 1.0):
        msg = f"Settling threshold must lie in (0, 1), got {settling_threshold!r}."
        raise ControlError(msg)
    if initial_value is None:
        before = np.nonzero(t_all < step_time)[0]
        initial_value = float(y_all[before[-1]] if before.size else y_all[0])
    if final_value is None:
        final_value = float(y[-1])
    amplitude = final_value - initial_value
    if not (math.isfinite(amplitude) and amplitude != 0.0):
        msg = (
            f"Step amplitude (final {final_value!r} − initial {initial_value!r}) must be "
            "non-zero; use disturbance_response_metrics for a regulation response."
        )
        raise ControlError(msg)
    sign = 1.0 if amplitude > 0.0 else -1.0
    x = sign * (y - initial_value) / abs(amplitude)  # normalised: 0 -> 1
    j = int(np.argmax(x))
    rise = _crossing(t, x, hi) - _crossing(t, x, lo)
    return StepMetrics(
        initial_value=float(initial_value),
        final_value=float(final_value),
        peak_value=float(y[j]),
        peak_time=float(t[j]),
        overshoot=float(max(0.0, x[j] - 1.0)),
        undershoot=float(max(0.0, -np.min(x))),
        rise_time=float(rise),
        settling_time=_settling(t, np.abs(x - 1.0), settling_threshold),
    )


@dataclass(frozen=True)
class DisturbanceMetrics:
    """Figures of a regulation response to a step disturbance (times from the step) [s].

    Attributes
    ----------
    peak_deviation : float
        Largest ``|y − setpoint|`` after the step.
    peak_time : float
        Its time [s].
    settling_time : float
        Last exit of the band ``|y − setpoint| ≤ band`` [s]; NaN if not settled in the record.
    integral_error : float
        ``IE = ∫ (setpoint − y) dt`` after the step (eq. 35), rectangle rule ``T Σ e`` [unit·s].
    integral_absolute_error : float
        ``∫ |setpoint − y| dt`` after the step, same rule.
    """

    peak_deviation: float
    peak_time: float
    settling_time: float
    integral_error: float
    integral_absolute_error: float


def disturbance_response_metrics(
    time: ArrayLike,
    response: ArrayLike,
    *,
    band: float,
    step_time: float = 0.0,
    setpoint: float = 0.0,
) -> DisturbanceMetrics:
    """Peak deviation, settling time and integral errors of a disturbance-rejection response.

    Parameters
    ----------
    time, response : array_like
        Time stamps [s] (uniform for the integrals) and response, shape (N,) each.
    band : float
        Absolute settling band around the set-point (response unit), > 0.
    step_time : float
        Instant of the disturbance step [s].
    setpoint : float
        Regulated level.
    """
    if not (math.isfinite(band) and band > 0.0):
        msg = f"Settling band must be a positive finite number, got {band!r}."
        raise ControlError(msg)
    _, _, t, y = _after_step(time, response, step_time)
    e = setpoint - y
    dev = np.abs(e)
    j = int(np.argmax(dev))
    dt = float(t[1] - t[0])
    return DisturbanceMetrics(
        peak_deviation=float(dev[j]),
        peak_time=float(t[j]),
        settling_time=_settling(t, dev, band),
        integral_error=float(dt * np.sum(e)),
        integral_absolute_error=float(dt * np.sum(dev)),
    )
