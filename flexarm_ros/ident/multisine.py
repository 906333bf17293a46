"""Periodic multisine excitation signals: frequency grid, excited lines, phases, crest factor.

Implements the excitation of sec. 2.4.1, eq. (20) of [1]: one period of

.. math:: r[n] = \\sum_k A_k \\cos(2 \\pi l_k n / N + \\varphi_k), \\qquad n = 0, \\dots, N-1,

sampled at ``fs`` with ``N`` samples per period, so the frequency grid is ``f0 = fs / N`` and the
excited lines are the DFT bins ``l_k`` (frequencies ``l_k f0``). A design is a frozen,
JSON-serialisable :class:`MultisineDesign`; :func:`design_multisine` chooses the lines (linear,
logarithmic, odd or random-odd), the amplitude spectrum, the phases (Schroeder, random or
crest-factor minimisation) and scales the signal to an RMS or peak limit.

References
----------
.. [1] J. Goubej et al., "Employing Finite Element Analysis and Robust Control Concepts in
   Mechatronic System Design - Flexible Manipulator Case Study", Appl. Sci. 11 (2021) 3689.
.. [2] R. Pintelon, J. Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed.,
   Wiley-IEEE Press, 2012, ch. 5 (multisines, odd and random-odd designs).
.. [3] E. Van der Ouderaa, J. Schoukens, J. Renneboog, "Peak factor minimization using a
   time-frequency domain swapping algorithm", IEEE Trans. Instrum. Meas. 37 (1988) 145-147.
.. [4] P. Guillaume, J. Schoukens, R. Pintelon, I. Kollar, "Crest-factor minimization using
   nonlinear Chebyshev approximation methods", IEEE Trans. Instrum. Meas. 40 (1991) 982-989.
.. [5] M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences with low
   autocorrelation", IEEE Trans. Inf. Theory 16 (1970) 85-89.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import IdentificationError

__all__ = [
    "MultisineDesign",
    "check_lines",
    "crest_factor",
    "design_multisine",
    "minimise_crest_factor",
    "multisine_period",
    "schroeder_phases",
    "select_lines",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

Spacing = Literal["linear", "log", "odd", "random_odd"]
PhaseMethod = Literal["crest_factor", "schroeder", "random"]

_FORMAT = "flexarm_ros.multisine"
_VERSION = 1


# --------------------------------------------------------------------------- helpers
def _period_samples_from(
    sample_rate: float, period_samples: int | None, period: float | None
) -> int:
    """Resolve the period length in samples from either ``period_samples`` or ``period`` [s]."""
    if (period_samples is None) == (period is None):
        msg = (
            "Give exactly one of period_samples and period; got "
            f"period_samples={period_samples!r}, period={period!r}."
        )
        raise IdentificationError(msg)
    if period is not None:
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            msg = f"The period must be a positive finite duration in seconds, got {period!r}."
            raise IdentificationError(msg)
        samples = period * sample_rate
        nearest = round(samples)
        if nearest < 2 or abs(samples - nearest) > 1e-9 * max(1.0, samples):
            msg = (
                f"The period {period!r} s is not an integer number of samples at "
                f"sample_rate={sample_rate!r} Hz (period * sample_rate = {samples!r})."
            )
            raise IdentificationError(msg)
        return int(nearest)
    return _check_period_samples(period_samples)


def _check_period_samples(period_samples: object) -> int:
    if isinstance(period_samples, bool) or not isinstance(period_samples, (int, np.integer)):
        if isinstance(period_samples, (float, np.floating)) and float(period_samples).is_integer():
            period_samples = int(period_samples)
        else:
            msg = (
                "period_samples must be an integer number of samples, "
                f"got {period_samples!r}."
            )
            raise IdentificationError(msg)
    n = int(period_samples)
    if n < 4:
        msg = f"period_samples must be at least 4, got {n!r}."
        raise IdentificationError(msg)
    return n


def _check_sample_rate(sample_rate: object) -> float:
    if isinstance(sample_rate, bool) or not isinstance(sample_rate, (int, float, np.number)):
        msg = f"sample_rate must be a positive number in Hz, got {sample_rate!r}."
        raise IdentificationError(msg)
    fs = float(sample_rate)
    if not (math.isfinite(fs) and fs > 0.0):
        msg = f"sample_rate must be a positive finite number in Hz, got {sample_rate!r}."
        raise IdentificationError(msg)
    return fs


def check_lines(lines: ArrayLike, period_samples: int, *, name: str = "lines") -> IntArray:
    """Validate DFT bin indices: integers, strictly increasing, ``1 <= l < N/2``.

    Parameters
    ----------
    lines : array_like
        Bin indices, shape (L,).
    period_samples : int
        Period length N.
    name : str
        Argument name used in error messages.

    Returns
    -------
    ndarray
        The lines as int64, shape (L,).

    Raises
    ------
    IdentificationError
        If a line is not an integer, not increasing, is DC or at/above Nyquist.
    """
    arr = np.asarray(lines)
    if arr.ndim != 1 or arr.size == 0:
        msg = f"{name} must be a non-empty 1-D sequence of DFT bin indices, got shape {arr.shape}."
        raise IdentificationError(msg)
    if not np.issubdtype(arr.dtype, np.integer):
        if not (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr))
                and np.all(arr == np.round(arr))):
            msg = f"{name} must hold integer DFT bin indices, got {arr[:8].tolist()!r}..."
            raise IdentificationError(msg)
    out = arr.astype(np.int64)
    if np.any(np.diff(out) <= 0):
        msg = f"{name} must be strictly increasing, got {out[:8].tolist()!r}..."
        raise IdentificationError(msg)
    nyquist = period_samples / 2
    if out[0] < 1:
        msg = f"{name} must not contain the DC bin 0 (lowest line {int(out[0])!r})."
        raise IdentificationError(msg)
    if out[-1] >= nyquist:
        msg = (
            f"{name} reach bin {int(out[-1])!r}, at or above the Nyquist bin {nyquist!r} of a "
            f"period of {period_samples!r} samples; excited lines must lie strictly below Nyquist."
        )
        raise IdentificationError(msg)
    return out


def multisine_period(
    period_samples: int, lines: ArrayLike, amplitudes: ArrayLike, phases: ArrayLike
) -> FloatArray:
    """One period of the multisine of eq. (20), computed by an inverse real FFT.

    Parameters
    ----------
    period_samples : int
        Samples per period N.
    lines : array_like
        DFT bins l_k, shape (L,), ``1 <= l_k < N/2``.
    amplitudes : array_like
        Cosine amplitudes A_k (signal units), shape (L,).
    phases : array_like
        Phases phi_k [rad], shape (L,).

    Returns
    -------
    ndarray
        ``r[n] = sum_k A_k cos(2 pi l_k n / N + phi_k)``, n = 0..N-1, shape (N,).
    """
    spectrum = np.zeros(period_samples // 2 + 1, dtype=complex)
    spectrum[np.asarray(lines)] = (
        0.5 * period_samples * np.asarray(amplitudes) * np.exp(1j * np.asarray(phases))
    )
    return np.fft.irfft(spectrum, n=period_samples)


def crest_factor(x: ArrayLike) -> float:
    """Crest factor ``max|x| / rms(x)`` of a sampled signal (1-D array)."""
    v = np.asarray(x, dtype=float)
    rms = math.sqrt(float(np.mean(v * v)))
    if rms == 0.0:
        msg = "The crest factor of an all-zero signal is undefined."
        raise IdentificationError(msg)
    return float(np.max(np.abs(v))) / rms


# --------------------------------------------------------------------------- design record
@dataclass(frozen=True)
class MultisineDesign:
    """A periodic multisine excitation, eq. (20) of [1].

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz] of the loop that plays the signal (5000 for the paper's drive).
    period_samples : int
        Samples per period N; the frequency resolution is ``f0 = fs / N``.
    lines : tuple of int
        Excited DFT bins l_k, strictly increasing, ``1 <= l_k < N/2``; frequencies ``l_k f0``.
    amplitudes : tuple of float
        Cosine amplitudes A_k > 0 in the signal's unit, one per line.
    phases : tuple of float
        Phases phi_k [rad], one per line.
    crest_factor : float
        ``max|r| / rms(r)`` over the samples of one period; checked against the samples.
    detection_lines : tuple of int
        Non-excited bins inside the band kept free to detect nonlinear distortion (odd and
        random-odd designs); empty otherwise.
    signal_name : str
        Name of the excited signal, e.g. ``torque`` or ``velocity``.
    unit : str
        SI unit of the signal, e.g. ``N m`` or ``rad/s``.
    spacing : str
        How the lines were chosen (``linear``, ``log``, ``odd``, ``random_odd``, ``custom``).
    phase_method : str
        How the phases were chosen (``crest_factor``, ``schroeder``, ``random``, ``custom``).

    Notes
    -----
    Sample ``k`` of the excitation (any integer, the signal is periodic) is
    ``r[k mod N]``; see :meth:`sample` and :meth:`samples`.
    """

    sample_rate: float
    period_samples: int
    lines: tuple[int, ...]
    amplitudes: tuple[float, ...]
    phases: tuple[float, ...]
    crest_factor: float
    detection_lines: tuple[int, ...] = ()
    signal_name: str = "torque"
    unit: str = "N m"
    spacing: str = "custom"
    phase_method: str = "custom"

    def __post_init__(self) -> None:
        fs = _check_sample_rate(self.sample_rate)
        n = _check_period_samples(self.period_samples)
        lines = check_lines(self.lines, n)
        amps = np.asarray(self.amplitudes, dtype=float).ravel()
        phases = np.asarray(self.phases, dtype=float).ravel()
        if amps.shape != lines.shape or phases.shape != lines.shape:
            msg = (
                f"amplitudes and phases need one entry per line ({lines.size}); found "
                f"{amps.size} amplitudes and {phases.size} phases."
            )
            raise IdentificationError(msg)
        if not np.all(np.isfinite(amps)) or np.any(amps <= 0.0):
            bad = np.flatnonzero(~(np.isfinite(amps) & (amps > 0.0)))
            msg = (
                f"Every excited line needs a positive finite amplitude; lines "
                f"{lines[bad][:8].tolist()!r} have amplitudes {amps[bad][:8].tolist()!r}."
            )
            raise IdentificationError(msg)
        if not np.all(np.isfinite(phases)):
            msg = "The phases must be finite numbers [rad]."
            raise IdentificationError(msg)
        det = np.asarray(self.detection_lines, dtype=np.int64).ravel()
        if det.size:
            det = check_lines(det, n, name="detection_lines")
            if np.intersect1d(det, lines).size:
                msg = (
                    "detection_lines must not overlap the excited lines; common bins "
                    f"{np.intersect1d(det, lines)[:8].tolist()!r}."
                )
                raise IdentificationError(msg)
        object.__setattr__(self, "sample_rate", fs)
        object.__setattr__(self, "period_samples", n)
        object.__setattr__(self, "lines", tuple(int(v) for v in lines))
        object.__setattr__(self, "amplitudes", tuple(float(v) for v in amps))
        object.__setattr__(self, "phases", tuple(float(v) for v in phases))
        object.__setattr__(self, "detection_lines", tuple(int(v) for v in det))
        object.__setattr__(self, "signal_name", str(self.signal_name))
        object.__setattr__(self, "unit", str(self.unit))
        cf = crest_factor(self._period)
        given = float(self.crest_factor)
        if not (math.isfinite(given) and abs(given - cf) <= 1e-6 * cf):
            msg = (
                f"crest_factor={self.crest_factor!r} does not match the signal's crest factor "
                f"{cf!r}; the design is inconsistent."
            )
            raise IdentificationError(msg)
        object.__setattr__(self, "crest_factor", cf)

    # ------------------------------------------------------------------ derived values
    @cached_property
    def _period(self) -> FloatArray:
        x = multisine_period(self.period_samples, self.lines, self.amplitudes, self.phases)
        x.setflags(write=False)
        return x

    @property
    def frequency_resolution_hz(self) -> float:
        """Grid spacing ``f0 = fs / N`` [Hz]."""
        return self.sample_rate / self.period_samples

    @property
    def period(self) -> float:
        """Period duration ``N / fs`` [s]."""
        return self.period_samples / self.sample_rate

    @property
    def sample_time(self) -> float:
        """Sample time ``1 / fs`` [s]."""
        return 1.0 / self.sample_rate

    @cached_property
    def line_array(self) -> IntArray:
        """The excited bins as a read-only int64 array, shape (L,) (for indexing)."""
        arr = np.asarray(self.lines, dtype=np.int64)
        arr.setflags(write=False)
        return arr

    @cached_property
    def omega(self) -> FloatArray:
        """Excited line frequencies ``2 pi l_k f0`` [rad/s], shape (L,)."""
        w = 2.0 * np.pi * np.asarray(self.lines, dtype=float) * self.frequency_resolution_hz
        w.setflags(write=False)
        return w

    @property
    def frequencies_hz(self) -> FloatArray:
        """Excited line frequencies ``l_k f0`` [Hz], shape (L,)."""
        return np.asarray(self.lines, dtype=float) * self.frequency_resolution_hz

    @property
    def rms(self) -> float:
        """RMS value of the signal ``sqrt(sum A_k^2 / 2)`` (signal unit)."""
        a = np.asarray(self.amplitudes)
        return float(np.sqrt(0.5 * np.sum(a * a)))

    @property
    def peak(self) -> float:
        """Largest absolute sample of a period (signal unit)."""
        return float(np.max(np.abs(self._period)))

    def samples(self) -> FloatArray:
        """One period of the excitation, ``r[0..N-1]`` per eq. (20), shape (N,) (a copy)."""
        return self._period.copy()

    def sample(self, k: int) -> float:
        """Sample ``r[k]`` at any integer index ``k`` (periodic: ``r[k] = r[k mod N]``)."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            msg = f"The sample index must be an integer, got {k!r}."
            raise IdentificationError(msg)
        return float(self._period[int(k) % self.period_samples])

    def samples_at(self, k: ArrayLike) -> FloatArray:
        """Samples at integer indices ``k`` (any shape), periodic."""
        idx = np.asarray(k)
        if not np.issubdtype(idx.dtype, np.integer):
            msg = f"Sample indices must be integers, got dtype {idx.dtype!s}."
            raise IdentificationError(msg)
        return self._period[np.mod(idx, self.period_samples)]

    def scaled(self, *, rms: float | None = None, peak: float | None = None) -> MultisineDesign:
        """The same design scaled to an RMS and/or peak limit (the tighter one is met exactly)."""
        factor = _scale_factor(self.rms, self.peak, rms=rms, peak=peak)
        return _replace(self, amplitudes=tuple(a * factor for a in self.amplitudes))

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (``format``, ``version`` and every field)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "sample_rate": self.sample_rate,
            "period_samples": self.period_samples,
            "lines": list(self.lines),
            "amplitudes": list(self.amplitudes),
            "phases": list(self.phases),
            "crest_factor": self.crest_factor,
            "detection_lines": list(self.detection_lines),
            "signal_name": self.signal_name,
            "unit": self.unit,
            "spacing": self.spacing,
            "phase_method": self.phase_method,
        }

    def to_json(self) -> str:
        """The design as a JSON string (floats round-trip exactly)."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MultisineDesign:
        """Rebuild a design from :meth:`to_dict` output; raises :class:`IdentificationError`."""
        if not isinstance(data, dict):
            msg = f"A multisine design must be a JSON object, got {type(data).__name__!r}."
            raise IdentificationError(msg)
        if data.get("format") != _FORMAT or data.get("version") != _VERSION:
            msg = (
                f"Not a multisine design of format {_FORMAT!r} version {_VERSION}: found "
                f"format={data.get('format')!r}, version={data.get('version')!r}."
            )
            raise IdentificationError(msg)
        required = ("sample_rate", "period_samples", "lines", "amplitudes", "phases",
                    "crest_factor")
        missing = [k for k in required if k not in data]
        if missing:
            msg = f"The multisine design lacks the field(s) {missing!r}."
            raise IdentificationError(msg)
        return cls(
            sample_rate=data["sample_rate"],
            period_samples=data["period_samples"],
            lines=tuple(data["lines"]),
            amplitudes=tuple(data["amplitudes"]),
            phases=tuple(data["phases"]),
            crest_factor=data["crest_factor"],
            detection_lines=tuple(data.get("detection_lines", ())),
            signal_name=data.get("signal_name", "torque"),
            unit=data.get("unit", "N m"),
            spacing=data.get("spacing", "custom"),
            phase_method=data.get("phase_method", "custom"),
        )

    @classmethod
    def from_json(cls, text: str) -> MultisineDesign:
        """Rebuild a design from :meth:`to_json` output; raises :class:`IdentificationError`."""
        try:
            data = json.loads(text)
        except (TypeError, json.JSONDecodeError) as err:
            msg = f"The multisine design is not valid JSON: {err}."
            raise IdentificationError(msg) from err
        return cls.from_dict(data)


def _replace(design: MultisineDesign, **changes: Any) -> MultisineDesign:
    data = design.to_dict()
    data.update({k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()})
    amps = np.asarray(data["amplitudes"], dtype=float)
    x = multisine_period(design.period_samples, design.lines, amps, data["phases"])
    data["crest_factor"] = crest_factor(x)
    return MultisineDesign.from_dict(data)


def _scale_factor(
    rms_now: float, peak_now: float, *, rms: float | None, peak: float | None
) -> float:
    factors = []
    for name, limit, now in (("rms", rms, rms_now), ("peak", peak, peak_now)):
        if limit is None:
            continue
        if not (isinstance(limit, (int, float)) and math.isfinite(limit) and limit > 0):
            msg = f"The {name} limit must be a positive finite number, got {limit!r}."
            raise IdentificationError(msg)
        factors.append(float(limit) / now)
    if not factors:
        msg = "Give an rms and/or a peak limit to scale the multisine."
        raise IdentificationError(msg)
    return min(factors)


# --------------------------------------------------------------------------- line selection
def select_lines(
    *,
    sample_rate: float,
    period_samples: int,
    band_hz: tuple[float, float],
    spacing: Spacing = "linear",
    line_step: int = 1,
    lines_per_decade: float = 50.0,
    group_size: int = 3,
    seed: int | None = 0,
) -> tuple[IntArray, IntArray]:
    """Choose the excited DFT bins inside a band.

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    period_samples : int
        Samples per period N (grid ``f0 = fs / N``).
    band_hz : (float, float)
        Lowest and highest excited frequency [Hz]; must lie in ``[f0, fs/2)``.
    spacing : {'linear', 'log', 'odd', 'random_odd'}
        ``linear``: every ``line_step``-th bin of the band; ``log``: about ``lines_per_decade``
        bins per decade (distinct bins, so dense at the low end); ``odd``: odd bins only (even
        bins detect even nonlinear distortion); ``random_odd``: odd bins with one bin of every
        group of ``group_size`` consecutive odd bins left out at random (odd distortion too) [2].
    line_step : int
        Bin step of the ``linear`` grid.
    lines_per_decade : float
        Density of the ``log`` grid.
    group_size : int
        Group length of the ``random_odd`` design.
    seed : int or None
        Seed of the random choice of ``random_odd``.

    Returns
    -------
    lines : ndarray of int
        Excited bins, shape (L,).
    detection_lines : ndarray of int
        Non-excited bins inside the band (odd designs), possibly empty.

    Raises
    ------
    IdentificationError
        If the band is empty, inverted, below f0 or at/above Nyquist, or the options are invalid.
    """
    fs = _check_sample_rate(sample_rate)
    n = _check_period_samples(period_samples)
    f0 = fs / n
    try:
        f_lo, f_hi = (float(v) for v in band_hz)
    except (TypeError, ValueError) as err:
        msg = f"band_hz must be a pair (f_min, f_max) in Hz, got {band_hz!r}."
        raise IdentificationError(msg) from err
    if not (math.isfinite(f_lo) and math.isfinite(f_hi) and 0.0 < f_lo <= f_hi):
        msg = f"band_hz must satisfy 0 < f_min <= f_max, got {band_hz!r}."
        raise IdentificationError(msg)
    if f_hi >= fs / 2:
        msg = (
            f"The excitation band {band_hz!r} Hz reaches the Nyquist frequency {fs / 2!r} Hz of "
            f"sample_rate={fs!r} Hz; excite below Nyquist."
        )
        raise IdentificationError(msg)
    lo = max(1, math.ceil(f_lo / f0 - 1e-9))
    hi = min(math.ceil(n / 2) - 1, math.floor(f_hi / f0 + 1e-9))
    if hi < lo:
        msg = (
            f"The band {band_hz!r} Hz contains no line of the grid f0 = {f0!r} Hz "
            f"(period_samples={n!r}); widen the band or lengthen the period."
        )
        raise IdentificationError(msg)
    band = np.arange(lo, hi + 1, dtype=np.int64)
    detection = np.zeros(0, dtype=np.int64)
    if spacing == "linear":
        if isinstance(line_step, bool) or not isinstance(line_step, int) or line_step < 1:
            msg = f"line_step must be a positive integer, got {line_step!r}."
            raise IdentificationError(msg)
        lines = band[::line_step]
    elif spacing == "log":
        if not (math.isfinite(lines_per_decade) and lines_per_decade > 0):
            msg = f"lines_per_decade must be positive, got {lines_per_decade!r}."
            raise IdentificationError(msg)
        decades = math.log10(hi / lo) if hi > lo else 0.0
        count = max(1, math.ceil(decades * lines_per_decade) + 1)
        lines = np.unique(np.round(np.geomspace(lo, hi, count)).astype(np.int64))
    elif spacing in ("odd", "random_odd"):
        odd = band[band % 2 == 1]
        if odd.size == 0:
            msg = f"The band {band_hz!r} Hz contains no odd line of the grid f0 = {f0!r} Hz."
            raise IdentificationError(msg)
        if spacing == "odd":
            lines = odd
        else:
            if isinstance(group_size, bool) or not isinstance(group_size, int) or group_size < 2:
                msg = f"group_size must be an integer >= 2, got {group_size!r}."
                raise IdentificationError(msg)
            rng = np.random.default_rng(seed)
            keep = np.ones(odd.size, dtype=bool)
            for start in range(0, odd.size - group_size + 1, group_size):
                keep[start + rng.integers(group_size)] = False
            lines = odd[keep]
        detection = np.setdiff1d(band, lines)
    else:
        msg = (
            "spacing must be one of 'linear', 'log', 'odd', 'random_odd', "
            f"got {spacing!r}."
        )
        raise IdentificationError(msg)
    return lines, detection


# --------------------------------------------------------------------------- phases
def schroeder_phases(amplitudes: ArrayLike) -> FloatArray:
    """Schroeder phases for an arbitrary amplitude spectrum [5].

    Parameters
    ----------
    amplitudes : array_like
        Amplitudes A_k of the lines in ascending frequency order, shape (L,).

    Returns
    -------
    ndarray
        ``phi_k = -2 pi sum_{i<k} (k - i) p_i`` with power fractions ``p_i = A_i^2 / sum A^2``,
        shape (L,) [rad]; for a flat spectrum ``phi_k = -pi k (k-1) / L`` (k = 1..L).
    """
    a = np.asarray(amplitudes, dtype=float).ravel()
    p = a * a / np.sum(a * a)
    k = np.arange(a.size)
    # phi_k = -2 pi sum_{i<k} (k-i) p_i, computed with cumulative sums.
    c1 = np.concatenate(([0.0], np.cumsum(p)[:-1]))
    c2 = np.concatenate(([0.0], np.cumsum(p * k)[:-1]))
    return np.mod(-2.0 * np.pi * (k * c1 - c2), 2.0 * np.pi)


def minimise_crest_factor(
    period_samples: int,
    lines: ArrayLike,
    amplitudes: ArrayLike,
    phases: ArrayLike,
    *,
    clipping_iterations: int = 300,
    clip_ratio: float = 0.97,
    norm_orders: tuple[int, ...] = (8, 16, 32, 64, 128, 256),
    polish_iterations: int = 150,
) -> FloatArray:
    """Minimise the crest factor of a multisine over its phases (amplitudes kept).

    Two stages, the best phases seen by the true crest factor being kept:

    1. time/frequency swapping with clipping [3]: clip the period at ``clip_ratio`` times the
       best peak so far, take the phases of the clipped signal's DFT at the excited lines,
       restore the amplitudes, repeat;
    2. the L-infinity norm approximated by L_p norms of increasing order p (the Chebyshev
       approach of [4]), each minimised by L-BFGS with the exact phase gradient (one FFT).

    Parameters
    ----------
    period_samples : int
        Samples per period N.
    lines, amplitudes, phases : array_like
        Excited bins, their amplitudes and the starting phases [rad] (e.g. Schroeder), shape (L,).
    clipping_iterations : int
        Iterations of stage 1.
    clip_ratio : float
        Clipping level relative to the best peak, in (0, 1).
    norm_orders : tuple of int
        Even orders p of stage 2 (empty to skip it).
    polish_iterations : int
        L-BFGS iterations per order.

    Returns
    -------
    ndarray
        Phases [rad], shape (L,), with a crest factor not above that of the start.
    """
    n = _check_period_samples(period_samples)
    lines = check_lines(lines, n)
    amps = np.asarray(amplitudes, dtype=float)
    ph = np.mod(np.asarray(phases, dtype=float).copy(), 2 * np.pi)
    if not (0.0 < clip_ratio < 1.0):
        msg = f"clip_ratio must lie in (0, 1), got {clip_ratio!r}."
        raise IdentificationError(msg)
    def peak_of(p: FloatArray) -> float:
        return float(np.max(np.abs(multisine_period(n, lines, amps, p))))

    best, best_peak = ph.copy(), peak_of(ph)
    # Stage 1: clipping / swapping [3].
    for _ in range(int(clipping_iterations)):
        x = multisine_period(n, lines, amps, ph)
        level = clip_ratio * min(float(np.max(np.abs(x))), best_peak)
        ph = np.angle(np.fft.rfft(np.clip(x, -level, level))[lines])
        pk = peak_of(ph)
        if pk < best_peak:
            best, best_peak = ph.copy(), pk

    # Stage 2: L_p norms of increasing order (Chebyshev approximation) [4].
    def objective(p_vec: FloatArray, order: int) -> tuple[float, FloatArray]:
        x = multisine_period(n, lines, amps, p_vec)
        scale = float(np.max(np.abs(x)))
        xn = x / scale
        total = float(np.sum(xn**order))
        g = np.fft.rfft(order * xn ** (order - 1))[lines]
        # d/dphi_k sum x^p = Re(j A_k e^{j phi_k} conj(G_k)) with G = DFT of p x^(p-1).
        grad = np.real(1j * amps * np.exp(1j * p_vec) * np.conj(g)) / (scale * order * total)
        return math.log(total) / order + math.log(scale), grad

    ph = best.copy()
    for order in norm_orders:
        if order < 2 or order % 2:
            msg = f"norm_orders must be even integers >= 2, got {order!r}."
            raise IdentificationError(msg)
        res = scipy.optimize.minimize(
            objective, ph, args=(order,), jac=True, method="L-BFGS-B",
            options={"maxiter": int(polish_iterations)},
        )
        ph = np.asarray(res.x, dtype=float)
        pk = peak_of(ph)
        if pk < best_peak:
            best, best_peak = ph.copy(), pk
    return np.mod(best, 2 * np.pi)


# --------------------------------------------------------------------------- design
def design_multisine(
    *,
    sample_rate: float,
    band_hz: tuple[float, float],
    period_samples: int | None = None,
    period: float | None = None,
    spacing: Spacing = "linear",
    line_step: int = 1,
    lines_per_decade: float = 50.0,
    group_size: int = 3,
    amplitude: ArrayLike | Callable[[FloatArray], ArrayLike] | None = None,
    phases: PhaseMethod = "crest_factor",
    rms: float | None = None,
    peak: float | None = None,
    seed: int | None = 0,
    signal_name: str = "torque",
    unit: str = "N m",
    clipping_iterations: int = 300,
) -> MultisineDesign:
    """Design a periodic multisine excitation, eq. (20) of [1].

    Parameters
    ----------
    sample_rate : float
        Sample rate fs [Hz].
    band_hz : (float, float)
        Excited band [Hz], inside ``[fs/N, fs/2)``.
    period_samples : int, optional
        Samples per period N. Give this or ``period``.
    period : float, optional
        Period duration [s]; must be an integer number of samples.
    spacing, line_step, lines_per_decade, group_size :
        Choice of the excited lines, see :func:`select_lines`.
    amplitude : array_like or callable, optional
        Relative amplitude spectrum: one value per line (shape (L,)) or a function of the line
        frequencies [rad/s] returning shape (L,); flat when omitted. Must be positive on every
        line (a line without energy cannot be identified).
    phases : {'crest_factor', 'schroeder', 'random'}
        Schroeder phases [5], those minimised for the crest factor (from Schroeder, see
        :func:`minimise_crest_factor`), or uniform random phases.
    rms, peak : float, optional
        Limits of the signal's RMS and peak value (signal unit, e.g. N m of torque or rad/s of
        velocity); the signal is scaled to meet the tighter of the given limits exactly.
        Unit RMS when neither is given.
    seed : int or None
        Seed for ``random_odd`` lines and ``random`` phases.
    signal_name, unit : str
        Name and unit of the excited signal.
    clipping_iterations : int
        Iterations of the clipping stage of the crest-factor minimisation.

    Returns
    -------
    MultisineDesign
        The design, with its crest factor.

    Raises
    ------
    IdentificationError
        For a band above Nyquist or without lines, a period that is not an integer number of
        samples, non-positive amplitudes or invalid options.
    """
    fs = _check_sample_rate(sample_rate)
    n = _period_samples_from(fs, period_samples, period)
    lines, detection = select_lines(
        sample_rate=fs, period_samples=n, band_hz=band_hz, spacing=spacing,
        line_step=line_step, lines_per_decade=lines_per_decade, group_size=group_size, seed=seed,
    )
    omega = 2.0 * np.pi * lines * fs / n
    if amplitude is None:
        amps = np.ones(lines.size)
    else:
        raw = amplitude(omega) if callable(amplitude) else amplitude
        amps = np.asarray(raw, dtype=float)
        if amps.shape != lines.shape:
            msg = (
                f"The amplitude spectrum needs one value per excited line ({lines.size}), "
                f"got shape {amps.shape}."
            )
            raise IdentificationError(msg)
        bad = ~(np.isfinite(amps) & (amps > 0.0))
        if np.any(bad):
            msg = (
                "The amplitude spectrum must be positive and finite on every excited line; "
                f"lines {lines[bad][:8].tolist()!r} get {amps[bad][:8].tolist()!r} "
                "(no excitation energy)."
            )
            raise IdentificationError(msg)
    if phases == "schroeder":
        ph = schroeder_phases(amps)
    elif phases == "random":
        ph = np.random.default_rng(seed).uniform(0.0, 2 * np.pi, lines.size)
    elif phases == "crest_factor":
        ph = minimise_crest_factor(
            n, lines, amps, schroeder_phases(amps), clipping_iterations=clipping_iterations
        )
    else:
        msg = f"phases must be 'crest_factor', 'schroeder' or 'random', got {phases!r}."
        raise IdentificationError(msg)
    x = multisine_period(n, lines, amps, ph)
    if rms is None and peak is None:
        rms = 1.0
    amps = amps * _scale_factor(
        math.sqrt(0.5 * float(np.sum(amps * amps))), float(np.max(np.abs(x))), rms=rms, peak=peak
    )
    x = multisine_period(n, lines, amps, ph)
    return MultisineDesign(
        sample_rate=fs,
        period_samples=n,
        lines=tuple(int(v) for v in lines),
        amplitudes=tuple(float(v) for v in amps),
        phases=tuple(float(v) for v in ph),
        crest_factor=crest_factor(x),
        detection_lines=tuple(int(v) for v in detection),
        signal_name=signal_name,
        unit=unit,
        spacing=spacing,
        phase_method=phases,
    )

