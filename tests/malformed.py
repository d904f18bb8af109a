"""Malformed request payloads for a service's `req` key, for the property tests
(tests/services/test_bad_input.py, through hypothesis's `st.randoms`) and the fuzz bench
(bench/fuzz.py, through a seeded `random.Random`).

Each payload starts from a valid request of one of the key's types, built from its schema
(so it follows the message types as they change), and breaks it one way: an unknown field, a
missing or mistyped field, a wrong tag, nesting thousands deep, an Array declaring a huge
shape, a length declared past the end, a cut, trailing bytes; or it is no message at all.
`make` returns it with whether its id can be read (then the service must answer an ErrorReply
of kind "malformed" with that id) and checks it does not decode: nothing sent is ever a valid
request, so no motion and no rollout ever runs.
"""

from __future__ import annotations

import copy
import functools
import random
from dataclasses import dataclass
from typing import Any

import msgpack
import msgspec

from schemas import codec, keys
from schemas.messages import BY_TAG


@dataclass
class Payload:
    data: bytes
    rid: str  # the id it carries, "" when it cannot be read
    how: str  # which defect


def _value(t: Any, depth: int = 0) -> Any:
    """A plain value of msgspec type info `t`: the smallest one that validates."""
    ti = msgspec.inspect
    if isinstance(t, ti.StructType):
        if t.cls is codec.Array:
            return {"dtype": "|u1", "shape": [1, 1, 3], "data": b"\0\0\0"}
        d = {t.tag_field: t.tag} if t.tag_field else {}
        return d | {f.encode_name: _value(f.type, depth + 1) for f in t.fields if f.required}
    if isinstance(t, ti.UnionType):
        return _value(next((m for m in t.types if isinstance(m, ti.NoneType)), t.types[0]), depth)
    if isinstance(t, ti.LiteralType):
        return t.values[0]
    if isinstance(t, ti.TupleType):
        return [_value(x, depth + 1) for x in t.item_types]
    if isinstance(t, (ti.ListType, ti.VarTupleType, ti.SetType, ti.FrozenSetType)):
        return []
    if isinstance(t, ti.DictType):
        return {}
    return {ti.StrType: "x", ti.IntType: 0, ti.FloatType: 0.0, ti.BoolType: False, ti.NoneType: None,
            ti.BytesType: b""}.get(type(t), None)


@functools.lru_cache(maxsize=None)
def _base(cls: type) -> dict:
    return _value(msgspec.inspect.type_info(cls))


def base(cls: type, rid: str) -> dict:
    """A valid request of type `cls` as a plain map, its tag and id first."""
    d = copy.deepcopy(_base(cls))
    return {"type": d.pop("type"), "id": rid} | {k: v for k, v in d.items() if k != "id"}


def _nest(depth: int, kind: str) -> bytes:
    """A value nested `depth` deep, as raw MessagePack (msgpack.packb would recurse)."""
    if kind == "array":
        return b"\x91" * depth + b"\xc0"
    return b"\x81\xa1k" * depth + b"\xc0"


def _array_paths(v: Any, path: tuple = ()) -> list[tuple]:
    """Where the Arrays are in a plain value."""
    if isinstance(v, dict):
        if set(v) == {"dtype", "shape", "data"}:
            return [path]
        return [p for k, x in v.items() for p in _array_paths(x, path + (k,))]
    return []


def _set(d: dict, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


WRONG = ["x", [1], {"a": 1}, None, True, b"\x00", -1, 1.5, 2**64 - 1, -(2**63)]


def _wrong_type(r: random.Random, d: dict, cls: type) -> str:
    """Set one field to a value it cannot hold; returns its name ('' if none was found)."""
    fields = [k for k in d if k not in ("type", "id")] + ["stamp_ns"]
    for _ in range(20):
        k, v = r.choice(fields), r.choice(WRONG)
        trial = d | {k: v}
        try:
            codec.decode(msgpack.packb(trial), cls)
        except codec.SchemaError:
            d[k] = v
            return k
    return ""


def _head_end(d: dict) -> int:
    """The number of bytes up to the end of the id's value in packb(d) (tag and id first)."""
    p = msgpack.Packer()
    return len(p.pack_map_header(len(d))) + sum(len(msgpack.packb(x)) for x in ("type", d["type"], "id", d["id"]))


def _pack(d: dict, extra: bytes = b"", extra_entries: int = 0) -> bytes:
    """packb(d) with raw key/value bytes appended inside the map."""
    p = msgpack.Packer()
    out = p.pack_map_header(len(d) + extra_entries)
    return out + b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in d.items()) + extra


