"""The FRF file: a measured frequency response with its variance and metadata (NPZ + JSON).

The identification (:mod:`flexarm_ros.ident`) writes this file after an experiment; the parametric
fit and the PI tuner read it. It is a NumPy ``.npz`` archive (``allow_pickle=False``) holding

* ``omega`` (L,) float64: excited line frequencies [rad/s], strictly increasing, positive and
  below the Nyquist frequency ``pi * sample_rate``;
* ``frf`` (p, L) complex128: the FRF of each output (row) with respect to the single input,
  eq. (25) of [1], in output unit per input unit;
* ``variance`` (p, L) float64: the variance of each FRF value, eq. (28) of [1] (>= 0);
* ``flags`` (p, L) int64, optional: :class:`FrfFlag` bits per line (0 = clean); lines flagged
  ``NO_EXCITATION`` hold NaN in ``frf`` and ``variance`` and are ignored by the fit;
* ``lines`` (L,) int64, optional: the DFT bins of the lines (``omega = 2 pi lines fs / N``);
* ``metadata``: a 0-d string array holding a JSON object with the keys
  ``format`` (``"flexarm_ros.frf"``), ``version`` (1), ``sample_rate`` [Hz], ``periods``
  (number M of averaged periods), ``period_samples`` (N or null), ``input_name``,
  ``input_unit``, ``output_names`` (list of p names), ``output_units`` (list of p units),
  ``load_position`` [m] (or null) and ``extra`` (a free JSON object: provenance, excitation…).

Signal names follow the plant file: input ``torque`` [N m], outputs ``motor_velocity`` [rad/s],
``arm_acceleration`` [m/s^2]. Any tool can write the file with these arrays alone.

References
----------
.. [1] J. Goubej et al., Appl. Sci. 11 (2021) 3689, sec. 2.4.2.
"""

from __future__ import annotations

import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
from numpy.typing import NDArray

from flexarm_ros.errors import FrfFileError, IdentificationError
from flexarm_ros.npz import read_npz

__all__ = [
    "FRF_FILE_FORMAT",
    "FRF_FILE_VERSION",
    "FrfData",
    "FrfFlag",
    "load_frf",
    "merge_frf",
    "save_frf",
]

#: Value of ``metadata["format"]`` in an FRF file.
FRF_FILE_FORMAT = "flexarm_ros.frf"
#: Version of the FRF file layout described in the module docstring.
FRF_FILE_VERSION = 1


class FrfFlag(enum.IntFlag):
    """Quality flags of one FRF line (bits; 0 means clean).

    Attributes
    ----------
    NO_EXCITATION
        The input (or the reference) has no energy at the line: the FRF is undefined there and
        stored as NaN.
    LOW_INPUT_SNR
        The averaged input spectrum is within noise (``M |U|^2 / sigma_U^2`` below the threshold):
        the FRF is biased, eq. (26).
    TRANSIENT
        A significant trend across the averaged periods (transient or drift not decayed):
        leakage; discard more periods.
    """

    NONE = 0
    NO_EXCITATION = 1
    LOW_INPUT_SNR = 2
    TRANSIENT = 4


FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def _fail(message: str) -> NoReturn:
    raise IdentificationError(message)


