"""Validation helpers shared by the format readers.

Each helper raises :class:`~hoicap.errors.FormatError` naming the file and the
field, with what was expected and what was found.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import FormatError, SchemaVersionError

Shape = Sequence[int | str | None]


def _shape_str(shape: Shape, dims: dict[str, int] | None = None) -> str:
    """``[T, 8192, 3]``: known named sizes are shown as numbers, unknown ones by name, free ones as ``*``."""
    dims = dims or {}
    return "[" + ", ".join("*" if s is None else str(dims.get(s, s)) if isinstance(s, str) else str(s)
                           for s in shape) + "]"


def check_array(
    path: Path,
    field: str,
    value: Any,
    shape: Shape,
    dtype: type | Sequence[type] | None = None,
    dims: dict[str, int] | None = None,
    finite: bool = False,
) -> np.ndarray:
    """Check ``value`` is an array of ``shape`` and ``dtype``; returns it.

    ``shape`` entries: an int (exact), ``None`` (any) or a name such as ``"T"``
    that must be the same wherever it appears; resolved names are stored in
    ``dims``, which callers share between fields of one file.
    """
    if dims is None:
        dims = {}
    known = dict(dims)
    if value is None:
        raise FormatError(path, "missing", field)
    try:
        arr = np.asarray(value)
    except ValueError:  # a ragged nested list read from JSON
        raise FormatError(path, f"expected shape {_shape_str(shape, known)}, got a ragged list", field) from None
    if arr.ndim != len(shape):
        raise FormatError(path, f"expected shape {_shape_str(shape, known)}, got {tuple(arr.shape)}", field)
    for size, want in zip(arr.shape, shape, strict=True):
        if isinstance(want, str):
            have = dims.setdefault(want, size)
            if have != size:
                raise FormatError(path, f"expected shape {_shape_str(shape, known)}, got {tuple(arr.shape)}", field)
        elif want is not None and size != want:
            raise FormatError(path, f"expected shape {_shape_str(shape, known)}, got {tuple(arr.shape)}", field)
    if dtype is not None:
        allowed = tuple(dtype) if isinstance(dtype, (list, tuple)) else (dtype,)
        if not any(arr.dtype == np.dtype(d) for d in allowed):
            names = " or ".join(np.dtype(d).name for d in allowed)
            raise FormatError(path, f"expected dtype {names}, got {arr.dtype}", field)
    if finite and arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise FormatError(path, f"holds {bad} NaN or infinite values", field)
    return arr


def check_pose_stack(path: Path, field: str, value: Any, dims: dict[str, int], frames: str,
                     allow_nan: bool = False) -> np.ndarray:
    """Check a stack of rigid 4x4 transforms [F, 4, 4] (NaN rows allowed when ``allow_nan``)."""
    arr = check_array(path, field, value, (frames, 4, 4), (np.float64, np.float32), dims,
                      finite=not allow_nan)
    ok = np.all(np.isfinite(arr.reshape(len(arr), -1)), axis=1)
    good = arr[ok]
    if len(good):
        if not np.allclose(good[:, 3], [0, 0, 0, 1], atol=1e-6):
            raise FormatError(path, "last row of every pose must be [0, 0, 0, 1]", field)
        rot = good[:, :3, :3]
        err = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max()
        if err > 1e-3:
            raise FormatError(path, f"rotation part is not orthonormal (max error {err:.2e})", field)
    if allow_nan:
        partial = ~ok & np.any(np.isfinite(arr.reshape(len(arr), -1)), axis=1)
        if np.any(partial):
            raise FormatError(path, "a pose is partly NaN; an unposed frame must be all NaN", field)
    return arr


def check_intrinsics(path: Path, field: str, value: Any) -> np.ndarray:
    """Check a pinhole matrix K [3, 3] with positive focal lengths and last row [0, 0, 1]."""
    K = check_array(path, field, value, (3, 3), None, finite=True).astype(np.float64)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise FormatError(path, "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0", field)
    return K


def require(path: Path, doc: Mapping[str, Any], field: str, types: type | tuple[type, ...]) -> Any:
    """Return ``doc[field]`` after checking it exists and has one of ``types``."""
    if field not in doc:
        raise FormatError(path, "missing", field)
    value = doc[field]
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in _as_tuple(types)):
        want = " or ".join(t.__name__ for t in _as_tuple(types))
        raise FormatError(path, f"expected {want}, got {type(value).__name__}", field)
    return value


def _as_tuple(types: type | tuple[type, ...]) -> tuple[type, ...]:
    return types if isinstance(types, tuple) else (types,)


def check_header(path: Path, doc: Any, format_name: str, known_version: int) -> int:
    """Check the ``format`` and ``schema_version`` fields every hoicap file starts with."""
    if not isinstance(doc, Mapping):
        raise FormatError(path, f"expected a JSON object, got {type(doc).__name__}")
    fmt = doc.get("format")
    if fmt != format_name:
        raise FormatError(path, f"expected '{format_name}', got {fmt!r}", "format")
    version = require(path, doc, "schema_version", int)
    if version > known_version:
        raise SchemaVersionError(
            path,
            f"schema version {version} is newer than this hoicap reads ({known_version}); "
            "upgrade hoicap (`pip install -U hoicap`)",
            "schema_version",
        )
    if version < 1:
        raise FormatError(path, f"invalid schema version {version}", "schema_version")
    return version


def check_labels(path: Path, field: str, labels: np.ndarray, label_names: Mapping[int, str]) -> None:
    """Check every label is 0 or a key of ``label_names``."""
    present = np.unique(labels)
    unknown = [int(v) for v in present if v != 0 and int(v) not in label_names]
    if unknown:
        raise FormatError(path, f"labels {unknown} are not in label_names {dict(label_names)}", field)


def label_names_from_json(path: Path, raw: Any, field: str = "label_names") -> dict[int, str]:
    """JSON ``{"1": "left_hand", ...}`` -> ``{1: "left_hand", ...}`` (keys 1..255)."""
    if not isinstance(raw, Mapping):
        raise FormatError(path, f"expected an object mapping label to name, got {type(raw).__name__}", field)
    out: dict[int, str] = {}
    for key, name in raw.items():
        try:
            label = int(key)
        except (TypeError, ValueError):
            raise FormatError(path, f"label {key!r} is not an integer", field) from None
        if not 1 <= label <= 255 or not isinstance(name, str):
            raise FormatError(path, f"label {key!r}: expected 1..255 mapped to a name", field)
        out[label] = name
    return out


def check_declared(path: Path, members: Mapping[str, tuple[tuple[int, ...], np.dtype]],
                   specs: Mapping[str, tuple[Shape, Any]], dims: dict[str, int] | None = None) -> None:
    """Check an .npz's arrays from their headers (:func:`hoicap.io.npz_members`), before anything is decompressed.

    ``specs``: ``{field: (shape, dtype)}`` as :func:`check_array` takes them; each declared array is checked as a
    zero-stride view of its shape and dtype, so a header declaring gigabytes costs nothing.
    """
    for field, (shape, dtype) in specs.items():
        if field not in members:
            raise FormatError(path, "missing", field)
        have_shape, have_dtype = members[field]
        try:
            view = np.broadcast_to(np.zeros((), have_dtype), have_shape)
        except (TypeError, ValueError) as e:
            raise FormatError(path, f"declares an unusable array ({have_dtype}, {have_shape}: {e})", field) from None
        check_array(path, field, view, shape, dtype, dims)
