"""Continuous-time state-space plants and the NPZ plant file format.

The plant file is how plants travel between the tools of the workflow (ROM builder, fits, tuner,
simulator, other packages). It is a NumPy ``.npz`` archive with

* ``A`` (n, n), ``B`` (n, m), ``C`` (p, n), ``D`` (p, m): required, float64, continuous time,
  ``dx/dt = A x + B u``, ``y = C x + D u``; nothing else is needed to load a plant exported by any
  other tool;
* optional ``input_names``, ``output_names``, ``state_names`` (string arrays of length m, p, n),
  ``input_units``, ``output_units`` (string arrays);
* optional ``metadata``: a 0-d string array holding a JSON object (e.g. load position, source,
  modal data, kept modes).

Units are SI; the conventional signals of this package are the input ``torque`` [N m] and the
outputs ``motor_angle`` [rad], ``motor_velocity`` [rad/s], ``arm_acceleration`` [m/s^2]. The
tuner reads the channel ``torque -> motor_velocity``: a single-input single-output file without
names is that channel, other channels are chosen by name or index
(:func:`flexarm_ros.control.tuning.velocity_channel`, ``flexarm tune --input/--output``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ModelError, PlantFileError
from flexarm_ros.npz import read_npz

__all__ = [
    "Plant",
    "evaluate_state_space",
    "load_plant",
    "save_plant",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def _names(values: ArrayLike | None, count: int, prefix: str, what: str) -> tuple[str, ...]:
    if values is None:
        return tuple(f"{prefix}{i}" for i in range(count))
    names = tuple(str(v) for v in np.asarray(values).ravel())
    if len(names) != count:
        msg = f"Expected {count} {what}, found {len(names)}: {names!r}."
        raise ModelError(msg)
    return names


@dataclass(frozen=True)
class Plant:
    """A continuous-time LTI state-space model with named, unit-carrying signals.

    Parameters
    ----------
    A, B, C, D : array_like
        State-space matrices of shapes (n, n), (n, m), (p, n), (p, m).
    input_names, output_names, state_names : sequence of str, optional
        Signal names; defaults ``u0…``, ``y0…``, ``x0…``.
    input_units, output_units : sequence of str, optional
        SI units of the signals (informative).
    metadata : dict, optional
        JSON-serialisable information (load position, provenance, modal data…).
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()
    state_names: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    output_units: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("A", "B", "C", "D"):
            raw = getattr(self, name)
            if np.iscomplexobj(raw):  # a cast to float would silently drop the imaginary part
                msg = f"Plant matrix {name} must be real, found complex entries."
                raise ModelError(msg)
            value = np.array(raw, dtype=float, copy=True)
            if value.ndim != 2:
                msg = f"Plant matrix {name} must be 2-D, found shape {value.shape}."
                raise ModelError(msg)
            if not np.all(np.isfinite(value)):
                msg = f"Plant matrix {name} contains NaN or infinite entries."
                raise ModelError(msg)
            value.setflags(write=False)
            arrays[name] = value
        a, b, c, d = arrays["A"], arrays["B"], arrays["C"], arrays["D"]
        n = a.shape[0]
        m = b.shape[1]
        p = c.shape[0]
        expected = {"A": (n, n), "B": (n, m), "C": (p, n), "D": (p, m)}
        for name, shape in expected.items():
            if arrays[name].shape != shape:
                msg = (
                    f"Plant matrix {name} expected shape {shape} (n={n}, m={m}, p={p}) "
                    f"but found {arrays[name].shape}."
                )
                raise ModelError(msg)
        for name, value in arrays.items():
            object.__setattr__(self, name, value)
        object.__setattr__(
            self, "input_names", _names(self.input_names or None, m, "u", "input names")
        )
        object.__setattr__(
            self, "output_names", _names(self.output_names or None, p, "y", "output names")
        )
        object.__setattr__(
            self, "state_names", _names(self.state_names or None, n, "x", "state names")
        )
        object.__setattr__(
            self,
            "input_units",
            _names(self.input_units or [""] * m, m, "", "input units"),
        )
        object.__setattr__(
            self,
            "output_units",
            _names(self.output_units or [""] * p, p, "", "output units"),
        )

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return int(self.B.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return int(self.C.shape[0])

    def output_index(self, name: str) -> int:
        """Index of the output called ``name``; raises :class:`ModelError` if absent."""
        try:
            return self.output_names.index(name)
        except ValueError as err:
            msg = f"Plant has no output {name!r}; outputs are {self.output_names!r}."
            raise ModelError(msg) from err

    def input_index(self, name: str) -> int:
        """Index of the input called ``name``; raises :class:`ModelError` if absent."""
        try:
            return self.input_names.index(name)
        except ValueError as err:
            msg = f"Plant has no input {name!r}; inputs are {self.input_names!r}."
            raise ModelError(msg) from err

    def select(
        self, outputs: list[str] | None = None, inputs: list[str] | None = None
    ) -> Plant:
        """Return the sub-plant from the named inputs to the named outputs."""
        oi = [self.output_index(o) for o in outputs] if outputs else list(range(self.n_outputs))
        ii = [self.input_index(i) for i in inputs] if inputs else list(range(self.n_inputs))
        return Plant(
            self.A,
            self.B[:, ii],
            self.C[oi, :],
            self.D[np.ix_(oi, ii)],
            input_names=tuple(self.input_names[i] for i in ii),
            output_names=tuple(self.output_names[o] for o in oi),
            state_names=self.state_names,
            input_units=tuple(self.input_units[i] for i in ii),
            output_units=tuple(self.output_units[o] for o in oi),
            metadata=dict(self.metadata),
        )

    def poles(self) -> ComplexArray:
        """Eigenvalues of A [rad/s], sorted by magnitude then imaginary part."""
        eig = scipy.linalg.eigvals(self.A)
        order = np.lexsort((eig.imag, np.abs(eig)))
        return np.asarray(eig[order], dtype=complex)

    def frequency_response(self, omega: ArrayLike) -> ComplexArray:
        """Frequency response ``C (jw I - A)^-1 B + D``.

        Parameters
        ----------
        omega : array_like
            Angular frequencies [rad/s], shape (k,).

        Returns
        -------
        ndarray
            Complex response of shape (p, m, k).

        Notes
        -----
        The state matrix is balanced once by a diagonal similarity of powers of two (exact in
        floating point) and every frequency costs one LU solve of ``(jw I - A_bal)``; the result
        is exact up to rounding (no diagonalisation, so defective matrices such as a rigid-body
        double integrator are fine). An orthogonal (Hessenberg) reduction is deliberately not
        used: it smears the exact zeros of the rigid-body block and costs up to 1e-4 relative
        accuracy near ``s = 0`` (and near ``z = 1`` for discrete models).
        """
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        return evaluate_state_space(self.A, self.B, self.C, self.D, 1j * w)

    def to_dict(self) -> dict[str, Any]:
        """Arrays and names as a dict suitable for :func:`numpy.savez`."""
        return {
            "A": self.A,
            "B": self.B,
            "C": self.C,
            "D": self.D,
            "input_names": np.array(self.input_names, dtype=str),
            "output_names": np.array(self.output_names, dtype=str),
            "state_names": np.array(self.state_names, dtype=str),
            "input_units": np.array(self.input_units, dtype=str),
            "output_units": np.array(self.output_units, dtype=str),
            "metadata": np.array(json.dumps(self.metadata, sort_keys=True)),
        }


def evaluate_state_space(
    a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray, s: ComplexArray
) -> ComplexArray:
    """Evaluate ``C (s I - A)^-1 B + D`` at complex points ``s`` (shape (k,)) → (p, m, k).

    Uses one diagonal balancing of A (exact) and a linear solve per point.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    n = a.shape[0]
    p, m = d.shape
    out = np.empty((p, m, s.size), dtype=complex)
    if n == 0:
        out[:] = d[:, :, None]
        return out
    # Diagonal balancing first: physical-coordinate models have ||A|| ~ w_max^2 and lose
    # digits otherwise (A_bal = T^-1 A T with T diagonal).
    a_bal, scale = scipy.linalg.matrix_balance(a, permute=False, separate=True)
    t = scale[0]
    # No orthogonal reduction here: it would mix the exact zeros of rigid-body blocks and lose up
    # to 1e-4 relative accuracy near s = 0 (z = 1).
    h = a_bal
    bq = b / t[:, None]  # (n, m)
    cq = c * t[None, :]  # (p, n)
    eye = np.eye(n)
    # Batched solve: (k, n, n) stacks are cheap for n ~ 30 and k ~ 1e4.
    chunk = max(1, 200_000 // (n * n))
    for start in range(0, s.size, chunk):
        ss = s[start : start + chunk]
        mats = ss[:, None, None] * eye[None, :, :] - h[None, :, :]
        x = np.linalg.solve(mats, np.broadcast_to(bq, (ss.size, n, m)))  # (k, n, m)
        out[:, :, start : start + chunk] = np.einsum("pn,knm->pmk", cq, x) + d[:, :, None]
    return out


def save_plant(path: str | Path, plant: Plant) -> Path:
    """Write ``plant`` to an NPZ plant file (see the module docstring); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as fh:
        np.savez(fh, **plant.to_dict())
    return path


def load_plant(path: str | Path) -> Plant:
    """Read an NPZ plant file.

    Raises
    ------
    PlantFileError
        If the file is missing, is not an NPZ archive, lacks one of A, B, C, D, or holds
        inconsistent shapes, non-finite entries or malformed metadata (the container checks of
        :func:`flexarm_ros.npz.read_npz`, then :class:`Plant`'s).
    """
    content = read_npz(path, what="Plant file", error=PlantFileError,
                       required=("A", "B", "C", "D"),
                       kinds=dict.fromkeys(("A", "B", "C", "D"), "number"))
    arrays, metadata = content.arrays, content.metadata
    try:
        return Plant(
            arrays["A"],
            arrays["B"],
            arrays["C"],
            arrays["D"],
            input_names=tuple(arrays.get("input_names", ())),
            output_names=tuple(arrays.get("output_names", ())),
            state_names=tuple(arrays.get("state_names", ())),
            input_units=tuple(arrays.get("input_units", ())),
            output_units=tuple(arrays.get("output_units", ())),
            metadata=metadata,
        )
    except ModelError as err:
        msg = f"{content.where} is inconsistent: {err}"
        raise PlantFileError(msg) from err
