"""Array codec: float64 little-endian bytes plus an explicit shape.

Every array in the database goes through this module, so the on-disk format is one
decision: C-order ``<f8`` bytes in a BLOB column and the shape as a JSON list in a
sibling column. Reading checks that the byte count matches the shape, so a truncated
or mislabelled blob raises :class:`CodecError` instead of silently reshaping.

Per-model state arrays (models may have different state dimensions) are packed into
one blob by :func:`encode_many` with a list of shapes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

DTYPE = np.dtype("<f8")


class CodecError(ValueError):
    """A stored array does not match its recorded shape (or the shape is malformed)."""


def _check_shape(shape, field: str) -> tuple[int, ...]:
    if not isinstance(shape, (list, tuple)):
        raise CodecError(f"{field}: shape must be a list of non-negative integers, got {shape!r}")
    out = []
    for d in shape:
        # bool is an int subclass; a shape of [True] is a bug, not a dimension
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise CodecError(f"{field}: shape must be a list of non-negative integers, got {list(shape)!r}")
        out.append(int(d))
    return tuple(out)


def encode(array, field: str = "array") -> tuple[bytes, list[int]]:
    """Return ``(bytes, shape)`` for a real array (converted to little-endian float64)."""
    arr = np.asarray(array)
    if arr.dtype.kind not in "biuf":
        raise CodecError(f"{field}: expected a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(DTYPE, order="C", copy=False)  # (ascontiguousarray would turn 0-d into 1-d)
    return arr.tobytes(order="C"), list(arr.shape)


def decode(data: bytes | memoryview | None, shape, field: str = "array") -> np.ndarray:
    """Inverse of :func:`encode`; validates the byte count against ``shape``."""
    if data is None:
        raise CodecError(f"{field}: no data stored")
    dims = _check_shape(shape, field)
    raw = bytes(data)
    expected = math.prod(dims) * DTYPE.itemsize
    if len(raw) != expected:
        raise CodecError(f"{field}: stored {len(raw)} bytes but shape {list(dims)} needs {expected}")
    # copy so the result is writeable and native-endian
    return np.frombuffer(raw, dtype=DTYPE).reshape(dims).astype(np.float64, copy=True)


def encode_many(arrays: Sequence, field: str = "arrays") -> tuple[bytes, list[list[int]]]:
    """Pack several arrays into one blob; returns ``(bytes, [shape, ...])``."""
    blobs, shapes = [], []
    for i, a in enumerate(arrays):
        b, s = encode(a, f"{field}[{i}]")
        blobs.append(b)
        shapes.append(s)
    return b"".join(blobs), shapes


def decode_many(data: bytes | memoryview | None, shapes, field: str = "arrays") -> list[np.ndarray]:
    """Inverse of :func:`encode_many`; the blob must be exactly the sum of the parts."""
    if data is None:
        raise CodecError(f"{field}: no data stored")
    if not isinstance(shapes, (list, tuple)):
        raise CodecError(f"{field}: expected a list of shapes, got {shapes!r}")
    raw = bytes(data)
    dims = [_check_shape(s, f"{field}[{i}]") for i, s in enumerate(shapes)]
    sizes = [math.prod(d) * DTYPE.itemsize for d in dims]
    if sum(sizes) != len(raw):
        raise CodecError(f"{field}: stored {len(raw)} bytes but shapes {[list(d) for d in dims]} need {sum(sizes)}")
    out, pos = [], 0
    for i, (d, n) in enumerate(zip(dims, sizes)):
        out.append(decode(raw[pos : pos + n], list(d), f"{field}[{i}]"))
        pos += n
    return out


def float_or_none(value) -> float | None:
    """SQL has no NaN (SQLite stores it as NULL anyway): map non-finite floats to None."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def none_to_nan(value) -> float:
    return float("nan") if value is None else float(value)
