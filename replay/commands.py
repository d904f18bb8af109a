"""`sgtm replay info | cat | play | regress | view | export`: look into a recording, play it back on the
bus, re-run its perception, show it in rerun or export it for Foxglove."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import OrderedDict
from typing import Any

import zenoh

from replay.reader import Recording, RecordingError, warn_if_cut
from schemas import codec, keys
from schemas.messages import AnyMessage


def _match(patterns: str | list[str] | None, key: str) -> bool:
    """No pattern matches every key; else the key must match one of the key expressions."""
    if not patterns:
        return True
    if isinstance(patterns, str):
        patterns = [patterns]
    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(p).intersects(k) for p in patterns)


def _iso(ns: int) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ns / 1e9)) + f".{(ns // 1_000_000) % 1000:03d}Z"


def info(path: str) -> dict[str, Any]:
    rec = Recording(path)
    per_key: OrderedDict[str, dict[str, Any]] = OrderedDict()
    first = last = None
    total = 0
    for r in rec:
        k = per_key.setdefault(r.key, {"key": r.key, "schema": r.schema, "count": 0, "bytes": 0,
                                       "first_ns": r.log_time_ns, "last_ns": r.log_time_ns})
        k["count"] += 1
        k["bytes"] += len(r.data)
        k["last_ns"] = r.log_time_ns
        first = r.log_time_ns if first is None else min(first, r.log_time_ns)
        last = r.log_time_ns if last is None else max(last, r.log_time_ns)
        total += 1
    warn_if_cut(rec)
    return {
        "file": path,
        "complete": rec.complete,
        "messages": total,
        "start_ns": first or 0,
        "end_ns": last or 0,
        "duration_s": ((last - first) / 1e9) if total else 0.0,
        "metadata": rec.read_metadata(),
        "keys": list(per_key.values()),
    }


def print_info(d: dict[str, Any]) -> None:
    print(f"file:      {d['file']}{'' if d['complete'] else '  (cut short: not finished)'}")
    print(f"messages:  {d['messages']}")
    if d["messages"]:
        print(f"span:      {_iso(d['start_ns'])} .. {_iso(d['end_ns'])}  ({d['duration_s']:.3f} s)")
    for name, meta in d["metadata"].items():
        plain = {k: v for k, v in meta.items() if not k.startswith("provenance/")}
        print(f"metadata:  {name}: " + ", ".join(f"{k}={v}" for k, v in sorted(plain.items())))
        for k, v in sorted(meta.items()):
            if k.startswith("provenance/"):  # what each process ran: version, commit, weights' sha256
                try:
                    v = ", ".join(f"{a}={b[:12] if a.startswith(('sha256', 'commit')) else b}"
                                  for a, b in sorted(json.loads(v).items()))
                except (ValueError, AttributeError):
                    pass
                print(f"           {k.split('/', 1)[1]:<12} {v}")
    if not d["keys"]:
        return
    w = max(len(k["key"]) for k in d["keys"])
    ws = max(len(k["schema"] or "-") for k in d["keys"])
    print(f"\n{'key':<{w}}  {'type':<{ws}}  {'count':>7}  {'MB':>9}  {'rate Hz':>8}")
    for k in d["keys"]:
        span = (k["last_ns"] - k["first_ns"]) / 1e9
        rate = f"{(k['count'] - 1) / span:8.2f}" if span > 0 else f"{'-':>8}"
        print(f"{k['key']:<{w}}  {k['schema'] or '-':<{ws}}  {k['count']:>7}  {k['bytes'] / 1e6:9.3f}  {rate}")


def cat(path: str, key: str | list[str] | None = None, limit: int | None = None, arrays: str = "summary", out=sys.stdout) -> int:
    """Print each message decoded, one JSON object a line. Returns the number printed."""
    rec = Recording(path)
    n = 0
    for r in rec:
        if not _match(key, r.key):
            continue
        line: dict[str, Any] = {"log_time_ns": r.log_time_ns, "publish_time_ns": r.publish_time_ns, "key": r.key}
        try:
            msg = codec.decode(r.data, keys.type_of(r.key) or AnyMessage)
            line["message"] = codec.to_plain(msg, arrays=arrays)
        except codec.SchemaError as e:
            line |= {"error": str(e), "bytes": len(r.data)}
        out.write(json.dumps(line) + "\n")
        n += 1
        if limit is not None and n >= limit:
            break
    warn_if_cut(rec)
    return n


# what commands the robot, directly or through the orchestrator's rollout: a recording played
# to a live cell would move (or release) its arms again
COMMANDS = ("motion/req", "motion/stop", "orchestrator/req")


def commands_robot(key: str) -> bool:
    p = keys.parse(key)
    return p is not None and f"{p[1]}/{p[2]}" in COMMANDS


def play(path: str, bus_arg: str | None, rate: float | None, key: str | list[str] | None = None, to_cell: str | None = None,
         quiet: bool = False, force: bool = False, tls: str | None = None) -> int:
    """Republish every message in log-time order with its relative timing (`rate` x), or as fast
    as possible when `rate` is None; never the robot's commands (COMMANDS) unless `force`.
    Returns the number published."""
    from services.bus import Bus

    rec = Recording(path)
    bus = Bus(bus_arg, name="replay", tls=tls)
    n = held = 0
    t0_log = t0_wall = None
    try:
        for r in rec:
            if not _match(key, r.key):
                continue
            if not force and commands_robot(r.key):
                held += 1
                continue
            if rate is not None:
                if t0_log is None:
                    t0_log, t0_wall = r.log_time_ns, time.monotonic()
                due = t0_wall + (r.log_time_ns - t0_log) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            bus.put(keys.with_cell(r.key, to_cell) if to_cell else r.key, r.data)
            n += 1
        time.sleep(0.2)  # let the router deliver the tail before the session closes
    finally:
        bus.close()
    warn_if_cut(rec)
    if not quiet:
        print(f"played {n} messages from {path}", file=sys.stderr)
        if held:
            print(f"held back {held} robot commands ({', '.join(COMMANDS)}; --force plays them)", file=sys.stderr)
    return n


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="inspect, play back, regression-test, view and export recordings")
    rs = p.add_subparsers(dest="replay_cmd", required=True)

    pi = rs.add_parser("info", help="keys, types, counts and time span of a recording")
    pi.add_argument("file")
    pi.add_argument("--json", action="store_true", help="one JSON object")

    pc = rs.add_parser("cat", help="decoded messages, one JSON object a line")
    pc.add_argument("file")
    pc.add_argument("--key", action="append", default=None, help="only keys matching this key expression (e.g. 'sgtm/*/motion/**'); repeatable")
    pc.add_argument("--limit", type=int, default=None)
    pc.add_argument("--arrays", choices=["summary", "full"], default="summary", help="print arrays as a summary or in full")

    pp = rs.add_parser("play", help="republish a recording on the bus with its timing")
    pp.add_argument("file")
    pp.add_argument("--bus", default=None, help="Zenoh endpoint(s) (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    g = pp.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    g.add_argument("--as-fast-as-possible", action="store_true", help="ignore the recorded timing")
    pp.add_argument("--key", action="append", default=None, help="only keys matching this key expression; repeatable")
    pp.add_argument("--to-cell", default=None, help="publish into another cell's keys")
    pp.add_argument("--force", action="store_true",
                    help=f"play the robot's commands too ({', '.join(COMMANDS)}): a live cell would move; "
                         "on a TLS cell the router refuses them to the replay identity anyway")
    pp.add_argument("--tls", default=None, metavar="DIR",
                    help="join a TLS bus as the replay identity (DIR/replay.pem from `sgtm certs`; default: $SGTM_TLS)")

    pg = rs.add_parser("regress", help="re-run the recorded perception requests through today's services; report differing replies")
    pg.add_argument("file")
    pg.add_argument("--bus", default=None, help="use perception services already running on this bus (default: start them on a private one)")
    pg.add_argument("--cell", default=None, help="with --bus: the services' cell (default: $SGTM_CELL or 'default')")
    pg.add_argument("--json", action="store_true")

    pv = rs.add_parser("view", help="export a recorded rollout to rerun (.rrd) with a blueprint")
    pv.add_argument("file")
    pv.add_argument("--out", required=True, help="the .rrd file to write")
    pv.add_argument("--cell", default=None, help="the cell to show when the recording holds several")

    pe = rs.add_parser("export", help="export a recorded rollout for another tool: Foxglove (MCAP with Foxglove's schemas)")
    pe.add_argument("file")
    pe.add_argument("--foxglove", required=True, metavar="OUT.mcap",
                    help="write images, depth, calibration, annotations and logs in Foxglove's schemas (protobuf)")
    pe.add_argument("--cell", default=None, help="the cell to export when the recording holds several")
    pe.add_argument("--force", action="store_true", help="overwrite the output if it exists")


def run(args: argparse.Namespace) -> int:
    try:
        if args.replay_cmd == "info":
            d = info(args.file)
            print(json.dumps(d, indent=2)) if args.json else print_info(d)
            return 0
        if args.replay_cmd == "cat":
            cat(args.file, key=args.key, limit=args.limit, arrays=args.arrays)
            return 0
        if args.replay_cmd == "play":
            if args.rate is not None and args.rate <= 0:
                raise SystemExit("--rate must be positive")
            play(args.file, args.bus, None if args.as_fast_as_possible else args.rate, key=args.key, to_cell=args.to_cell,
                 force=args.force, tls=args.tls)
            return 0
        if args.replay_cmd == "regress":
            from replay import regress

            return regress.main(args)
        if args.replay_cmd == "view":
            from replay import rerun_view

            return rerun_view.main(args)
        if args.replay_cmd == "export":
            from replay import foxglove

            return foxglove.main(args)
    except RecordingError as e:
        print(f"sgtm replay: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    raise AssertionError(args.replay_cmd)
