"""Readers of ``candidates.npz`` fields: each checks dtype and shape and refuses with one
:class:`InputError` line naming the file, the field and what it holds."""

from __future__ import annotations

import numpy as np

from hands_kernel.errors import InputError, short_repr

__all__ = ["I64", "count_field", "describe", "float_field", "id_array", "int_field", "text_field"]


def describe(a: np.ndarray) -> str:
    return f"dtype {a.dtype} shape {a.shape}"


def float_field(path, data, key, ndim, shape=None, default=None, allow_nonfinite=False) -> np.ndarray:
    """``data[key]`` as float64: real floating or integer dtype (never bool, text, complex)."""
    if key not in data:
        return default
    a = data[key]
    if a.dtype.kind not in "fiu":
        raise InputError(f"{path}: field '{key}': expected numbers, got {describe(a)}")
    if a.ndim != ndim or (shape is not None and a.shape != tuple(shape)):
        want = f"shape {tuple(shape)}" if shape is not None else f"{ndim} dimensions"
        raise InputError(f"{path}: field '{key}': expected {want}, got shape {a.shape}")
    a = np.asarray(a, dtype=np.float64)
    if not allow_nonfinite and a.size and not np.isfinite(a).all():
        raise InputError(f"{path}: field '{key}': holds NaN or infinite numbers")
    return a


I64 = int(np.iinfo(np.int64).max)


def id_array(ids) -> np.ndarray:
    """Ids as int64, or uint64 where one exceeds int64 (a hand of more than 2^63 candidates)."""
    ids = np.asarray(ids)
    if ids.dtype == np.uint64 and ids.size and int(ids.max()) > I64:
        return ids
    return ids.astype(np.int64)


def count_field(path, data, N: int) -> int:
    if "candidate_count" in data and data["candidate_count"].dtype.kind == "U":
        text = str(data["candidate_count"])
        if data["candidate_count"].shape != () or not text.isdigit():
            raise InputError(f"{path}: field 'candidate_count': expected integers or their decimal digits, "
                             f"got {short_repr(text)}")
        return int(text)
    return int(int_field(path, data, "candidate_count", (), np.array(N)))


def int_field(path, data, key, shape, default, unsigned: bool = False) -> np.ndarray:
    """``data[key]`` as int64: an integer dtype only (a float id of 1.5 or 1.0 is refused alike:
    ids index the enumeration, and synth writes them as integers). ``unsigned``: a uint64 array
    beyond int64 is kept as it is (the ids of s = 6)."""
    if key not in data:
        return np.asarray(default, dtype=np.int64)
    a = data[key]
    if a.dtype.kind not in "iu":
        raise InputError(f"{path}: field '{key}': expected integers, got {describe(a)}")
    if a.shape != tuple(shape):
        raise InputError(f"{path}: field '{key}': expected shape {tuple(shape)}, got {a.shape}")
    if a.dtype.kind == "u" and a.size and int(a.max()) > np.iinfo(np.int64).max:
        if unsigned and a.dtype == np.uint64:
            return a
        raise InputError(f"{path}: field '{key}': value {int(a.max())} does not fit int64")
    return a.astype(np.int64)


def text_field(path, data, key) -> str:
    if key not in data:
        return ""
    a = data[key]
    if a.dtype.kind != "U" or a.shape != ():
        raise InputError(f"{path}: field '{key}': expected a text scalar, got {describe(a)}")
    return str(a)
