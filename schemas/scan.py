"""A MessagePack walk that never recurses and never allocates what a payload declares: the
fields of a message's header (`type`, `stamp_ns`, `id`) read as far as the payload goes, for a
payload msgspec refused (truncated, nested thousands deep, a field of the wrong type), so a
malformed request whose id can be read still gets its ErrorReply.

It reads lengths and counts, never trusts them (a string declared 4 GB long past the end of
the payload is where the walk stops) and gives up after MAX_ITEMS values, so a hostile
payload costs at most some 50 ms.
"""

from __future__ import annotations

MAX_ITEMS = 50_000  # values walked before giving up on the header (~50 ms, the most one payload costs)
HEADER_FIELDS = ("type", "stamp_ns", "id")


class _Stop(Exception):
    """The walk cannot go on: truncated, not MessagePack, or too long to walk."""


def _uint(data: bytes, i: int, n: int) -> int:
    if i + n > len(data):
        raise _Stop("truncated")
    return int.from_bytes(data[i:i + n], "big")


def _head(data: bytes, i: int) -> tuple[int, int, int]:
    """(size of the value's own bytes, its number of child values, offset past its header) of
    the value at `i`: a container's children follow it, a scalar's bytes are its size."""
    if i >= len(data):
        raise _Stop("truncated")
    b = data[i]
    if b <= 0x7F or b >= 0xE0 or b in (0xC0, 0xC2, 0xC3):  # fixints, nil, booleans
        return 0, 0, i + 1
    if b <= 0x8F:
        return 0, 2 * (b & 0x0F), i + 1  # fixmap
    if b <= 0x9F:
        return 0, b & 0x0F, i + 1  # fixarray
    if b <= 0xBF:
        return b & 0x1F, 0, i + 1  # fixstr
    if b in (0xC4, 0xC5, 0xC6, 0xD9, 0xDA, 0xDB):  # bin 8/16/32, str 8/16/32
        n = (1, 2, 4)[(b - 0xC4) % 3 if b < 0xD9 else b - 0xD9]
        return _uint(data, i + 1, n), 0, i + 1 + n
    if b in (0xC7, 0xC8, 0xC9):  # ext 8/16/32: a type byte, then the data
        n = (1, 2, 4)[b - 0xC7]
        return _uint(data, i + 1, n) + 1, 0, i + 1 + n
    if b in (0xCA, 0xCB, 0xCC, 0xCD, 0xCE, 0xCF, 0xD0, 0xD1, 0xD2, 0xD3):  # floats, ints
        return {0xCA: 4, 0xCB: 8}.get(b, 1 << ((b - 0xCC) % 4)), 0, i + 1
    if 0xD4 <= b <= 0xD8:  # fixext 1-16, with its type byte
        return 1 + (1 << (b - 0xD4)), 0, i + 1
    if b in (0xDC, 0xDD, 0xDE, 0xDF):  # array 16/32, map 16/32
        n = 2 if b in (0xDC, 0xDE) else 4
        return 0, _uint(data, i + 1, n) * (2 if b >= 0xDE else 1), i + 1 + n
    raise _Stop(f"byte 0x{b:02x} at {i} is not MessagePack")  # 0xC1, never used


def skip(data: bytes, i: int, budget: list[int]) -> int:
    """The offset past the one value at `i` and everything inside it, without recursion."""
    todo = 1  # values left to walk, this container's and those of the ones around it
    while todo:
        budget[0] -= 1
        if budget[0] < 0:
            raise _Stop("too many values to walk")
        size, children, i = _head(data, i)
        i += size
        if i > len(data):
            raise _Stop("truncated")
        todo += children - 1
    return i


def _scalar(data: bytes, i: int) -> str | int | None:
    """The str or int at `i`, None for any other value (or one cut short)."""
    if i >= len(data):
        return None
    b = data[i]
    try:
        if 0xA0 <= b <= 0xBF or b in (0xD9, 0xDA, 0xDB):
            size, _, j = _head(data, i)
            return data[j:j + size].decode() if j + size <= len(data) else None
        if b <= 0x7F:
            return b
        if b >= 0xE0:
            return b - 0x100
        if 0xCC <= b <= 0xD3:
            n = 1 << ((b - 0xCC) % 4)
            if i + 1 + n > len(data):
                return None
            return int.from_bytes(data[i + 1:i + 1 + n], "big", signed=b >= 0xD0)
    except (UnicodeDecodeError, _Stop):
        return None
    return None


def read_header(data: bytes | bytearray | memoryview) -> dict[str, str | int]:
    """The header fields of a top-level map (`type` and `id` strings, `stamp_ns` an int) that
    come before the payload stops making sense; {} when it is not a map at all."""
    data = bytes(data)
    found: dict[str, str | int] = {}
    if not data or not (0x80 <= data[0] <= 0x8F or data[0] in (0xDE, 0xDF)):
        return found
    budget = [MAX_ITEMS]
    try:
        _, children, i = _head(data, 0)
        for _ in range(children // 2):
            key = _scalar(data, i)
            i = skip(data, i, budget)
            value = _scalar(data, i)
            if key in HEADER_FIELDS and key not in found and isinstance(value, int if key == "stamp_ns" else str):
                found[key] = value
            i = skip(data, i, budget)
    except _Stop:
        pass
    return found
