"""msgpack with numpy arrays, as chip_vla's ZMQ services put them on the wire.

An array is the map ``{"__ndarray__": True, "dtype": "<f4", "shape": [H, 35], "data": <raw bytes>}``
(little-endian, C order): no pickle, readable from any language with msgpack. Only plain types,
lists, dicts, bytes and arrays pass; anything else is a :class:`CodecError`.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from chip_vla.runtime.errors import ChipRuntimeError

_ALLOWED_KINDS = "biufc?"  # bool, signed/unsigned int, float, complex, bool


class CodecError(ChipRuntimeError, ValueError):
    """A value that cannot be (de)serialised."""


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _ALLOWED_KINDS:
            raise CodecError(f"arrays of dtype {obj.dtype} cannot be sent (numeric and bool only)")
        a = np.ascontiguousarray(obj)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        return {"__ndarray__": True, "dtype": dt.str, "shape": list(a.shape), "data": a.astype(dt, copy=False).tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise CodecError(f"cannot serialise a {type(obj).__name__}")


def _hook(obj: dict) -> Any:
    if obj.get("__ndarray__") is True:
        try:
            dt = np.dtype(obj["dtype"])
            if dt.kind not in _ALLOWED_KINDS:
                raise CodecError(f"array dtype {dt} is not allowed")
            return np.frombuffer(obj["data"], dtype=dt).reshape(obj["shape"]).copy()
        except (KeyError, TypeError, ValueError) as e:
            raise CodecError(f"malformed array entry: {e}") from None
    return obj


def pack(obj: Any) -> bytes:
    try:
        return msgpack.packb(obj, default=_default, use_bin_type=True)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise CodecError(f"cannot serialise message: {e}") from None


def unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, object_hook=_hook, raw=False, strict_map_key=False)
    except CodecError:
        raise
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise CodecError(f"not a msgpack message ({type(e).__name__}: {e})") from None
