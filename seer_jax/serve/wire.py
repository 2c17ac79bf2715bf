"""msgpack with numpy arrays, as openpi's websocket protocol sends them.

An array travels as the map {"__ndarray__": True, "data": raw bytes, "dtype": dtype.str, "shape": [...]} and a
numpy scalar as {"__npgeneric__": True, "data": value, "dtype": dtype.str}. openpi's client writes these
keys as msgpack binary (b"__ndarray__") and reads only that form, so `packb` writes binary keys; `unpackb`
accepts binary and text keys. Object, void and complex arrays are refused both ways, and a decoded array
must have exactly the bytes its dtype and shape need.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

_KINDS = set("biuf")  # bool, signed, unsigned, float


class WireError(ValueError):
    """A message is not valid msgpack, or an array in it is malformed."""


def _check_dtype(dtype: np.dtype, where: str) -> None:
    if dtype.kind not in _KINDS:
        raise WireError(f"{where}: dtype {dtype.str!r} is not sent; use bool, integer or float arrays")


def _encode(obj):
    if isinstance(obj, np.ndarray):
        _check_dtype(obj.dtype, "array")
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        _check_dtype(obj.dtype, "scalar")
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__} over msgpack")


def _get(obj: dict, key: str):
    return obj[key] if key in obj else obj.get(key.encode())


def _decode(obj: dict):
    if _get(obj, "__ndarray__") is True:
        data, dtype, shape = _get(obj, "data"), _get(obj, "dtype"), _get(obj, "shape")
        if not isinstance(data, bytes) or not isinstance(dtype, (str, bytes)) or not isinstance(shape, (list, tuple)):
            raise WireError("an __ndarray__ map needs data (bytes), dtype (str) and shape (list)")
        try:
            dt = np.dtype(dtype.decode() if isinstance(dtype, bytes) else dtype)
        except TypeError as e:
            raise WireError(f"array dtype {dtype!r} is not a numpy dtype: {e}") from None
        _check_dtype(dt, "array")
        if not all(isinstance(s, int) and s >= 0 for s in shape):
            raise WireError(f"array shape {shape!r} is not a list of non-negative integers")
        if len(data) != math.prod(shape) * dt.itemsize:
            raise WireError(f"array of shape {list(shape)} and dtype {dt.str} needs {math.prod(shape) * dt.itemsize} "
                            f"bytes, got {len(data)}")
        return np.frombuffer(data, dtype=dt).reshape(shape)
    if _get(obj, "__npgeneric__") is True:
        try:
            dt = np.dtype(_get(obj, "dtype"))
        except TypeError as e:
            raise WireError(f"scalar dtype is not a numpy dtype: {e}") from None
        _check_dtype(dt, "scalar")
        return dt.type(_get(obj, "data"))
    return obj


def packb(obj) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpackb(data: bytes):
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False)
    except WireError:
        raise
    except (ValueError, TypeError) as e:  # msgpack's unpack errors are ValueErrors
        raise WireError(f"the message is not valid msgpack: {type(e).__name__}: {e}") from None
