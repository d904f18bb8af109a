"""Fuzz bench: malformed payloads to every service of a cell, each service a real process on a
router on loopback, then a valid request to each.

    python bench/fuzz.py [--count 10000] [--services sensing,detection,...] [--seed 0]

The payloads are tests/malformed.py's (what the property tests draw): a valid request broken
one way (unknown, missing or mistyped field, wrong tag, nesting up to 30,000 deep, an Array
declaring a huge shape, a length declared past the end, a cut, trailing bytes) or no message
at all; never a valid request, so nothing moves and no rollout runs. They go out in windows of
50, each closed by a sentinel the service answers after it. Prints per service: crashes
(target 0), replies (an ErrorReply of kind "malformed" to every payload whose id can be read),
drops (no reply to one whose id cannot be read), wrong (a reply missing, extra or not
"malformed"), resident memory before and after, less shared memory (target: under 20 MB
growth; "before" after a 1 MB Ping, see `fuzz`), and whether it still answers a valid request
(a Ping; sensing a FrameRequest too).
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from schemas import codec  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.bus import Bus, BusError  # noqa: E402
from tests import malformed  # noqa: E402
from tests.conftest import PY, free_port, spawn, stop, wait_router, wait_services  # noqa: E402

CELL = "fuzz-bench"
SERVICES = ["sensing", "detection", "tracing", "cagepinch", "motion", "orchestrator"]
WINDOW = 50  # payloads in flight at most: the bench measures the service, not the router's queues


def rss_mb(pid: int) -> float:
    """Resident memory of a process without its shared memory (Zenoh maps 16 MB segments of
    /dev/shm when a peer on the same host sends through them: not the process's own)."""
    kb = {k: int(v.split()[0]) for k, v in (ln.split(":", 1) for ln in Path(f"/proc/{pid}/status").read_text().splitlines())
          if k in ("VmRSS", "RssShmem")}
    return (kb["VmRSS"] - kb.get("RssShmem", 0)) / 1024


class Replies:
    """Every reply on one service's `rep` key, by id."""

    def __init__(self, bus: Bus, service: str):
        self.ids: list[str] = []
        self.kinds: dict[str, str] = {}
        self.cv = threading.Condition()
        bus.subscribe(bus.key(service, "rep"), self._on)

    def _on(self, _key: str, payload: bytes) -> None:
        rid = codec.peek(payload).id
        try:
            msg = codec.decode(payload, m.AnyMessage)
            kind = getattr(msg, "kind", type(msg).__name__)
        except codec.SchemaError:
            kind = "undecodable"
        with self.cv:
            self.ids.append(rid)
            self.kinds[rid] = kind
            self.cv.notify_all()

    def wait(self, rid: str, timeout: float) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: rid in self.kinds, timeout)


def fuzz(bus: Bus, proc, service: str, count: int, seed: int) -> dict:
    r = random.Random(f"{seed}:{service}")
    replies = Replies(bus, service)
    key = bus.key(service, "req")
    expected: set[str] = set()
    sentinels: set[str] = set()
    row = {"service": service, "payloads": 0, "crashes": 0, "drops": 0}
    # a process's first message over 64 KB grows it by some 12 MB once (Zenoh's buffers): a
    # 1 MB Ping first, so the growth measured is the fuzzing's
    bus.call(service, m.Ping(id="", text="x" * 1_000_000), timeout=60)
    row["rss_before"] = rss_mb(proc.pid)
    t0 = time.monotonic()
    for start in range(0, count, WINDOW):
        for n in range(start, min(count, start + WINDOW)):
            p = malformed.make(r, service, f"fuzz:{service}:{n}")
            bus.put(key, p.data)
            row["payloads"] += 1
            if p.rid:
                expected.add(p.rid)
            else:
                row["drops"] += 1
        sentinel = f"sentinel:{service}:{start}"
        sentinels.add(sentinel)
        bus.put(key, malformed.make(r, service, sentinel, "unknown-field").data)
        if not replies.wait(sentinel, 120) or proc.poll() is not None:
            row["crashes"] = 1 if proc.poll() is not None else 0
            break
    row["seconds"] = time.monotonic() - t0
    time.sleep(0.5)  # anything still in flight for the last window
    with replies.cv:  # our own Pings' Pongs aside
        got = [i for i in replies.ids if i not in sentinels and not i.startswith(bus.client)]
        kinds = dict(replies.kinds)
    row["replies"] = sum(1 for i in got if i in expected and kinds[i] == "malformed")
    # missing, unexpected (a reply to a payload without a readable id comes with "") or not malformed
    row["wrong"] = len(expected - set(got)) + sum(1 for i in got if i not in expected or kinds[i] != "malformed") \
        + (len(got) - len(set(got)))
    row["crashes"] = row["crashes"] or int(proc.poll() is not None)
    row["rss_after"] = rss_mb(proc.pid) if proc.poll() is None else float("nan")
    row["valid"] = valid_request(bus, service)
    return row


def valid_request(bus: Bus, service: str) -> str:
    try:
        if not isinstance(bus.call(service, m.Ping(id=""), timeout=60), m.Pong):
            return "no Pong"
        if service == "sensing":
            f = bus.call(service, m.FrameRequest(id="", min_state_seq=0), timeout=120)
            return f"Pong, frame {f.rgb.shape[1]}x{f.rgb.shape[0]}"
        return "Pong"
    except BusError as e:
        return f"FAILED: {str(e)[:60]}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=10_000, help="malformed payloads per service")
    ap.add_argument("--services", default=",".join(SERVICES))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    services = [s for s in args.services.split(",") if s]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    logs = Path(tempfile.mkdtemp(prefix="sgtm-fuzz-"))
    env = {"SGTM_CELL": CELL, "SGTM_TORCH_THREADS": "1"}
    files = {s: open(logs / f"{s}.log", "wb") for s in ["router", *services]}
    procs = {"router": spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint], endpoint, env, stdout=files["router"])}
    rows = []
    try:
        wait_router(endpoint)
        for s in services:
            args_ = [PY, "-m", "orchestrator"] if s == "orchestrator" else [PY, "-m", f"services.{s}"]
            procs[s] = spawn(args_, endpoint, env, stdout=files[s])
        bus = Bus(endpoint, cell=CELL, name="fuzz")
        wait_services(bus, services, [procs[s] for s in services], timeout=300)
        for s in services:
            rows.append(fuzz(bus, procs[s], s, args.count, args.seed))
            print(f"{s}: {rows[-1]['payloads']} payloads in {rows[-1]['seconds']:.1f} s", file=sys.stderr)
        bus.close()
    finally:
        for p in reversed(list(procs.values())):
            stop(p)
        for f in files.values():
            f.close()
    print(f"\n{args.count} malformed payloads per service (seed {args.seed}); service logs in {logs}\n")
    print(f"{'service':<13}{'payloads':>9}{'crashes':>8}{'replies':>8}{'drops':>7}{'wrong':>6}"
          f"{'RSS before':>12}{'after':>8}{'growth':>8}  valid request")
    for r in rows:
        print(f"{r['service']:<13}{r['payloads']:>9}{r['crashes']:>8}{r['replies']:>8}{r['drops']:>7}{r['wrong']:>6}"
              f"{r['rss_before']:>9.0f} MB{r['rss_after']:>5.0f} MB{r['rss_after'] - r['rss_before']:>+6.1f} MB  {r['valid']}")
    ok = all(r["crashes"] == 0 and r["wrong"] == 0 and r["rss_after"] - r["rss_before"] < 20
             and not r["valid"].startswith("FAILED") for r in rows)
    print("\nall within targets" if ok else "\nTARGET MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
