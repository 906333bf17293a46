"""Non-parametric FRF from periodic data: averaged spectra, (co)variances, FRF and its variance.

Implements sec. 2.4.2, eqs. (21)-(28) of [1]. The records of the input u, the outputs y (several
at once, e.g. ``motor_velocity`` and ``arm_acceleration``) and optionally the known excitation r
are cut into periods of N samples; the first periods (transient) are discarded; each remaining
period ``l = 1..M`` gives the DFT at the excited lines ``U^[l](w_k)``, ``Y^[l](w_k)``; then

* sample means (21) and (co)variances (22)-(24),
* the FRF (25) ``P = Ybar / Ubar``, or in closed loop with the reference,
  ``P = S_yr / S_ur`` with ``S_xr = mean_l(X^[l] / R^[l])``: the known excitation is the only
  signal uncorrelated with the loop's noise, so the estimate is that of the plant, not of the loop,
* the FRF variance (28) and confidence circles,
* the input bias indicator of (26) (input SNR), a transient/drift score per line, leakage and
  distortion levels per signal.

:func:`estimate_frf` works on whole records; :class:`StreamingFrf` is fed sample by sample or block
by block, updates its statistics after every completed period, and gives the same estimate
(running sums versus two-pass sums: equal to rounding).

DFT convention: ``X(w_k) = (2/N) sum_n x[n] e^{-j 2 pi l_k n / N}``, so a cosine of amplitude A at
line l_k has ``|X| = A`` (signal units).

References
----------
.. [1] J. Goubej et al., Appl. Sci. 11 (2021) 3689, sec. 2.4.2, eqs. (21)-(28).
.. [2] R. Pintelon, J. Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed.,
   Wiley-IEEE Press, 2012, sec. 2.5 and ch. 7 (periodic excitation, closed loop, uncertainty
   circles with the F distribution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import IdentificationError
from flexarm_ros.ident.multisine import MultisineDesign, check_lines
from flexarm_ros.io.frf_file import FrfData, FrfFlag

__all__ = [
    "FrfEstimate",
    "StreamingFrf",
    "estimate_frf",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
IntArray = NDArray[np.int64]

#: Relative level below which a line of the (reference-normalised) input counts as not excited.
NO_EXCITATION_LEVEL = 1e-6
#: Probability of a false TRANSIENT flag per line under steady state.
TRANSIENT_FALSE_ALARM = 1e-6
#: Relative noise floor of the drift score (trends below 1e-10 of the line are ignored).
_DRIFT_FLOOR = 1e-10
#: Relative tolerance of the reference's periodicity check.
_REFERENCE_TOL = 1e-6


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class FrfEstimate:
    """The non-parametric FRF of p outputs to one input from M periods, eqs. (21)-(28) of [1].

    Attributes
    ----------
    omega : ndarray
        Line frequencies [rad/s], shape (L,).
    lines : ndarray of int
        DFT bins of the lines, shape (L,).
    sample_rate : float
        Sample rate [Hz].
    period_samples : int
        Samples per period N.
    periods : int
        Number M of averaged periods.
    transient_periods : int
        Periods discarded at the start.
    frf : ndarray
        FRF (25), shape (p, L), output unit per input unit; NaN where flagged NO_EXCITATION.
    variance : ndarray
        Variance of the FRF (28), shape (p, L).
    input_mean, output_mean : ndarray
        Averaged spectra (21) ``Ubar`` (L,) and ``Ybar`` (p, L) [signal units].
    input_variance, output_variance : ndarray
        Sample variances (22), (23) of one period's spectrum, shapes (L,), (p, L).
    covariance : ndarray
        Sample covariance (24) ``sigma_YU^2``, with the conjugate on U, shape (p, L).
    snr_input, snr_output : ndarray
        Per-period power SNR ``|Xbar|^2 / sigma_X^2`` per line, shapes (L,), (p, L)
        (``inf`` for noiseless data); the averaged spectrum's SNR is M times larger.
    transient_input, transient_output : ndarray
        Transient score per line, shapes (L,), (p, L): the ratio of the period-to-period scatter
        in the first half of the averaged periods to that in the second half (F distributed,
        about 1, in steady state; large when a transient decays during averaging); NaN when
        M < 4.
    period_deviation_input, period_deviation_output : ndarray
        Per averaged period, shapes (M,), (p, M): the mean over lines of
        ``|X^[l] - Xbar_2|^2 / s_2^2`` with mean and scatter of the second half of the periods
        (about 1 in steady state): the first periods stand out while a transient decays, which
        tells how many more to discard.
    drift_input, drift_output : ndarray
        Drift score per line, shapes (L,), (p, L): F statistic of a linear trend of the period
        spectra across the M periods against the residual scatter (F(2, 2(M-2)) in steady state;
        large for slow transients or drifting dynamics); NaN when M < 3.
    leakage_input : float
        RMS of the averaged input spectrum at the non-excited bins over its RMS at the lines
        (transients, noise, nonlinear distortion, wrong period all raise it).
    leakage_output : ndarray
        The same per output, shape (p,).
    distortion_input : float
        Level at the detection lines of an odd / random-odd design relative to the excited lines
        (NaN without detection lines).
    distortion_output : ndarray
        The same per output, shape (p,).
    flags : ndarray of int
        :class:`FrfFlag` bits per output and line, shape (p, L).
    input_name : str
        Name of the input.
    output_names : tuple of str
        Names of the outputs.
    reference_used : bool
        Whether the FRF is ``S_yr / S_ur`` with the known excitation as reference.
    """

    omega: FloatArray
    lines: IntArray
    sample_rate: float
    period_samples: int
    periods: int
    transient_periods: int
    frf: ComplexArray
    variance: FloatArray
    input_mean: ComplexArray
    output_mean: ComplexArray
    input_variance: FloatArray
    output_variance: FloatArray
    covariance: ComplexArray
    snr_input: FloatArray
    snr_output: FloatArray
    transient_input: FloatArray
    transient_output: FloatArray
    period_deviation_input: FloatArray
    period_deviation_output: FloatArray
    drift_input: FloatArray
    drift_output: FloatArray
    leakage_input: float
    leakage_output: FloatArray
    distortion_input: float
    distortion_output: FloatArray
    flags: IntArray
    input_name: str
    output_names: tuple[str, ...]
    reference_used: bool

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return int(self.frf.shape[0])

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Lines with a defined FRF (not flagged NO_EXCITATION), shape (p, L)."""
        return (self.flags & FrfFlag.NO_EXCITATION) == 0

    def output_index(self, name: str) -> int:
        """Row of the output called ``name``; raises :class:`IdentificationError` if absent."""
        try:
            return self.output_names.index(name)
        except ValueError as err:
            msg = f"The FRF has no output {name!r}; outputs are {self.output_names!r}."
            raise IdentificationError(msg) from err

    def confidence_radius(self, level: float = 0.95) -> FloatArray:
        """Radius of the confidence circle around each FRF value, shape (p, L).

        The true response lies within the circle with probability ``level``:
        ``|P - P_hat|^2 / sigma_P^2`` follows an F(2, 2(M-1)) distribution when the variance is
        estimated from M periods [2], so ``r = sigma_P sqrt(F^-1(level; 2, 2(M-1)))``
        (``sigma_P sqrt(-ln(1 - level))`` for large M).
        """
        if not (0.0 < level < 1.0):
            msg = f"The confidence level must lie in (0, 1), got {level!r}."
            raise IdentificationError(msg)
        factor = float(scipy.stats.f.ppf(level, 2, 2 * (self.periods - 1)))
        return np.sqrt(self.variance * factor)

    def magnitude_bounds(self, level: float = 0.95) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of ``|P|`` from the confidence circles, each shape (p, L)."""
        radius = self.confidence_radius(level)
        mag = np.abs(self.frf)
        return np.maximum(mag - radius, 0.0), mag + radius

    def to_frf_data(
        self,
        *,
        load_position: float | None = None,
        input_unit: str = "",
        output_units: tuple[str, ...] | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> FrfData:
        """The FRF as :class:`~flexarm_ros.io.frf_file.FrfData` for :func:`save_frf`."""
        extra = {
            "transient_periods": self.transient_periods,
            "reference_used": self.reference_used,
            "leakage_input": _json_float(self.leakage_input),
            "leakage_output": [_json_float(v) for v in self.leakage_output],
        }
        extra.update(metadata or {})
        return FrfData(
            omega=self.omega,
            frf=self.frf,
            variance=self.variance,
            periods=self.periods,
            sample_rate=self.sample_rate,
            input_name=self.input_name,
            output_names=self.output_names,
            input_unit=input_unit,
            output_units=output_units or ("",) * self.n_outputs,
            load_position=load_position,
            lines=self.lines,
            period_samples=self.period_samples,
            flags=self.flags,
            metadata=extra,
        )


def _json_float(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


# --------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class _Statistics:
    """Sufficient statistics of M period spectra of S = 1 + p signals (row 0 = input)."""

    periods: int
    mean: ComplexArray  # (S, L) mean of the (reference-normalised) line spectra, eq. (21)
    sum_squares: FloatArray  # (S, L) sum_l |X_l - Xbar|^2
    cross: ComplexArray  # (p, L) sum_l (Y_l - Ybar) conj(U_l - Ubar)
    trend: ComplexArray  # (S, L) sum_l (l - lbar) X_l
    history: ComplexArray  # (S, M, L) the period line spectra (for the transient test)
    full_mean: ComplexArray  # (S, N//2+1) mean raw spectrum over all bins
    reference: ComplexArray | None  # (L,) reference line spectrum (identical every period)


def _grid(
    design: MultisineDesign | None,
    lines: ArrayLike | None,
    period_samples: int | None,
    sample_rate: float | None,
    detection_lines: ArrayLike | None,
) -> tuple[IntArray, int, float, IntArray, IntArray]:
    """Resolve (lines, N, fs, detection lines, excited lines) from a design or explicit values."""
    if design is not None:
        if not isinstance(design, MultisineDesign):
            msg = f"design must be a MultisineDesign, got {type(design).__name__!r}."
            raise IdentificationError(msg)
        for name, value, own in (
            ("period_samples", period_samples, design.period_samples),
            ("sample_rate", sample_rate, design.sample_rate),
        ):
            if value is not None and value != own:
                msg = f"{name}={value!r} contradicts the design's {name}={own!r}."
                raise IdentificationError(msg)
        n = design.period_samples
        fs = design.sample_rate
        grid_lines = np.asarray(design.lines if lines is None else lines)
        det = np.asarray(design.detection_lines if detection_lines is None else detection_lines)
    else:
        if lines is None or period_samples is None or sample_rate is None:
            msg = "Give a design, or lines, period_samples and sample_rate."
            raise IdentificationError(msg)
        if isinstance(period_samples, bool) or not isinstance(period_samples, (int, np.integer)):
            msg = (
                "period_samples must be an integer number of samples, "
                f"got {period_samples!r}."
            )
            raise IdentificationError(msg)
        n = int(period_samples)
        if n < 4:
            msg = f"period_samples must be at least 4, got {n!r}."
            raise IdentificationError(msg)
        fs = float(sample_rate)
        if not (math.isfinite(fs) and fs > 0):
            msg = f"sample_rate must be a positive finite number [Hz], got {sample_rate!r}."
            raise IdentificationError(msg)
        grid_lines = np.asarray(lines)
        det = np.asarray([] if detection_lines is None else detection_lines, dtype=np.int64)
    checked = check_lines(grid_lines, n)
    det = check_lines(det, n, name="detection_lines") if det.size else det.astype(np.int64)
    excited = design.line_array if design is not None else checked
    return checked, n, fs, det, np.union1d(excited, checked)


def _check_finite(name: str, values: NDArray[Any], offset: int = 0) -> None:
    bad = ~np.isfinite(values)
    if np.any(bad):
        where = np.argwhere(bad)[0]
        index = int(where[-1]) + offset
        row = f" (row {int(where[0])})" if values.ndim == 2 else ""
        msg = (
            f"{name} contain(s) a non-finite sample ({float(values[tuple(where)])!r}) at index "
            f"{index}{row}; "
            "NaN or dropped samples must be removed before FRF estimation."
        )
        raise IdentificationError(msg)


def _check_consecutive(index: IntArray, offset: int = 0) -> None:
    steps = np.diff(index)
    bad = np.flatnonzero(steps != 1)
    if bad.size:
        i = int(bad[0])
        gap = int(steps[i])
        what = f"{gap - 1} sample(s) dropped" if gap > 1 else "repeated or out-of-order samples"
        msg = (
            f"The sample index jumps from {int(index[i])} to {int(index[i + 1])} at position "
            f"{i + 1 + offset} ({what}); periodic averaging needs a gap-free record."
        )
        raise IdentificationError(msg)


def _indices_from(
    sample_index: ArrayLike | None, timestamps: ArrayLike | None, count: int, fs: float
) -> IntArray | None:
    if sample_index is not None and timestamps is not None:
        msg = "Give sample_index or timestamps, not both."
        raise IdentificationError(msg)
    if sample_index is not None:
        idx = np.asarray(sample_index)
        if idx.shape != (count,) or not np.issubdtype(idx.dtype, np.integer):
            msg = f"sample_index must be {count} integers, got {idx.dtype} {idx.shape}."
            raise IdentificationError(msg)
        return idx.astype(np.int64)
    if timestamps is not None:
        t = np.asarray(timestamps, dtype=float)
        if t.shape != (count,):
            msg = f"timestamps expected shape ({count},) but found {t.shape}."
            raise IdentificationError(msg)
        _check_finite("timestamps", t)
        k = t * fs
        idx = np.round(k).astype(np.int64)
        jitter = np.abs(k - idx)
        if np.any(jitter > 0.25):
            i = int(np.argmax(jitter))
            msg = (
                f"timestamps are off the sample grid of {fs!r} Hz (sample {i} at "
                f"{t[i]!r} s is {jitter[i]:.2f} samples away from a grid point)."
            )
            raise IdentificationError(msg)
        return idx
    return None


def _signals(u: ArrayLike, y: ArrayLike, reference: ArrayLike | None) -> tuple[
    FloatArray, FloatArray | None
]:
    """Stack input and outputs as (1 + p, n); validate shapes and finiteness."""
    uu = np.asarray(u, dtype=float)
    if uu.ndim != 1:
        msg = f"The input u must be 1-D (n,), found shape {uu.shape}."
        raise IdentificationError(msg)
    yy = np.asarray(y, dtype=float)
    if yy.ndim == 1:
        yy = yy[None, :]
    if yy.ndim != 2 or yy.shape[1] != uu.size:
        msg = f"The outputs y expected shape (p, {uu.size}) but found {np.shape(y)}."
        raise IdentificationError(msg)
    _check_finite("The input u", uu)
    _check_finite("The outputs y", yy)
    rr = None
    if reference is not None:
        rr = np.asarray(reference, dtype=float)
        if rr.shape != uu.shape:
            msg = f"The reference expected shape {uu.shape} but found {rr.shape}."
            raise IdentificationError(msg)
        _check_finite("The reference", rr)
    return np.vstack([uu[None, :], yy]), rr


def _check_reference_periodic(spectra: ComplexArray, first: ComplexArray, period: int) -> None:
    """Raise unless the reference line spectrum of a period equals that of the first period."""
    scale = float(np.max(np.abs(first)))
    deviation = float(np.max(np.abs(spectra - first), initial=0.0))
    if scale == 0.0 or deviation > _REFERENCE_TOL * scale:
        msg = (
            f"The reference is not periodic with the given period: its spectrum in period "
            f"{period} differs from the first averaged period by "
            f"{deviation / max(scale, 1e-300):.3g} relative; samples were dropped or "
            "period_samples is wrong."
        )
        raise IdentificationError(msg)


def _assemble(
    stats: _Statistics,
    *,
    lines: IntArray,
    period_samples: int,
    sample_rate: float,
    transient_periods: int,
    detection_lines: IntArray,
    excited_lines: IntArray,
    input_name: str,
    output_names: tuple[str, ...],
    min_input_snr: float,
) -> FrfEstimate:
    """FRF, variance, indicators and flags from the sufficient statistics."""
    m = stats.periods
    mean = stats.mean
    var = stats.sum_squares / (m - 1)  # eqs. (22), (23)
    cov = stats.cross / (m - 1)  # eq. (24), conjugate on U
    u_bar, y_bar = mean[0], mean[1:]
    var_u, var_y = var[0], var[1:]
    scale_u = np.abs(u_bar)
    level = NO_EXCITATION_LEVEL * float(np.max(scale_u, initial=0.0))
    unexcited = ~(scale_u > level)
    if stats.reference is not None:
        ref_mag = np.abs(stats.reference)
        unexcited |= ~(ref_mag > NO_EXCITATION_LEVEL * float(np.max(ref_mag)))
    with np.errstate(divide="ignore", invalid="ignore"):
        frf = y_bar / u_bar  # eq. (25): P = Ybar/Ubar, or S_yr/S_ur with the reference
        # eq. (28) multiplied out (|P|^2 sigma_Y^2/|Y|^2 = sigma_Y^2/|U|^2 ...), which stays
        # defined where Ybar = 0.
        variance = (
            var_y / scale_u**2
            + np.abs(frf) ** 2 * var_u / scale_u**2
            - 2.0 * np.real(np.conj(frf) * cov) / scale_u**2
        ) / m
        snr = np.abs(mean) ** 2 / var
    variance = np.maximum(variance, 0.0)
    frf = np.where(unexcited[None, :], np.nan + 0j, frf)
    variance = np.where(unexcited[None, :], np.nan, variance)

    # Drift and transient scores (F statistics in steady state) and per-period deviations.
    floor = (_DRIFT_FLOOR * np.abs(mean)) ** 2 + 1e-300
    drift = np.full(mean.shape, np.nan)
    drift_threshold = math.inf
    if m >= 3:
        # Linear trend across the periods against the residual scatter: F(2, 2(M-2)).
        s_ll = m * (m * m - 1) / 12.0
        explained = np.abs(stats.trend) ** 2 / s_ll
        residual = np.maximum(stats.sum_squares - explained, 0.0) / (m - 2)
        drift = explained / np.maximum(residual, floor)
        drift_threshold = float(scipy.stats.f.isf(TRANSIENT_FALSE_ALARM, 2, 2 * (m - 2)))
    transient_score, period_dev, transient_threshold = _transient_test(stats.history, floor)

    flags = np.zeros(y_bar.shape, dtype=np.int64)
    flags[:, unexcited] |= int(FrfFlag.NO_EXCITATION)
    with np.errstate(invalid="ignore"):
        low_snr = (m * snr[0] < min_input_snr) & ~unexcited
    flags[:, low_snr] |= int(FrfFlag.LOW_INPUT_SNR)
    if m >= 3:
        hit = (drift > drift_threshold) | (transient_score > transient_threshold)
        transient = hit[1:] | hit[0][None, :]
        flags[transient & ~unexcited[None, :]] |= int(FrfFlag.TRANSIENT)

    # Leakage and distortion levels of the averaged raw spectra.
    n_bins = period_samples // 2 + 1
    excited = np.zeros(n_bins, dtype=bool)
    excited[lines] = True
    detect = np.zeros(n_bins, dtype=bool)
    detect[detection_lines] = True
    others = ~excited & ~detect
    others[excited_lines] = False  # lines of the excitation left out of this estimate
    others[0] = False
    power = np.abs(stats.full_mean) ** 2
    excited_rms = np.sqrt(np.mean(power[:, excited], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        leakage = (
            np.sqrt(np.mean(power[:, others], axis=1)) / excited_rms
            if np.any(others) else np.full(power.shape[0], np.nan)
        )
        distortion = (
            np.sqrt(np.mean(power[:, detect], axis=1)) / excited_rms
            if np.any(detect) else np.full(power.shape[0], np.nan)
        )

    # Report the averaged spectra in signal units (undo the reference normalisation).
    ref = stats.reference if stats.reference is not None else np.ones(lines.size)
    mean_units = mean * ref[None, :]
    var_units = var * np.abs(ref[None, :]) ** 2
    cov_units = cov * np.abs(ref[None, :]) ** 2
    omega = 2.0 * np.pi * lines * sample_rate / period_samples
    return FrfEstimate(
        omega=omega,
        lines=lines.copy(),
        sample_rate=sample_rate,
        period_samples=period_samples,
        periods=m,
        transient_periods=transient_periods,
        frf=frf,
        variance=variance,
        input_mean=mean_units[0],
        output_mean=mean_units[1:],
        input_variance=var_units[0],
        output_variance=var_units[1:],
        covariance=cov_units,
        snr_input=snr[0],
        snr_output=snr[1:],
        transient_input=transient_score[0],
        transient_output=transient_score[1:],
        period_deviation_input=period_dev[0],
        period_deviation_output=period_dev[1:],
        drift_input=drift[0],
        drift_output=drift[1:],
        leakage_input=float(leakage[0]),
        leakage_output=leakage[1:],
        distortion_input=float(distortion[0]),
        distortion_output=distortion[1:],
        flags=flags,
        input_name=input_name,
        output_names=output_names,
        reference_used=stats.reference is not None,
    )


def _transient_test(
    history: ComplexArray, floor: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """Half-split variance ratio per line and per-period deviations, from (S, M, L) spectra.

    Returns the scores (S, L), the period deviations (S, M) and the score's flag threshold
    (false alarm :data:`TRANSIENT_FALSE_ALARM` per line under steady state).
    """
    s, m, n_lines = history.shape
    if m < 4:
        return np.full((s, n_lines), np.nan), np.full((s, m), np.nan), math.inf
    m1 = m // 2
    m2 = m - m1
    first, second = history[:, :m1], history[:, m1:]
    var1 = np.sum(np.abs(first - first.mean(axis=1, keepdims=True)) ** 2, axis=1) / (m1 - 1)
    mean2 = second.mean(axis=1, keepdims=True)
    var2 = np.maximum(np.sum(np.abs(second - mean2) ** 2, axis=1) / (m2 - 1), floor)
    score = var1 / var2
    period_dev = np.mean(np.abs(history - mean2) ** 2 / var2[:, None, :], axis=2)
    threshold = float(scipy.stats.f.isf(TRANSIENT_FALSE_ALARM, 2 * (m1 - 1), 2 * (m2 - 1)))
    return score, period_dev, threshold


def _output_names(names: tuple[str, ...] | list[str] | None, p: int) -> tuple[str, ...]:
    if names is None:
        return tuple(f"y{i}" for i in range(p))
    out = tuple(str(v) for v in names)
    if len(out) != p:
        msg = f"output_names needs {p} names (one per output row), got {out!r}."
        raise IdentificationError(msg)
    return out


def _check_options(transient_periods: object, min_input_snr: object) -> int:
    if isinstance(transient_periods, bool) \
            or not isinstance(transient_periods, (int, np.integer)) or int(transient_periods) < 0:
        msg = f"transient_periods must be a non-negative integer, got {transient_periods!r}."
        raise IdentificationError(msg)
    if not isinstance(min_input_snr, (int, float)) or not min_input_snr >= 0:
        msg = f"min_input_snr must be a non-negative number, got {min_input_snr!r}."
        raise IdentificationError(msg)
    return int(transient_periods)


# --------------------------------------------------------------------------- batch
def estimate_frf(
    u: ArrayLike,
    y: ArrayLike,
    *,
    design: MultisineDesign | None = None,
    lines: ArrayLike | None = None,
    period_samples: int | None = None,
    sample_rate: float | None = None,
    reference: ArrayLike | None = None,
    transient_periods: int = 1,
    output_names: tuple[str, ...] | list[str] | None = None,
    input_name: str | None = None,
    sample_index: ArrayLike | None = None,
    timestamps: ArrayLike | None = None,
    detection_lines: ArrayLike | None = None,
    min_input_snr: float = 10.0,
) -> FrfEstimate:
    """Estimate the FRF from records of periodic data, eqs. (21)-(28) of [1].

    Parameters
    ----------
    u : array_like
        Plant input record (e.g. torque [N m]), shape (n,).
    y : array_like
        Output records, shape (p, n) (or (n,) for one output), e.g. rows ``motor_velocity``
        [rad/s] and ``arm_acceleration`` [m/s^2].
    design : MultisineDesign, optional
        The excitation; gives lines, period, sample rate and detection lines.
    lines, period_samples, sample_rate : optional
        DFT bins (L,), samples per period N and sample rate [Hz] when no design is given (or a
        subset of the design's lines).
    reference : array_like, optional
        The known excitation r, shape (n,). Then ``P = S_yr / S_ur`` (closed-loop measurement,
        excitation added at the plant input) and the reference's periodicity is checked.
    transient_periods : int
        Complete periods discarded at the start of the record.
    output_names : sequence of str, optional
        One name per output row.
    input_name : str, optional
        Name of the input (the design's ``signal_name`` by default).
    sample_index : array_like of int, optional
        Index k of every sample (as fed to :meth:`MultisineDesign.sample`), shape (n,): gaps
        (dropped samples) raise, and periods are aligned to ``k mod N = 0``.
    timestamps : array_like, optional
        Sample times [s], shape (n,), converted to indices ``round(t fs)`` (same checks).
    detection_lines : array_like of int, optional
        Non-excited bins used for the distortion level.
    min_input_snr : float
        Lines whose averaged input SNR ``M |Ubar|^2 / sigma_U^2`` is below this are flagged
        LOW_INPUT_SNR (the bias (26) is then above ``exp(-min_input_snr)``).

    Returns
    -------
    FrfEstimate

    Raises
    ------
    IdentificationError
        For lines at/above Nyquist, a non-integer period, NaN samples, dropped samples (seen in
        ``sample_index``/``timestamps`` or in a non-periodic reference), fewer than two
        periods after the transient, or inconsistent shapes.

    Notes
    -----
    Lines where the input (or reference) has no energy are flagged NO_EXCITATION and hold NaN.
    The covariance (24) is taken with the conjugate on U, which the variance (28) needs to be
    real: ``sigma_P^2 = (sigma_Y^2 + |P|^2 sigma_U^2 - 2 Re(conj(P) sigma_YU^2)) / (M |U|^2)``.
    """
    grid_lines, n, fs, det, excited = _grid(design, lines, period_samples, sample_rate,
                                            detection_lines)
    transient = _check_options(transient_periods, min_input_snr)
    data, ref = _signals(u, y, reference)
    count = data.shape[1]
    idx = _indices_from(sample_index, timestamps, count, fs)
    start = 0
    if idx is not None:
        _check_consecutive(idx)
        start = int((-idx[0]) % n) if count else 0
    total = (count - start) // n
    m = total - transient
    if m < 2:
        msg = (
            f"The record holds {total} complete period(s) of {n} samples; after discarding "
            f"transient_periods={transient} at least 2 must remain for the variance, got {m}."
        )
        raise IdentificationError(msg)
    first = start + transient * n
    block = data[:, first : first + m * n].reshape(data.shape[0], m, n)
    spectra = np.fft.rfft(block, axis=-1) * (2.0 / n)  # (S, M, N//2+1)
    x_lines = spectra[:, :, grid_lines]  # (S, M, L)
    ref_lines = None
    if ref is not None:
        r_spec = np.fft.rfft(ref[first : first + m * n].reshape(m, n), axis=-1)[:, grid_lines]
        r_spec *= 2.0 / n
        for period in range(1, m):
            _check_reference_periodic(r_spec[period], r_spec[0], period + transient)
        ref_lines = r_spec[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            x_lines = x_lines / r_spec[None, :, :]  # X^[l] / R^[l]: S_xr normalisation
        x_lines = np.where(np.isfinite(x_lines), x_lines, 0.0)
    mean = x_lines.mean(axis=1)  # eq. (21)
    dev = x_lines - mean[:, None, :]
    sum_squares = np.sum(np.abs(dev) ** 2, axis=1)
    cross = np.sum(dev[1:] * np.conj(dev[0])[None, :, :], axis=1)
    weights = np.arange(m) - (m - 1) / 2.0
    trend = np.einsum("m,sml->sl", weights, x_lines)
    stats = _Statistics(
        periods=m, mean=mean, sum_squares=sum_squares, cross=cross, trend=trend,
        history=x_lines,
        full_mean=spectra.mean(axis=1), reference=ref_lines,
    )
    return _assemble(
        stats, lines=grid_lines, period_samples=n, sample_rate=fs,
        transient_periods=transient, detection_lines=det, excited_lines=excited,
        input_name=input_name or (design.signal_name if design is not None else "u"),
        output_names=_output_names(output_names, data.shape[0] - 1),
        min_input_snr=float(min_input_snr),
    )


# --------------------------------------------------------------------------- streaming
class StreamingFrf:
    """FRF estimation fed sample by sample or block by block (eqs. (21)-(28) of [1]).

    Means, (co)variances and trends are updated after every completed period with running sums
    shifted by the first averaged period (numerically safe for nearly identical periods); only
    the line spectra of the averaged periods are kept (for the transient test), so memory grows
    by ``(1 + p) L`` complex numbers per period. :meth:`estimate` equals :func:`estimate_frf`
    (two-pass sums) on the same data to rounding.

    Parameters
    ----------
    lines : array_like of int
        Excited DFT bins, shape (L,).
    period_samples : int
        Samples per period N.
    sample_rate : float
        Sample rate [Hz].
    n_outputs : int
        Number of outputs p (or give ``output_names``).
    output_names : sequence of str, optional
        Output names (sets p).
    input_name : str
        Name of the input.
    transient_periods : int
        Completed periods discarded before averaging starts.
    use_reference : bool
        Whether :meth:`push` receives the reference r (closed loop, ``P = S_yr / S_ur``).
    detection_lines : array_like of int, optional
        Non-excited bins for the distortion level.
    min_input_snr : float
        Threshold of the LOW_INPUT_SNR flag (see :func:`estimate_frf`).
    on_gap : {'raise', 'skip_period'}
        What a gap in ``sample_index`` (dropped samples) does: raise (a lock-step record must be
        gap-free), or drop the periods it touches and go on from the next period boundary
        (real-time transport may lose samples; the excitation is periodic, so the periods
        after the gap are as good as before). Dropped periods count as completed
        (:attr:`periods_completed`, they took their time: a transient decays with time) and in
        :attr:`periods_skipped`, never in the averages.
    """

    def __init__(
        self,
        *,
        lines: ArrayLike,
        period_samples: int,
        sample_rate: float,
        n_outputs: int | None = None,
        output_names: tuple[str, ...] | list[str] | None = None,
        input_name: str = "u",
        transient_periods: int = 1,
        use_reference: bool = False,
        detection_lines: ArrayLike | None = None,
        min_input_snr: float = 10.0,
        on_gap: Literal["raise", "skip_period"] = "raise",
    ) -> None:
        if on_gap not in ("raise", "skip_period"):
            msg = f"on_gap must be 'raise' or 'skip_period', got {on_gap!r}."
            raise IdentificationError(msg)
        self.on_gap = on_gap
        grid = _grid(None, lines, period_samples, sample_rate, detection_lines)
        self.lines, self.period_samples, self.sample_rate, self.detection_lines, _ = grid
        self.transient_periods = _check_options(transient_periods, min_input_snr)
        if output_names is None:
            p = 1 if n_outputs is None else n_outputs
            if isinstance(p, bool) or not isinstance(p, int) or p < 1:
                msg = f"n_outputs must be a positive integer, got {n_outputs!r}."
                raise IdentificationError(msg)
            names = _output_names(None, p)
        else:
            names = tuple(str(v) for v in output_names)
            if not names or (n_outputs is not None and len(names) != n_outputs):
                msg = f"output_names {names!r} does not match n_outputs={n_outputs!r}."
                raise IdentificationError(msg)
        self.output_names = names
        self.input_name = str(input_name)
        self.use_reference = bool(use_reference)
        self.min_input_snr = float(min_input_snr)
        self._p = len(names)
        self.reset()

    @classmethod
    def from_design(
        cls,
        design: MultisineDesign,
        *,
        n_outputs: int | None = None,
        output_names: tuple[str, ...] | list[str] | None = None,
        transient_periods: int = 1,
        use_reference: bool = False,
        min_input_snr: float = 10.0,
        on_gap: Literal["raise", "skip_period"] = "raise",
    ) -> StreamingFrf:
        """An estimator for the lines, period and sample rate of ``design``."""
        if not isinstance(design, MultisineDesign):
            msg = f"design must be a MultisineDesign, got {type(design).__name__!r}."
            raise IdentificationError(msg)
        return cls(
            lines=design.lines, period_samples=design.period_samples,
            sample_rate=design.sample_rate, n_outputs=n_outputs, output_names=output_names,
            input_name=design.signal_name, transient_periods=transient_periods,
            use_reference=use_reference, detection_lines=design.detection_lines,
            min_input_snr=min_input_snr, on_gap=on_gap,
        )

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all data (keep the configuration)."""
        n = self.period_samples
        rows = 1 + self._p + (1 if self.use_reference else 0)
        self._buffer = np.zeros((rows, n))
        self._fill = 0
        self._next_index: int | None = None
        self._aligned = False
        self._skip = 0
        self._samples_seen = 0
        self._completed = 0
        self._used = 0
        self._skipped = 0
        s, n_lines = 1 + self._p, self.lines.size
        self._shift: ComplexArray | None = None  # K: first used period's line spectra (S, L)
        self._ref_first: ComplexArray | None = None
        self._sum = np.zeros((s, n_lines), dtype=complex)  # sum (X - K)
        self._sum_sq = np.zeros((s, n_lines))  # sum |X - K|^2
        self._sum_cross = np.zeros((self._p, n_lines), dtype=complex)  # sum (Y-K_Y) conj(U-K_U)
        self._sum_index = np.zeros((s, n_lines), dtype=complex)  # sum l (X - K)
        self._sum_full = np.zeros((s, n // 2 + 1), dtype=complex)  # sum of raw spectra
        self._history: list[ComplexArray] = []  # line spectra per period (transient test)

    @property
    def periods_completed(self) -> int:
        """Completed periods, including the discarded transient ones."""
        return self._completed

    @property
    def periods_averaged(self) -> int:
        """Periods entering the averages (M)."""
        return self._used

    @property
    def periods_skipped(self) -> int:
        """Periods dropped because samples of them were missing (``on_gap='skip_period'``)."""
        return self._skipped

    @property
    def samples_seen(self) -> int:
        """Samples accepted so far (after alignment)."""
        return self._samples_seen

    # ------------------------------------------------------------------ feeding
    def push(
        self,
        u: ArrayLike | float,
        y: ArrayLike | float,
        r: ArrayLike | float | None = None,
        *,
        sample_index: int | ArrayLike | None = None,
    ) -> int:
        """Feed one sample or a block of k samples.

        Parameters
        ----------
        u : float or array_like
            Input sample(s), shape () or (k,).
        y : float or array_like
            Output sample(s): shape (p,) for one sample of p outputs, (k,) for k samples of one
            output, or (p, k).
        r : float or array_like, optional
            Reference sample(s), like ``u``; required iff ``use_reference``.
        sample_index : int or array_like of int, optional
            Index of the first sample of the block (int) or of every sample (k,). A gap to the
            previous block raises (dropped samples); the first period starts at ``k mod N = 0``.

        Returns
        -------
        int
            Number of periods completed by this block.

        Raises
        ------
        IdentificationError
            For NaN samples, dropped samples, a non-periodic reference or wrong shapes.
        """
        if sample_index is None and self._skip == 0 and isinstance(u, (float, int)):
            return self._push_one(float(u), y, r)
        uu = np.atleast_1d(np.asarray(u, dtype=float))
        if uu.ndim != 1:
            msg = f"u must be a sample or a 1-D block, found shape {uu.shape}."
            raise IdentificationError(msg)
        k = uu.size
        yy = np.asarray(y, dtype=float)
        if yy.ndim == 0:
            yy = yy.reshape(1, 1)
        elif yy.ndim == 1:
            if self._p == 1 and yy.size == k:
                yy = yy[None, :]
            elif k == 1 and yy.size == self._p:
                yy = yy[:, None]
        if yy.shape != (self._p, k):
            msg = (
                f"y expected shape ({self._p}, {k}) for {k} sample(s) of {self._p} output(s), "
                f"found {np.shape(y)}."
            )
            raise IdentificationError(msg)
        rows = [uu[None, :], yy]
        if self.use_reference:
            if r is None:
                msg = "This estimator uses the reference: pass r with every block."
                raise IdentificationError(msg)
            rr = np.atleast_1d(np.asarray(r, dtype=float))
            if rr.shape != (k,):
                msg = f"r expected shape ({k},) but found {np.shape(r)}."
                raise IdentificationError(msg)
            rows.append(rr[None, :])
        elif r is not None:
            msg = "r was given but the estimator was built with use_reference=False."
            raise IdentificationError(msg)
        block = np.vstack(rows)
        _check_finite("The pushed block", block, offset=self._samples_seen)
        if sample_index is not None:
            idx = np.asarray(sample_index)
            if idx.ndim == 0:
                if not np.issubdtype(idx.dtype, np.integer):
                    msg = f"sample_index must be an integer, got {sample_index!r}."
                    raise IdentificationError(msg)
                idx = int(idx) + np.arange(k, dtype=np.int64)
            elif idx.shape != (k,) or not np.issubdtype(idx.dtype, np.integer):
                msg = f"sample_index expected {k} integers, got {idx.dtype} {idx.shape}."
                raise IdentificationError(msg)
            idx = idx.astype(np.int64)
            chain = idx if self._next_index is None else np.concatenate(
                ([self._next_index - 1], idx)
            )
            if self.on_gap == "skip_period" and np.any(np.diff(chain) > 1):
                return self._push_around_gaps(block, idx, chain)
            _check_consecutive(chain, offset=self._samples_seen)
            self._next_index = int(idx[-1]) + 1
            if not self._aligned:
                # The first averaged period starts at an index k with k mod N = 0.
                self._skip = int((-idx[0]) % self.period_samples)
                self._aligned = True
        else:
            self._aligned = True
            if self._next_index is not None:
                self._next_index += k
        if self._skip:
            dropped = min(self._skip, block.shape[1])
            block = block[:, dropped:]
            self._skip -= dropped
        done = 0
        pos = 0
        count = block.shape[1]
        n = self.period_samples
        while pos < count:
            take = min(n - self._fill, count - pos)
            self._buffer[:, self._fill : self._fill + take] = block[:, pos : pos + take]
            self._fill += take
            pos += take
            if self._fill == n:
                self._complete_period()
                self._fill = 0
                done += 1
        self._samples_seen += count
        return done

    def _push_around_gaps(self, block: FloatArray, idx: IntArray, chain: IntArray) -> int:
        """Push the gap-free runs of an indexed block; drop the periods each gap touches."""
        offset = chain.size - idx.size  # 1 if the chain starts with the previous index
        cuts = np.flatnonzero(np.diff(chain) > 1) + 1 - offset  # first index after each gap
        done = 0
        for start, stop in zip(np.r_[0, cuts], np.r_[cuts, idx.size], strict=True):
            if start >= stop:
                continue
            if start in cuts:
                self._restart_after_gap(int(idx[start]))
            rows = block[:, start:stop]
            r = rows[1 + self._p] if self.use_reference else None
            done += self.push(rows[0], rows[1 : 1 + self._p], r,
                              sample_index=idx[start:stop])
        return done

    def _restart_after_gap(self, first: int) -> None:
        """Samples up to ``first`` (exclusive) after the last one pushed are missing."""
        n = self.period_samples
        if self._next_index is not None and self._aligned and self._skip == 0:
            last = self._next_index - 1  # the last sample pushed
            first_whole = -(-first // n)  # the first period that starts at or after ``first``
            lost = first_whole - last // n - (1 if self._fill == 0 else 0)
            self._completed += lost
            self._skipped += lost
        self._fill = 0
        self._next_index = None
        self._aligned = False  # the next push aligns to the next period boundary
        self._skip = 0

    def _push_one(self, u: float, y: ArrayLike | float, r: ArrayLike | float | None) -> int:
        """Fast path of :meth:`push` for one sample without index (the per-sample node loop)."""
        yy = np.asarray(y, dtype=float).ravel()
        if yy.size != self._p:
            msg = f"y expected {self._p} value(s) for one sample, found shape {np.shape(y)}."
            raise IdentificationError(msg)
        if (r is None) == self.use_reference:
            msg = ("This estimator uses the reference: pass r with every sample."
                   if self.use_reference else
                   "r was given but the estimator was built with use_reference=False.")
            raise IdentificationError(msg)
        rr = 0.0 if r is None else float(r)  # type: ignore[arg-type]
        if not (math.isfinite(u) and math.isfinite(rr) and math.isfinite(float(yy.sum()))):
            msg = (
                f"The pushed sample {self._samples_seen} is non-finite (u={u!r}, "
                f"y={yy.tolist()!r}, r={rr!r}); NaN or dropped samples must be removed before "
                "FRF estimation."
            )
            raise IdentificationError(msg)
        self._aligned = True
        if self._next_index is not None:
            self._next_index += 1
        col = self._fill
        buf = self._buffer
        buf[0, col] = u
        buf[1 : 1 + self._p, col] = yy
        if self.use_reference:
            buf[1 + self._p, col] = rr
        self._fill += 1
        self._samples_seen += 1
        if self._fill == self.period_samples:
            self._complete_period()
            self._fill = 0
            return 1
        return 0

    def _complete_period(self) -> None:
        self._completed += 1
        if self._completed <= self.transient_periods:
            return
        n = self.period_samples
        spectra = np.fft.rfft(self._buffer, axis=-1) * (2.0 / n)  # (rows, N//2+1)
        s = 1 + self._p
        x = spectra[:s, self.lines]
        if self.use_reference:
            r_lines = spectra[s, self.lines]
            if self._ref_first is None:
                self._ref_first = r_lines.copy()
            else:
                _check_reference_periodic(r_lines, self._ref_first, self._completed - 1)
            with np.errstate(divide="ignore", invalid="ignore"):
                x = x / r_lines[None, :]
            x = np.where(np.isfinite(x), x, 0.0)
        if self._shift is None:
            self._shift = x.copy()
        d = x - self._shift
        index = self._used
        self._sum += d
        self._sum_sq += np.abs(d) ** 2
        self._sum_cross += d[1:] * np.conj(d[0])[None, :]
        self._sum_index += index * d
        self._sum_full += spectra[:s]
        self._history.append(x)
        self._used += 1

    # ------------------------------------------------------------------ result
    def estimate(self) -> FrfEstimate:
        """The FRF from the periods averaged so far; needs at least two of them."""
        m = self._used
        if m < 2 or self._shift is None:
            msg = (
                f"{m} period(s) averaged so far (after {self.transient_periods} transient "
                "period(s)); at least 2 are needed for the FRF variance."
            )
            raise IdentificationError(msg)
        mean = self._shift + self._sum / m
        sum_squares = np.maximum(self._sum_sq - np.abs(self._sum) ** 2 / m, 0.0)
        cross = self._sum_cross - self._sum[1:] * np.conj(self._sum[0])[None, :] / m
        trend = self._sum_index - (m - 1) / 2.0 * self._sum
        stats = _Statistics(
            periods=m, mean=mean, sum_squares=sum_squares, cross=cross, trend=trend,
            history=np.stack(self._history, axis=1),
            full_mean=self._sum_full / m, reference=self._ref_first,
        )
        return _assemble(
            stats, lines=self.lines, period_samples=self.period_samples,
            sample_rate=self.sample_rate, transient_periods=self.transient_periods,
            detection_lines=self.detection_lines, excited_lines=self.lines,
            input_name=self.input_name,
            output_names=self.output_names, min_input_snr=self.min_input_snr,
        )
