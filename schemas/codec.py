"""The MessagePack codec: typed encode/decode with one clear error per bad payload.

Every message is a msgspec Struct tagged with "<Name>/<version>" in its `type` field, so a
payload names its own type and a plain `msgpack.unpackb` gives the documented map.
"""

from __future__ import annotations

import functools
import math
import re
import time
from typing import Any, TypeVar, Union, get_args

import msgspec
import numpy as np

from schemas.scan import read_header

T = TypeVar("T")

def _enc_hook(o: Any) -> Any:
    """numpy scalars (a point built from an array) travel as plain numbers."""
    if isinstance(o, np.generic):
        return o.item()
    raise NotImplementedError(f"cannot encode {type(o).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)

# dtypes an Array may carry on the wire, little-endian, so a payload means the same everywhere.
ARRAY_DTYPES = ("|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8", "|b1")
# The largest Array a payload may declare (a PhoXi frame's depth is 3.2 MB) and its most
# dimensions: a shape beyond them is refused as it is decoded, before anything is allocated.
MAX_ARRAY_BYTES = 256 * 1024 * 1024
MAX_NDIM = 8


class SchemaError(ValueError):
    """A payload that does not decode to its declared type. The message names type and field."""

    def __init__(self, type_name: str, field: str, problem: str, action: str = "decode"):
        self.type_name, self.field, self.problem = type_name, field, problem
        where = f" at field `{field}`" if field else ""
        super().__init__(f"cannot {action} {type_name}{where}: {problem}")


class Array(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A numpy array as raw bytes: dtype string (numpy `dtype.str`), shape, C-order data."""

    dtype: str
    shape: list[int]
    data: bytes

    def __post_init__(self):
        if self.dtype not in ARRAY_DTYPES:
            raise ValueError(f"dtype {self.dtype!r} is not one of {', '.join(ARRAY_DTYPES)}")
        if len(self.shape) > MAX_NDIM:
            raise ValueError(f"{len(self.shape)} dimensions, more than {MAX_NDIM}")
        if any(s < 0 for s in self.shape):
            raise ValueError(f"negative dimension in shape {self.shape}")
        # in Python ints: a product that overflows int64 must not wrap round to a small one
        expected = math.prod(self.shape) * np.dtype(self.dtype).itemsize
        if expected > MAX_ARRAY_BYTES or max(self.shape, default=0) > MAX_ARRAY_BYTES:
            raise ValueError(f"shape {self.shape[:MAX_NDIM]} {self.dtype} is over the {MAX_ARRAY_BYTES} bytes an Array may hold")
        if len(self.data) != expected:
            raise ValueError(f"{len(self.data)} data bytes for shape {self.shape} {self.dtype}, expected {expected}")

    @classmethod
    def of(cls, a: np.ndarray) -> "Array":
        a = np.asarray(a)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        a = np.ascontiguousarray(a, dtype=dt)
        return cls(dtype=a.dtype.str, shape=list(a.shape), data=a.tobytes())

    def numpy(self) -> np.ndarray:
        """A read-only view on the bytes (no copy)."""
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype)).reshape(self.shape)


def now_ns() -> int:
    return time.time_ns()


def type_name(t: Any) -> str:
    """`CameraFrame`, or `DetectResult | ErrorReply` for a union."""
    members = get_args(t) if _is_union(t) else (t,)
    return " | ".join(m.__name__ for m in members)


def _is_union(t: Any) -> bool:
    return getattr(t, "__origin__", None) is Union or type(t).__name__ == "UnionType"


@functools.lru_cache(maxsize=None)
def _decoder(t: Any) -> msgspec.msgpack.Decoder:
    return msgspec.msgpack.Decoder(t)


def encode(msg: msgspec.Struct) -> bytes:
    return _ENCODER.encode(msg)


_AT = re.compile(r"^(?P<problem>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)


def decode(data: bytes | bytearray | memoryview, t: type[T]) -> T:
    """Decode `data` into type `t` (a message class or a union of them) or raise SchemaError."""
    try:
        return _decoder(t).decode(data)
    except msgspec.ValidationError as e:
        m = _AT.match(str(e))
        field = (m.group("path") or "").lstrip(".") if m else ""
        problem = m.group("problem") if m else str(e)
        if field == "type" and problem.startswith("Invalid value"):
            problem = f"the payload is a {problem.removeprefix('Invalid value ').strip()} message"
        raise SchemaError(type_name(t), field, problem) from None
    except msgspec.DecodeError as e:
        raise SchemaError(type_name(t), "", f"not a MessagePack map ({e})") from None
    except RecursionError:  # nested deeper than any message, far deeper than its schema
        raise SchemaError(type_name(t), "", "nested deeper than the decoder's recursion limit") from None


class Header(msgspec.Struct):
    """The fields every message has, read without decoding the rest (cheap on big frames)."""

    type: str = ""
    stamp_ns: int = 0
    id: str = ""


def peek(data: bytes | bytearray | memoryview) -> Header:
    """The type tag, stamp and request id of a payload; never raises. A payload msgspec
    refuses (truncated, nested too deep, a header field of the wrong type) is walked by
    `schemas.scan` for the fields it does hold; empty fields when it is not a message."""
    try:
        return _decoder(Header).decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
        pass
    try:
        return Header(**read_header(data))
    except Exception:  # a bug in the walk must not become a crash of the caller
        return Header()


def to_plain(msg: Any, *, arrays: str = "summary") -> Any:
    """A JSON-friendly view of a message: Arrays summarised (dtype, shape, stats) or kept whole."""

    def conv(o: Any) -> Any:
        if isinstance(o, Array):
            if arrays == "full":
                return o.numpy().tolist()
            a = o.numpy()
            out: dict[str, Any] = {"dtype": o.dtype, "shape": o.shape}
            if a.size and a.dtype.kind in "fiub":
                out |= {"min": float(a.min()), "max": float(a.max()), "mean": round(float(a.mean()), 6)}
            return out
        if isinstance(o, msgspec.Struct):
            d = {"type": o.__struct_config__.tag} if o.__struct_config__.tag else {}
            for f in o.__struct_fields__:
                d[f] = conv(getattr(o, f))
            return d
        if isinstance(o, (list, tuple)):
            return [conv(x) for x in o]
        if isinstance(o, dict):
            return {k: conv(v) for k, v in o.items()}
        if isinstance(o, bytes):
            return f"<{len(o)} bytes>"
        return o

    return conv(msg)
