"""The codec on hostile payloads: nesting thousands deep, lengths declared past the end, a cut,
header fields of the wrong type, Arrays that declare huge shapes. Each is a SchemaError (a
malformed request), never another exception, and `peek` still reads the id where it can."""

from __future__ import annotations

import time

import msgpack
import pytest

import schemas as s
from schemas import codec, scan

HEAD = msgpack.packb("type") + msgpack.packb("Ping/1") + msgpack.packb("id") + msgpack.packb("q:1")
REQUEST = s.Ping | s.FrameRequest


def deep(depth: int, kind: str) -> bytes:
    return (b"\x91" if kind == "array" else b"\x81\xa1k") * depth + b"\xc0"


@pytest.mark.parametrize("kind,depth", [("array", 40), ("array", 1000), ("map", 5000), ("array", 100_000)])
@pytest.mark.parametrize("where", ["before the id", "after the id"])
def test_deep_nesting_is_malformed_and_the_id_still_read(kind, depth, where):
    field = msgpack.packb("zz") + deep(depth, kind)
    payload = b"\x83" + (field + HEAD if where == "before the id" else HEAD + field)
    with pytest.raises(s.SchemaError):
        s.decode(payload, REQUEST)
    with pytest.raises(s.SchemaError):
        s.decode(payload, s.AnyMessage)
    # the walk for the header gives up after scan.MAX_ITEMS values: an id behind more is not read
    assert s.peek(payload).id == ("q:1" if where == "after the id" or depth < scan.MAX_ITEMS else "")


@pytest.mark.parametrize("head", [b"\xdb", b"\xc6", b"\xdd", b"\xdf", b"\xc9"])  # str, bin, array, map, ext: 32-bit lengths
def test_a_length_declared_past_the_end_is_malformed_at_once(head):
    payload = b"\x83" + HEAD + msgpack.packb("zz") + head + b"\xff\xff\xff\xf0" + b"abc"
    t0 = time.perf_counter()
    with pytest.raises(s.SchemaError) as e:
        s.decode(payload, REQUEST)
    assert s.peek(payload).id == "q:1"
    assert time.perf_counter() - t0 < 0.5
    assert "zz" in str(e.value) or "truncated" in str(e.value)


def test_a_cut_payload_keeps_its_id_when_the_cut_is_after_it():
    whole = s.encode(s.FrameRequest(id="q:7", min_state_seq=3, stamp_ns=5))
    for n in range(len(whole)):
        with pytest.raises(s.SchemaError):
            s.decode(whole[:n], REQUEST)
        h = s.peek(whole[:n])
        assert h.id in ("", "q:7") and (h.id == "q:7") == (n >= whole.index(b"q:7") + 3)


def test_header_fields_of_the_wrong_type():
    h = s.peek(msgpack.packb({"type": 5, "stamp_ns": "late", "id": "q:2", "x": [1]}))
    assert (h.type, h.stamp_ns, h.id) == ("", 0, "q:2")
    assert s.peek(msgpack.packb({"type": "Ping/1", "id": 7})).id == ""
    for junk in (b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb("id"), bytes(range(256))):
        assert s.peek(junk) == codec.Header()


def test_the_header_walk_gives_up_on_a_payload_too_long_to_walk():
    payload = b"\x82" + msgpack.packb("zz") + b"\xdd" + (10**6).to_bytes(4, "big") + b"\xc0" * 10**6 + HEAD[:-4]
    t0 = time.perf_counter()
    assert scan.read_header(payload) == {}
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("shape", [[2**32, 2**32], [2**62, 4], [0, 2**62], [2**20, 2**20], [1] * 9, [-1, 0]])
def test_an_array_declaring_a_huge_shape_is_refused_before_anything_is_allocated(shape):
    payload = msgpack.packb({"dtype": "<f8", "shape": shape, "data": b""})
    with pytest.raises(s.SchemaError) as e:
        s.decode(payload, s.Array)
    assert "shape" in str(e.value) or "dimension" in str(e.value)


def test_the_largest_array_allowed_still_decodes(monkeypatch):
    monkeypatch.setattr(codec, "MAX_ARRAY_BYTES", 4096)  # the bound as it is, without 256 MB of test data
    n = codec.MAX_ARRAY_BYTES
    a = s.decode(msgpack.packb({"dtype": "<u2", "shape": [n // 2], "data": bytes(n)}), s.Array)
    assert a.numpy().shape == (n // 2,)
    with pytest.raises(s.SchemaError) as e:
        s.decode(msgpack.packb({"dtype": "<u2", "shape": [n // 2 + 1], "data": bytes(n + 2)}), s.Array)
    assert "over the 4096 bytes" in str(e.value)
