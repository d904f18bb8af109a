"""`sgtm replay regress FILE`: re-run a recording's perception requests through today's
perception services and report every reply that differs from the recorded one.

The services (detection, tracing, cagepinch) run as their own processes on a bus of their own,
unless `--bus` names one where they already run. Replies are compared field by field, apart
from the send stamp, float arrays (heatmaps) within 1e-5; on an unchanged tree there are no
differences (the services are deterministic).
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field

import msgspec
import numpy as np

from replay.reader import Recording, warn_if_cut
from schemas import Array, codec, keys, to_plain
from schemas import messages as m
from schemas.messages import AnyMessage

PERCEPTION = ("detection", "tracing", "cagepinch")


@dataclass
class Case:
    cell: str
    service: str
    request: object
    recorded: object | None = None


@dataclass
class Regression:
    cases: int = 0
    differences: list[dict] = field(default_factory=list)
    missing_replies: int = 0
    per_service: dict[str, int] = field(default_factory=dict)


def cases(path: str, services=PERCEPTION) -> list[Case]:
    """Every perception request of the recording, with the reply recorded for it. A request
    that refers to a frame gets the frame inline, from sensing's recorded reply (the services
    regress starts saw none of them on their bus)."""
    rec = Recording(path)
    warn_if_cut(rec)
    out: list[Case] = []
    by_id: dict[tuple[str, str, str], Case] = {}
    frames: dict[tuple[str, int, str], m.CameraFrame] = {}
    for r in rec:
        p = keys.parse(r.key)
        if p is not None and p[1:] == ("sensing", "rep") and codec.peek(r.data).type == "CameraFrame/1":
            try:
                f = codec.decode(r.data, m.CameraFrame)
            except codec.SchemaError:
                continue
            frames[(p[0], f.seq, f.digest)] = f
            continue
        if p is None or p[1] not in services or p[2] not in ("req", "rep"):
            continue
        try:
            msg = codec.decode(r.data, AnyMessage)
        except codec.SchemaError:  # a malformed payload the recorder kept: nothing to replay
            continue
        if isinstance(getattr(msg, "frame", None), m.FrameRef):
            inline = frames.get((p[0], msg.frame.seq, msg.frame.digest))
            msg = msgspec.structs.replace(msg, frame=inline) if inline is not None else msg
        k = (p[0], p[1], getattr(msg, "id", ""))
        if p[2] == "req":
            if type(msg).__name__ == "Ping":
                continue
            by_id[k] = Case(p[0], p[1], msg)
            out.append(by_id[k])
        elif k in by_id and by_id[k].recorded is None:
            by_id[k].recorded = msg
    return out


ARRAY_ATOL = 1e-5  # float arrays (heatmaps) may differ in the last bits between CPUs' SIMD paths


def _same(x, y) -> bool:
    if isinstance(x, Array) and isinstance(y, Array):
        a, b = x.numpy(), y.numpy()
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        return bool(np.allclose(a, b, rtol=0, atol=ARRAY_ATOL)) if a.dtype.kind == "f" else bool(np.array_equal(a, b))
    return to_plain(x, arrays="full") == to_plain(y, arrays="full")


def diff(a, b) -> list[str]:
    """The top-level fields in which two replies differ (stamps aside; float arrays within
    ARRAY_ATOL, everything else exactly)."""
    if type(a) is not type(b):
        return [f"type {type(a).__name__} -> {type(b).__name__}"]
    return [f for f in a.__struct_fields__ if f != "stamp_ns" and not _same(getattr(a, f), getattr(b, f))]


def regress(path: str, bus_endpoint: str | None = None, cell: str | None = None, progress: bool = True) -> Regression:
    """Re-run `path`'s perception requests: on services of `cell` at `bus_endpoint`, else on
    services started for it on a private bus."""
    from tqdm import tqdm

    from sgtm.eval_perception import start_services, stop_services
    from services.bus import Bus, BusError
    from services.bus.ports import free_endpoint

    todo = cases(path)
    res = Regression()
    procs: list[subprocess.Popen] = []
    if bus_endpoint is None:
        bus_endpoint = free_endpoint()
        cell = "regress"
        procs = start_services(bus_endpoint, cell, {})
    try:
        with Bus(bus_endpoint, cell=cell, name="regress", connect_timeout=30) as bus:  # cell None: $SGTM_CELL
            bus.wait_for(sorted({c.service for c in todo}), timeout=120)
            for c in tqdm(todo, desc="regress", unit="request", file=sys.stderr, disable=not progress):
                res.cases += 1
                res.per_service[c.service] = res.per_service.get(c.service, 0) + 1
                if c.recorded is None:
                    res.missing_replies += 1
                try:  # a fresh stamp: a service must compute the reply, not repeat one it sent
                    req = msgspec.structs.replace(c.request, stamp_ns=0)
                    now = bus.call(c.service, req, timeout=120, reply_type=keys.type_of(bus.key(c.service, "rep")))
                except BusError as e:
                    now = e
                if isinstance(now, Exception):
                    res.differences.append({"cell": c.cell, "service": c.service, "id": c.request.id, "fields": ["error"],
                                            "now": str(now)})
                elif c.recorded is not None and (fields := diff(c.recorded, now)):
                    res.differences.append({"cell": c.cell, "service": c.service, "id": c.request.id, "fields": fields})
    finally:
        stop_services(procs)
    return res


def main(args) -> int:
    from sgtm.stack import interrupt_on_sigterm

    interrupt_on_sigterm()  # a `kill` stops the services regress starts too, as Ctrl-C does
    try:
        res = regress(args.file, args.bus, args.cell)
    except KeyboardInterrupt:
        print("sgtm replay regress: interrupted; the services it started are stopped", file=sys.stderr)
        return 130
    d = {"requests": res.cases, "per_service": res.per_service, "differences": len(res.differences),
         "missing_replies": res.missing_replies, "diffs": res.differences}
    if args.json:
        print(json.dumps(d))
    else:
        per = ", ".join(f"{k} {v}" for k, v in sorted(res.per_service.items()))
        print(f"{res.cases} perception requests re-run ({per}): {len(res.differences)} replies differ"
              + (f"; {res.missing_replies} had no recorded reply" if res.missing_replies else ""))
        for x in res.differences[:50]:
            print(f"  {x['cell']}/{x['service']} {x['id']}: {', '.join(x['fields'])}" + (f" ({x['now']})" if "now" in x else ""))
    return 1 if res.differences or res.cases == 0 else 0
