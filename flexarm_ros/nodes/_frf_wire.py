"""The FRF message of ``frf_estimator/frf``: encoder and decoder, side by side.

This is the one place that defines the wire layout of a measured FRF. ``frf_estimator``
publishes with :func:`frf_message`; ``tuner`` (and any other reader) decodes with
:func:`decode_frf_message` into the core's :class:`~flexarm_ros.io.frf_file.FrfData`, the same
type an FRF file loads to, so a live FRF and a file go through the same code afterwards.

Layout (std_msgs/Float64MultiArray)
-----------------------------------
``layout.dim`` = ``[quantity, output, line]`` with sizes ``(5, p, L)`` and row-major strides
``(5 p L, p L, L)``, ``layout.data_offset`` = 0; ``data[(q p + o) L + l]`` is quantity ``q`` of
output ``o`` at line ``l``. Quantities (:data:`FRF_QUANTITIES`, in this order): ``omega``
[rad/s], ``re``, ``im`` (the FRF in output unit per N m), ``variance`` (eq. (28) of Goubej et
al. 2021), ``flags`` (:class:`~flexarm_ros.io.frf_file.FrfFlag` bits; lines flagged
``NO_EXCITATION`` hold NaN). The labels say it too:

* ``dim[0].label`` = ``"quantity=omega,re,im,variance,flags"``;
* ``dim[1].label`` = ``"output=<name>,<name>..."`` (e.g. ``motor_velocity,arm_acceleration``);
* ``dim[2].label`` = ``"line;sample_rate=<Hz>;periods=<M>[;load_position=<m>]"``: the sample
  rate [Hz] of the measurement, the number M of averaged periods and, when known, the load
  position [m] (the facts an FRF file keeps in its metadata).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from flexarm_ros.errors import ConfigError
from flexarm_ros.io.frf_file import FrfData

__all__ = ["FRF_QUANTITIES", "decode_frf_message", "frf_message"]

#: Quantities of the first dimension, in order.
FRF_QUANTITIES = ("omega", "re", "im", "variance", "flags")


def frf_message(
    estimate: Any,  # noqa: ANN401 - an FrfEstimate or any object with its fields
    *,
    load_position: float | None = None,
) -> Float64MultiArray:
    """Encode an FRF estimate (layout in the module docstring).

    Parameters
    ----------
    estimate : FrfEstimate
        FRF of p outputs at L lines (:class:`flexarm_ros.ident.FrfEstimate`: ``omega`` (L,)
        [rad/s], ``frf``, ``variance``, ``flags`` (p, L), ``output_names``, ``sample_rate``
        [Hz], ``periods``).
    load_position : float, optional
        Load position [m] of the measurement, when known.

    Returns
    -------
    Float64MultiArray
        dims ``[quantity (5), output (p), line (L)]``, row-major.
    """
    p, n_lines = estimate.frf.shape
    block = np.empty((len(FRF_QUANTITIES), p, n_lines))
    block[0] = estimate.omega[None, :]
    block[1] = estimate.frf.real
    block[2] = estimate.frf.imag
    block[3] = estimate.variance
    block[4] = estimate.flags
    msg = Float64MultiArray()
    sizes = (len(FRF_QUANTITIES), p, n_lines)
    facts = f"line;sample_rate={float(estimate.sample_rate)!r};periods={int(estimate.periods)}"
    if load_position is not None and math.isfinite(float(load_position)):
        facts += f";load_position={float(load_position)!r}"
    labels = (
        "quantity=" + ",".join(FRF_QUANTITIES),
        "output=" + ",".join(estimate.output_names),
        facts,
    )
    msg.layout.dim = [
        MultiArrayDimension(label=label, size=size, stride=int(np.prod(sizes[i:])))
        for i, (label, size) in enumerate(zip(labels, sizes, strict=True))
    ]
    msg.layout.data_offset = 0
    msg.data = block.ravel().tolist()
    return msg


def _facts(label: str) -> dict[str, float]:
    name, *items = label.split(";")
    if name != "line":
        msg = f"FRF message dimension 2 must be labelled 'line;...', got {label!r}."
        raise ConfigError(msg)
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[key] = float(value)
        except ValueError as err:
            msg = f"FRF message line label item {item!r} is not 'key=number'."
            raise ConfigError(msg) from err
        if not sep:
            msg = f"FRF message line label item {item!r} is not 'key=number'."
            raise ConfigError(msg)
    for key in ("sample_rate", "periods"):
        if key not in out:
            msg = f"FRF message line label {label!r} lacks {key}=..."
            raise ConfigError(msg)
    return out


def decode_frf_message(msg: Float64MultiArray) -> FrfData:
    """Decode an FRF message into :class:`~flexarm_ros.io.frf_file.FrfData` (all outputs).

    Raises
    ------
    ConfigError
        If the layout, the labels or the data size do not match the module's layout.
    IdentificationError
        If the arrays are not a valid FRF (:class:`FrfData`'s checks, e.g. a NaN line that is
        not flagged ``NO_EXCITATION``).
    """
    dims = list(msg.layout.dim)
    if len(dims) != 3:
        msg_ = f"FRF message must have 3 dimensions [quantity, output, line], got {len(dims)}."
        raise ConfigError(msg_)
    quantities = dims[0].label.partition("=")[2].split(",")
    outputs = dims[1].label.partition("=")[2].split(",")
    facts = _facts(dims[2].label)
    sizes = tuple(int(d.size) for d in dims)
    data = np.asarray(msg.data, dtype=float)
    offset = int(msg.layout.data_offset)
    if data.size != int(np.prod(sizes)) + offset or len(quantities) != sizes[0] \
            or len(outputs) != sizes[1]:
        msg_ = f"FRF message data of {data.size} values does not match its layout {sizes}."
        raise ConfigError(msg_)
    block = data[offset:].reshape(sizes)
    try:
        q = {name: block[quantities.index(name)] for name in FRF_QUANTITIES}
    except ValueError as err:
        msg_ = f"FRF message lacks a quantity: quantities {quantities!r}, need {FRF_QUANTITIES}."
        raise ConfigError(msg_) from err
    if not np.array_equal(q["omega"], np.broadcast_to(q["omega"][:1], q["omega"].shape)):
        msg_ = "FRF message omega differs between outputs."
        raise ConfigError(msg_)
    flags = q["flags"]
    if not np.all(np.isfinite(flags)) or np.any(flags != np.round(flags)):
        msg_ = "FRF message flags must be integers."
        raise ConfigError(msg_)
    periods = facts["periods"]
    if periods != round(periods):
        msg_ = f"FRF message periods must be an integer, got {periods!r}."
        raise ConfigError(msg_)
    load = facts.get("load_position")
    return FrfData(
        omega=q["omega"][0],
        frf=q["re"] + 1j * q["im"],
        variance=q["variance"],
        periods=int(periods),
        sample_rate=facts["sample_rate"],
        output_names=tuple(outputs),
        load_position=load,
        flags=flags.astype(np.int64),
        metadata={"source": "frf_estimator/frf message"},
    )
