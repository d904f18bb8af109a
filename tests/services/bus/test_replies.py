"""The retry cache is bounded in bytes as well as in count: unit tests, and a real service
process answering big Pings keeps its memory."""

from __future__ import annotations

from pathlib import Path


import schemas as s
from services.bus.replies import ReplyCache


def test_the_cache_keeps_the_newest_within_count_and_bytes():
    c = ReplyCache(max_items=3, max_bytes=100)
    for i in range(5):
        c.put(i, bytes(10))
    assert len(c) == 3 and c.get(0) is None and c.get(4) == bytes(10) and c.nbytes == 30
    c.put("big", bytes(60))
    assert c.nbytes <= 100 and c.get("big") is not None and c.get(2) is None
    c.put("huge", bytes(101))  # bigger than the whole bound: not kept, nothing else lost for it
    assert c.get("huge") is None and c.get("big") is not None
    c.put("big", bytes(5))  # the same key again replaces it
    assert c.get("big") == bytes(5) and c.nbytes == sum(len(c.get(k)) for k in (3, 4, "big"))


def rss_mb(pid: int) -> float:
    """Resident memory of a process without its shared memory (Zenoh maps 16 MB segments of
    /dev/shm when a peer on the same host sends through them: not the process's own)."""
    kb = {k: int(v.split()[0]) for k, v in (ln.split(":", 1) for ln in Path(f"/proc/{pid}/status").read_text().splitlines())
          if k in ("VmRSS", "RssShmem")}
    return (kb["VmRSS"] - kb.get("RssShmem", 0)) / 1024


def test_big_pings_do_not_pile_up_in_the_service(echo_process):
    """Two rounds of eight 16 MB Pings, each answered by a 16 MB Pong. The first round settles
    the process (its allocator keeps freed memory); the second adds next to nothing, as the
    cache holds at most 32 MB of replies. It kept 64 replies of any size before: 128 MB more
    for the second round."""
    bus, p = echo_process

    def round_of_pings(tag: str) -> float:
        for i in range(8):
            pong = bus.call("echo", s.Ping(id="", text=tag * 16_000_000), timeout=60)
            assert len(pong.text) == 16_000_000
        return rss_mb(p.pid)

    first = round_of_pings("a")
    second = round_of_pings("b")
    assert second - first < 48, f"the echo service grew {second - first:.0f} MB in the second round (to {second:.0f} MB)"