@dataclass(frozen=True, eq=False)
class FrfData:
    """A measured single-input FRF of p outputs with its variance, as stored in an FRF file.

    Parameters
    ----------
    omega : array_like
        Line frequencies [rad/s], shape (L,), strictly increasing, positive, below Nyquist.
    frf : array_like
        Complex FRF, shape (p, L) (or (L,) for one output).
    variance : array_like
        Variance of the FRF values, shape like ``frf``, >= 0 (NaN only on NO_EXCITATION lines).
    periods : int
        Number M of averaged periods.
    sample_rate : float
        Sample rate [Hz] of the measurement.
    input_name, input_unit : str
        Name and unit of the input (e.g. ``torque``, ``N m``).
    output_names, output_units : sequence of str
        One name and unit per output.
    load_position : float or None
        Position of the payload along the arm [m], if known.
    lines : array_like or None
        DFT bins of the lines, shape (L,), with ``period_samples``.
    period_samples : int or None
        Samples per excitation period N.
    flags : array_like or None
        :class:`FrfFlag` bits, shape (p, L); zeros when omitted.
    metadata : dict
        Free JSON-serialisable information (provenance, excitation design…).

    Raises
    ------
    IdentificationError
        If shapes, values or names are inconsistent (the message names the problem).
    """

    omega: FloatArray
    frf: ComplexArray
    variance: FloatArray
    periods: int
    sample_rate: float
    input_name: str = "torque"
    output_names: tuple[str, ...] = ()
    input_unit: str = ""
    output_units: tuple[str, ...] = ()
    load_position: float | None = None
    lines: NDArray[np.int64] | None = None
    period_samples: int | None = None
    flags: NDArray[np.int64] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        omega = np.array(self.omega, dtype=float, copy=True)
        if omega.ndim != 1 or omega.size == 0:
            _fail(f"omega must be a non-empty 1-D array [rad/s], found shape {omega.shape}.")
        if not np.all(np.isfinite(omega)) or np.any(omega <= 0):
            _fail("omega must hold positive finite frequencies [rad/s].")
        if np.any(np.diff(omega) <= 0):
            _fail("omega must be strictly increasing.")
        n_lines = omega.size
        frf = np.array(self.frf, dtype=complex, copy=True)
        if frf.ndim == 1:
            frf = frf[None, :]
        if frf.ndim != 2 or frf.shape[1] != n_lines:
            _fail(f"frf expected shape (p, {n_lines}) but found {np.shape(self.frf)}.")
        n_out = frf.shape[0]
        variance = np.array(self.variance, dtype=float, copy=True)
        if variance.ndim == 1:
            variance = variance[None, :]
        if variance.shape != frf.shape:
            _fail(f"variance expected shape {frf.shape} but found {np.shape(self.variance)}.")
        if self.flags is None:
            flags = np.zeros(frf.shape, dtype=np.int64)
        else:
            flags = np.array(self.flags, copy=True)
            if flags.ndim == 1:
                flags = flags[None, :]
            if flags.shape != frf.shape or not np.issubdtype(flags.dtype, np.integer):
                _fail(f"flags expected integer shape {frf.shape} but found "
                      f"{flags.dtype} {flags.shape}.")
            flags = flags.astype(np.int64)
            if np.any(flags < 0) or np.any(flags & ~int(sum(FrfFlag))):
                _fail("flags hold bits that are not FrfFlag values.")
        unexcited = (flags & FrfFlag.NO_EXCITATION) != 0
        if np.any(~np.isfinite(frf) & ~unexcited):
            bad = np.argwhere(~np.isfinite(frf) & ~unexcited)[0]
            _fail(f"frf has a non-finite value at output {int(bad[0])}, line {int(bad[1])} "
                  f"(omega={omega[bad[1]]!r} rad/s) that is not flagged NO_EXCITATION.")
        if np.any(~np.isfinite(variance) & ~unexcited):
            bad = np.argwhere(~np.isfinite(variance) & ~unexcited)[0]
            _fail(f"variance has a non-finite value at output {int(bad[0])}, line {int(bad[1])} "
                  "that is not flagged NO_EXCITATION.")
        if np.any(variance[np.isfinite(variance)] < 0):
            _fail("variance must be non-negative.")
        if isinstance(self.periods, bool) or not isinstance(self.periods, (int, np.integer)) \
                or int(self.periods) < 1:
            _fail(f"periods must be a positive integer, got {self.periods!r}.")
        fs = self.sample_rate
        if isinstance(fs, bool) or not isinstance(fs, (int, float, np.number)) \
                or not (math.isfinite(float(fs)) and float(fs) > 0):
            _fail(f"sample_rate must be a positive finite number [Hz], got {fs!r}.")
        fs = float(fs)
        if omega[-1] >= math.pi * fs:
            _fail(f"omega reaches {omega[-1]!r} rad/s, at or above the Nyquist frequency "
                  f"{math.pi * fs!r} rad/s of sample_rate={fs!r} Hz.")
        names = tuple(str(v) for v in self.output_names) or tuple(f"y{i}" for i in range(n_out))
        if len(names) != n_out:
            _fail(f"output_names needs {n_out} names, got {names!r}.")
        units = tuple(str(v) for v in self.output_units) or ("",) * n_out
        if len(units) != n_out:
            _fail(f"output_units needs {n_out} units, got {units!r}.")
        load = self.load_position
        if load is not None:
            if isinstance(load, bool) or not isinstance(load, (int, float, np.number)) \
                    or not math.isfinite(float(load)):
                _fail(f"load_position must be a finite number [m] or None, got {load!r}.")
            load = float(load)
        n_per = self.period_samples
        lines = self.lines
        if lines is not None:
            lines = np.array(lines, copy=True)
            if lines.shape != (n_lines,) or not np.issubdtype(lines.dtype, np.integer):
                _fail(f"lines expected integer shape ({n_lines},) but found "
                      f"{lines.dtype} {lines.shape}.")
            lines = lines.astype(np.int64)
            if n_per is None:
                _fail("lines are given without period_samples.")
        if n_per is not None:
            if isinstance(n_per, bool) or not isinstance(n_per, (int, np.integer)) or n_per < 2:
                _fail(f"period_samples must be an integer >= 2 or None, got {n_per!r}.")
            n_per = int(n_per)
            if lines is not None:
                expected = 2 * math.pi * lines * fs / n_per
                if not np.allclose(omega, expected, rtol=1e-9, atol=0):
                    _fail("omega does not match 2 pi lines sample_rate / period_samples.")
        try:
            json.dumps(self.metadata)
        except (TypeError, ValueError) as err:
            _fail(f"metadata must be JSON-serialisable: {err}.")
        for name, value in (("omega", omega), ("frf", frf), ("variance", variance),
                            ("flags", flags)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if lines is not None:
            lines.setflags(write=False)
        object.__setattr__(self, "lines", lines)
        object.__setattr__(self, "periods", int(self.periods))
        object.__setattr__(self, "sample_rate", fs)
        object.__setattr__(self, "input_name", str(self.input_name))
        object.__setattr__(self, "input_unit", str(self.input_unit))
        object.__setattr__(self, "output_names", names)
        object.__setattr__(self, "output_units", units)
        object.__setattr__(self, "load_position", load)
        object.__setattr__(self, "period_samples", n_per)
        object.__setattr__(self, "metadata", dict(self.metadata))

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return int(self.frf.shape[0])

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Lines usable for fitting (not flagged NO_EXCITATION, finite), shape (p, L)."""
        return ((self.flags & FrfFlag.NO_EXCITATION) == 0) & np.isfinite(self.frf) \
            & np.isfinite(self.variance)

    def output_index(self, name: str) -> int:
        """Row of the output called ``name``; raises :class:`IdentificationError` if absent."""
        try:
            return self.output_names.index(name)
        except ValueError as err:
            msg = f"The FRF has no output {name!r}; outputs are {self.output_names!r}."
            raise IdentificationError(msg) from err

    def select(self, outputs: list[str]) -> FrfData:
        """The FRF of the named outputs only."""
        rows = [self.output_index(o) for o in outputs]
        return FrfData(
            omega=self.omega, frf=self.frf[rows], variance=self.variance[rows],
            periods=self.periods, sample_rate=self.sample_rate, input_name=self.input_name,
            output_names=tuple(self.output_names[r] for r in rows), input_unit=self.input_unit,
            output_units=tuple(self.output_units[r] for r in rows),
            load_position=self.load_position, lines=self.lines,
            period_samples=self.period_samples, flags=self.flags[rows], metadata=self.metadata,
        )

    def to_arrays(self) -> dict[str, Any]:
        """The arrays of the file (see the module docstring), for :func:`numpy.savez`."""
        meta = {
            "format": FRF_FILE_FORMAT,
            "version": FRF_FILE_VERSION,
            "sample_rate": self.sample_rate,
            "periods": self.periods,
            "period_samples": self.period_samples,
            "input_name": self.input_name,
            "input_unit": self.input_unit,
            "output_names": list(self.output_names),
            "output_units": list(self.output_units),
            "load_position": self.load_position,
            "extra": self.metadata,
        }
        arrays: dict[str, Any] = {
            "omega": self.omega,
            "frf": self.frf,
            "variance": self.variance,
            "flags": self.flags,
            "metadata": np.array(json.dumps(meta, sort_keys=True)),
        }
        if self.lines is not None:
            arrays["lines"] = self.lines
        return arrays


def merge_frf(*frfs: FrfData) -> FrfData:
    """One FRF of a plant from experiments with different line grids.

    For example a main multisine (fine lines over the whole band) and a low-frequency
    experiment with a longer period, whose lines lie below the main one's first line. The
    first FRF keeps all its lines; each further FRF adds its lines outside the band ``[first
    line, last line]`` of those before it (so the grid stays strictly increasing and a line is
    never measured twice).

    Parameters
    ----------
    *frfs : FrfData
        At least one FRF; all with the same sample rate, input and outputs (names and units)
        and the same load position (or None).

    Returns
    -------
    FrfData
        ``periods`` = the smallest M; ``lines``/``period_samples`` None (the periods differ);
        ``metadata`` = ``{"merged": [metadata of each FRF, with its band and period]}``.

    Raises
    ------
    IdentificationError
        If there is no FRF or they do not describe the same measurement set-up.
    """
    if not frfs:
        _fail("merge_frf needs at least one FRF.")
    first = frfs[0]
    for other in frfs[1:]:
        for what in ("sample_rate", "input_name", "output_names", "output_units"):
            if getattr(other, what) != getattr(first, what):
                _fail(f"merge_frf: the FRFs differ in {what}: {getattr(first, what)!r} and "
                      f"{getattr(other, what)!r}.")
        if other.load_position != first.load_position:
            _fail(f"merge_frf: the FRFs are of different load positions "
                  f"{first.load_position!r} and {other.load_position!r} m.")
    omega, frf, variance, flags = first.omega, first.frf, first.variance, first.flags
    for other in frfs[1:]:
        add = (other.omega < omega[0]) | (other.omega > omega[-1])
        omega = np.concatenate([omega, other.omega[add]])
        frf = np.concatenate([frf, other.frf[:, add]], axis=1)
        variance = np.concatenate([variance, other.variance[:, add]], axis=1)
        flags = np.concatenate([flags, other.flags[:, add]], axis=1)
        order = np.argsort(omega, kind="stable")
        omega, frf, variance, flags = omega[order], frf[:, order], variance[:, order], \
            flags[:, order]
    parts = [{"omega_min": float(f.omega[0]), "omega_max": float(f.omega[-1]),
              "periods": f.periods, "period_samples": f.period_samples, **f.metadata}
             for f in frfs]
    return FrfData(
        omega=omega, frf=frf, variance=variance, flags=flags,
        periods=min(f.periods for f in frfs), sample_rate=first.sample_rate,
        input_name=first.input_name, output_names=first.output_names,
        input_unit=first.input_unit, output_units=first.output_units,
        load_position=first.load_position, metadata={"merged": parts},
    )


def save_frf(path: str | Path, data: FrfData) -> Path:
    """Write ``data`` to an FRF file (layout in the module docstring); returns the path."""
    if not isinstance(data, FrfData):
        msg = f"save_frf needs an FrfData, got {type(data).__name__!r}."
        raise IdentificationError(msg)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(fh, **data.to_arrays())
    return path


def load_frf(path: str | Path) -> FrfData:
    """Read and validate an FRF file.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.

    Returns
    -------
    FrfData

    Raises
    ------
    IdentificationError
        If the file is missing or not an NPZ archive, lacks an array or a metadata key, has the
        wrong format or version, or holds inconsistent shapes or values; the message names the
        file and the problem.
    """
    content = read_npz(path, what="FRF file", error=FrfFileError,
                       required=("omega", "frf", "variance", "metadata"),
                       kinds={"omega": "float", "frf": "complex", "variance": "float"})
    arrays, meta, where = content.arrays, content.metadata, content.where
    if meta.get("format") != FRF_FILE_FORMAT:
        msg = f"{where} has format {meta.get('format')!r}, expected {FRF_FILE_FORMAT!r}."
        raise FrfFileError(msg)
    if meta.get("version") != FRF_FILE_VERSION:
        msg = f"{where} has version {meta.get('version')!r}, expected {FRF_FILE_VERSION}."
        raise FrfFileError(msg)
    missing_keys = [k for k in ("sample_rate", "periods", "input_name", "output_names")
                    if k not in meta]
    if missing_keys:
        msg = f"{where} metadata lacks the key(s) {missing_keys!r}."
        raise FrfFileError(msg)
    for key in ("output_names", "output_units"):
        names = meta.get(key, [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            msg = f"{where}: metadata {key!r} must be a list of strings, found {names!r}."
            raise FrfFileError(msg)
    extra = meta.get("extra", {})
    if not isinstance(extra, dict):
        msg = f"{where}: metadata 'extra' must be a JSON object."
        raise FrfFileError(msg)
    try:
        return FrfData(
            omega=arrays["omega"],
            frf=arrays["frf"],
            variance=arrays["variance"],
            periods=meta["periods"],
            sample_rate=meta["sample_rate"],
            input_name=meta["input_name"],
            output_names=tuple(meta["output_names"]),
            input_unit=meta.get("input_unit", ""),
            output_units=tuple(meta.get("output_units", ())),
            load_position=meta.get("load_position"),
            lines=arrays.get("lines"),
            period_samples=meta.get("period_samples"),
            flags=arrays.get("flags"),
            metadata=extra,
        )
    except IdentificationError as err:
        msg = f"{where} is inconsistent: {err}"
        raise FrfFileError(msg) from err
