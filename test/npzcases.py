"""Bad NPZ files for the table-driven tests of the readers, the commands and the tuner node.

``write_bad(case, path, arrays, fmt)`` writes one broken variant of a valid file (``arrays``, its
content as :func:`numpy.savez` takes it) and returns the phrase the error must contain. ``fmt``
names the format (``"plant"``, ``"frf"`` or ``"modal"``) for the cases whose breakage depends on
it (which array is missing, mis-shaped, non-finite or of the wrong dtype).
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

#: Every kind of bad file, in the order of the issue (sec. 5 of issue 12) plus dtypes.
CASES = ("empty", "truncated", "npy", "text", "missing", "shape", "nan", "object", "dtype")

_OBJECT = "holds the array(s) ['{}'] of Python objects (dtype object), which are not read"
# (array, replacement or None to drop it, phrase) per format and case.
_CHANGES = {
    "plant": {
        "missing": ("D", None, r"lacks the required array(s) ['D']"),
        "shape": ("C", np.zeros((1, 3)), "Plant matrix C expected shape (1, 2)"),
        "nan": ("B", np.array([[0.0], [np.nan]]), "Plant matrix B contains NaN or infinite"),
        "object": ("A", np.array([[0.0, None]], dtype=object), _OBJECT.format("A")),
        "dtype": ("A", np.array([["0", "1"], ["0", "0"]]), "array A is not numeric"),
    },
    "frf": {
        "missing": ("variance", None, "lacks the required array(s) ['variance']"),
        "shape": ("frf", np.zeros((1, 3), complex), "frf expected shape (p, 4) but found (1, 3)"),
        "nan": ("omega", np.array([10.0, np.nan, 30.0, 40.0]), "positive finite frequencies"),
        "object": ("frf", np.array([1j, None], dtype=object), _OBJECT.format("frf")),
        "dtype": ("frf", np.ones((1, 4)), "array frf must be complex, found dtype float64"),
    },
    "modal": {
        "missing": ("actuator", None, "lacks the required array(s) ['actuator']"),
        "shape": ("actuator", np.zeros(3), "'actuator' expected shape (2,) but found (3,)"),
        "nan": ("sensors", np.array([[0.0, np.nan]]), "'sensors' contains NaN or infinite"),
        "object": ("omega", np.array([0.0, None], dtype=object), _OBJECT.format("omega")),
        "dtype": ("omega", np.array(["0", "1"]), "array omega is not numeric"),
    },
}


def _npz_bytes(arrays: dict[str, object]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def write_bad(case: str, path: Path, arrays: dict[str, object], fmt: str) -> str:
    """Write the bad file ``case`` at ``path``; return the phrase its error must contain."""
    if case == "empty":
        path.write_bytes(b"")
        return "the file is empty (0 bytes)"
    if case == "truncated":
        raw = _npz_bytes(arrays)
        path.write_bytes(raw[: len(raw) // 2])
        return "is truncated or corrupt"
    if case == "npy":
        with path.open("wb") as fh:  # np.save would append .npy to the name
            np.save(fh, np.eye(2))
        return "single NumPy array (.npy), not an NPZ archive"
    if case == "text":
        path.write_text("A = [[0, 1], [0, 0]]\nB = [[0], [1]]\n")
        return "is not a readable NPZ archive: it is a text file"
    key, value, phrase = _CHANGES[fmt][case]
    changed = dict(arrays)
    if value is None:
        del changed[key]
    else:
        changed[key] = value
    path.write_bytes(_npz_bytes(changed))
    return phrase


def plant_arrays() -> dict[str, object]:
    """A valid SISO plant file: a damped oscillator ``torque -> motor_velocity``."""
    return {"A": np.array([[0.0, 1.0], [-4.0, -0.4]]), "B": np.array([[0.0], [1.0]]),
            "C": np.array([[1.0, 0.0]]), "D": np.array([[0.0]]),
            "input_names": np.array(["torque"]), "output_names": np.array(["motor_velocity"])}


def frf_arrays() -> dict[str, object]:
    """A valid FRF file of one output on 4 lines (sample rate 1 kHz)."""
    import json

    omega = np.array([10.0, 20.0, 30.0, 40.0])
    meta = {"format": "flexarm_ros.frf", "version": 1, "sample_rate": 1000.0, "periods": 4,
            "input_name": "torque", "output_names": ["motor_velocity"]}
    return {"omega": omega, "frf": (1.0 / (1j * omega))[None, :],
            "variance": np.full((1, 4), 1e-6), "metadata": np.array(json.dumps(meta))}


def modal_arrays() -> dict[str, object]:
    """A valid modal-data file of two modes and one sensor."""
    return {"omega": np.array([0.0, 300.0]), "actuator": np.array([4.0, 10.0]),
            "sensors": np.array([[4.0, 10.0]]), "sensor_names": np.array(["motor_angle"])}


def assert_one_error_line(stderr: str, path: Path, phrase: str) -> None:
    """``stderr`` is one ``ERROR: ...`` line naming ``path`` and ``phrase``, no traceback."""
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert "Traceback" not in stderr, stderr
    errors = [ln for ln in lines if "ERROR" in ln]
    assert len(errors) == 1, stderr
    assert str(path) in errors[0], stderr
    assert phrase in errors[0], f"{phrase!r} not in {errors[0]!r}"
    # One sentence: the message ends at its only full stop followed by the end of the line.
    assert not re.search(r"\.\s+[A-Z]", errors[0].split("ERROR", 1)[1]), errors[0]
