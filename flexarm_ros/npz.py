"""The one reader of the package's NPZ files: plant, modal-data and FRF files.

:func:`read_npz` checks what every NPZ file of the package shares -- the file is there and is a
readable NumPy ``.npz`` archive (not empty, not truncated, not a bare ``.npy``, not text), every
required array is present, no array holds pickled Python objects (``allow_pickle=False``), the
arrays have the kind of dtype the format needs, and ``metadata`` (when present) is a 0-d string
holding a JSON object -- and raises the caller's error class with one sentence naming the file
and the problem. What a format means (shapes, finiteness, names) is checked by the data class the
loader builds (:class:`~flexarm_ros.model.plant.Plant`,
:class:`~flexarm_ros.model.modal.ModalData`, :class:`~flexarm_ros.io.frf_file.FrfData`); the
loaders prefix those messages with the file.

The module sits next to :mod:`flexarm_ros.errors` rather than in :mod:`flexarm_ros.io` because
``flexarm_ros.io`` imports :mod:`flexarm_ros.model` (FMU export), which reads plant files with
this module. It imports numpy only.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from flexarm_ros.errors import FlexarmError

__all__ = ["ArrayKind", "NpzContent", "read_npz"]

#: Kind of dtype an array of a file format must have.
ArrayKind = Literal["number", "float", "complex"]

_NPY_MAGIC = b"\x93NUMPY"
_ZIP_MAGICS = (b"PK\x03\x04", b"PK\x05\x06")  # a local file header; an empty archive
_KIND_OK = {
    "number": lambda dt: np.issubdtype(dt, np.number),
    "float": lambda dt: np.issubdtype(dt, np.floating),
    "complex": lambda dt: np.issubdtype(dt, np.complexfloating),
}
_KIND_PROBLEM = {
    "number": "is not numeric (dtype {dtype})",
    "float": "must be floating point, found dtype {dtype}",
    "complex": "must be complex, found dtype {dtype}",
}


@dataclass(frozen=True)
class NpzContent:
    """What :func:`read_npz` read.

    Attributes
    ----------
    arrays : dict of str to ndarray
        Every array of the archive by name (``.npy`` suffix removed); byte-string arrays are
        decoded (UTF-8) to text.
    metadata : dict
        The JSON object of the ``metadata`` array; ``{}`` when the file has none.
    where : str
        ``"<what> '<path>'"``, the subject of the reader's messages, for the loader's own.
    """

    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any]
    where: str


def _looks_like_text(head: bytes) -> bool:
    text = head.decode("utf-8", "ignore")  # the head may end inside a multi-byte character
    return len(text.encode("utf-8")) >= len(head) - 3 and all(
        c.isprintable() or c in "\t\r\n" for c in text)


def read_npz(
    path: str | Path,
    *,
    what: str,
    error: type[FlexarmError],
    required: Sequence[str],
    kinds: Mapping[str, ArrayKind] | None = None,
) -> NpzContent:
    """Read an NPZ file of the package and check its container, array names and dtypes.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    what : str
        What the file is, the subject of the messages (``"Plant file"``, ``"FRF file"``).
    error : type
        The :class:`~flexarm_ros.errors.FlexarmError` subclass raised.
    required : sequence of str
        Arrays the format requires.
    kinds : mapping of str to {'number', 'float', 'complex'}, optional
        The kind of dtype of (present) arrays: any number (not bool), floating point, complex.

    Returns
    -------
    NpzContent
        The arrays and the parsed ``metadata`` object.

    Raises
    ------
    FlexarmError
        ``error``, one sentence naming the file and the problem: the file does not exist, cannot
        be read, is empty, is a bare ``.npy`` array, is text or another non-zip file, is a
        truncated or corrupt archive, holds pickled objects (dtype object), lacks a required
        array, holds an array of the wrong dtype kind, or has ``metadata`` that is not a JSON
        object.
    """
    path = Path(path)
    where = f"{what} {str(path)!r}"

    def fail(problem: str, cause: BaseException | None = None) -> NoReturn:
        msg = f"{where} {problem}."
        raise error(msg) from cause

    if not path.exists():
        fail("does not exist")
    if path.is_dir():
        fail("is a directory, not an NPZ archive")
    try:
        with path.open("rb") as fh:
            head = fh.read(64)
    except OSError as err:
        fail(f"cannot be read: {err.strerror or err}", err)
    if not head:
        fail("is not a readable NPZ archive: the file is empty (0 bytes)")
    if head.startswith(_NPY_MAGIC):
        fail("holds a single NumPy array (.npy), not an NPZ archive of named arrays")
    if not head.startswith(_ZIP_MAGICS):
        kind = (f"it is a text file (starting {head[:24].decode('utf-8', 'replace')!r})"
                if _looks_like_text(head) else
                f"it is not a zip archive (it starts with the bytes {head[:8]!r})")
        fail(f"is not a readable NPZ archive: {kind}")
    arrays: dict[str, np.ndarray] = {}
    pickled: list[str] = []
    try:
        with np.load(path, allow_pickle=False) as npz:
            for key in npz.files:
                try:
                    value = np.asarray(npz[key])
                    # Byte strings (other tools' names and metadata) as text.
                    arrays[key] = (np.char.decode(value, "utf-8", "replace")
                                   if value.dtype.kind == "S" else value)
                except ValueError as err:
                    if "allow_pickle" not in str(err):
                        raise
                    pickled.append(key)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        fail(f"is not a readable NPZ archive: it is truncated or corrupt ({err})", err)
    if pickled:
        fail(f"holds the array(s) {pickled!r} of Python objects (dtype object), which are not "
             "read (allow_pickle=False): store numbers or strings")
    missing = [k for k in required if k not in arrays]
    if missing:
        fail(f"lacks the required array(s) {missing!r} (it holds {sorted(arrays)!r})")
    for key, kind in (kinds or {}).items():
        if key in arrays and not _KIND_OK[kind](arrays[key].dtype):
            msg = f"{where}: array {key} {_KIND_PROBLEM[kind].format(dtype=arrays[key].dtype)}."
            raise error(msg)
    metadata: dict[str, Any] = {}
    if "metadata" in arrays:
        raw = arrays["metadata"]
        if raw.ndim != 0 or raw.dtype.kind != "U":
            fail(f"has metadata that is not a 0-d string (dtype {raw.dtype}, shape {raw.shape})")
        try:
            metadata = json.loads(str(raw))
        except json.JSONDecodeError as err:
            fail(f"has metadata that is not JSON: {err}", err)
        if not isinstance(metadata, dict):
            fail("has metadata that is not a JSON object")
    return NpzContent(arrays=arrays, metadata=metadata, where=where)