DEFECTS = ("unknown-field", "missing-field", "wrong-type", "wrong-tag", "deep-array", "deep-map", "huge-shape",
           "huge-length", "cut", "trailing", "id-not-a-string", "empty-id", "not-a-map", "garbage")


def _one(r: random.Random, cls: type, rid: str, how: str) -> Payload:
    d = base(cls, rid)
    if how == "unknown-field":
        d["zz_" + str(r.randrange(1000))] = r.choice(WRONG)
    elif how == "missing-field":
        required = [k for k in d if k not in ("type", "id")]
        if not required:
            return _one(r, cls, rid, "unknown-field")
        del d[r.choice(required)]
    elif how == "wrong-type":
        if not _wrong_type(r, d, cls):
            return _one(r, cls, rid, "unknown-field")
    elif how == "wrong-tag":
        d["type"] = r.choice([*[t for t in BY_TAG if t != d["type"]], d["type"].replace("/1", "/9"), "", 7, None])
    elif how in ("deep-array", "deep-map"):
        depth = r.choice([40, 200, 1000, 5000, 30000])
        key = r.choice([k for k in d if k not in ("type", "id")] + ["zz_deep"])
        d.pop(key, None)
        return Payload(_pack(d, msgpack.packb(key) + _nest(depth, how[5:]), 1), rid, how)
    elif how == "huge-shape":
        paths = _array_paths(d)
        if not paths:
            return _one(r, cls, rid, "huge-length")
        shape = r.choice([[2**32, 2**32, 3], [2**40], [0, 2**62], [1] * 40, [2**31, 2**31, 2**31]])
        _set(d, r.choice(paths), {"dtype": "|u1", "shape": shape, "data": b""})
    elif how == "huge-length":
        head = r.choice([b"\xdb", b"\xc6", b"\xdd", b"\xdf"])  # str32, bin32, array32, map32
        return Payload(_pack(d, msgpack.packb("zz_huge") + head + b"\xff\xff\xff\xf0" + r.randbytes(r.randrange(8)), 1),
                       rid, how)
    elif how == "cut":
        data = msgpack.packb(d)
        n = r.randrange(len(data))
        return Payload(data[:n], rid if n >= _head_end(d) else "", how)
    elif how == "trailing":
        return Payload(msgpack.packb(d) + r.randbytes(r.randrange(1, 9)), rid, how)
    elif how == "id-not-a-string":
        d["id"] = r.choice([5, None, [rid], {"id": rid}, rid.encode()])
        return Payload(msgpack.packb(d), "", how)
    elif how == "empty-id":
        d["id"] = ""
        d["zz"] = 1
        return Payload(msgpack.packb(d), "", how)
    elif how == "not-a-map":
        return Payload(msgpack.packb(r.choice([[d], 5, "x", None, [], b"xyz", 1.5])), "", how)
    elif how == "garbage":
        return Payload(r.randbytes(r.randrange(0, 300)), "", how)
    return Payload(msgpack.packb(d), rid, how)


def make(r: random.Random, service: str, rid: str, how: str | None = None) -> Payload:
    """One malformed payload for `<service>/req`, never a valid request of it."""
    t = keys.TOPICS[service]["req"]
    types = keys.members(t)  # Ping included: a malformed Ping is malformed too
    for _ in range(50):
        p = _one(r, r.choice(types), rid, how or r.choice(DEFECTS))
        try:
            codec.decode(p.data, t)
        except codec.SchemaError:
            return p
    raise AssertionError(f"no malformed payload for {service} ({how})")
