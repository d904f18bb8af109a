"""`python -m services.recorder --out FILE` / `sgtm record --out FILE`: record the bus to MCAP.

Log time is the receive time, publish time the sender's `stamp_ns` (else Zenoh's timestamp).
The file is finished cleanly on SIGINT/SIGTERM; chunks reach the disk at least every second,
so a SIGKILL loses at most the last second, and `sgtm replay` still reads the file. Every
payload is kept raw on its key, one that does not decode too (`sgtm replay cat` shows its
error and size).
"""

from __future__ import annotations

import argparse
import logging
import time

import zenoh

from schemas import codec, keys
from schemas import messages as m
from services.bus import Bus, BusError, add_bus_args, default_cell, setup_logging, stop_on_signals
from services.recorder.mcap_sink import McapSink, free_path

log = logging.getLogger("sgtm.recorder")


def parse_meta(items: list[str]) -> dict[str, str]:
    meta = {}
    for item in items:
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise SystemExit(f"--meta wants KEY=VALUE, got {item!r}")
        meta[k] = v
    return meta


def rollout_metadata(sink: McapSink, key: str, payload: bytes) -> None:
    """Provenance in the file's metadata, one record per rollout: `sgtm.rollout/<id>` when its
    RunRollout passes (tier, seed, policy, its settings) and `sgtm.rollout/<id>/report` with the
    report (its outcome and what every process ran: version, commit, the weights' sha256)."""
    p = keys.parse(key)
    if p is None or p[1] != "orchestrator" or p[2] not in ("req", "rep"):
        return
    try:
        msg = codec.decode(payload, m.AnyMessage)
    except codec.SchemaError:
        return
    if isinstance(msg, m.RunRollout):
        sink.add_metadata(f"sgtm.rollout/{msg.id}", {"cell": p[0], "tier": str(msg.tier), "seed": str(msg.seed),
                                                      "policy": msg.policy, "settings": msg.settings,
                                                      "time_limit_s": str(msg.time_limit_s), "max_steps": str(msg.max_steps)})
    elif isinstance(msg, m.RolloutReport):
        sink.add_metadata(f"sgtm.rollout/{msg.id}/report", {
            "tier": str(msg.tier), "seed": str(msg.seed), "policy": msg.policy, "settings": msg.settings,
            "state": msg.state, "untangled": str(msg.untangled), "done": str(msg.done), "actions": str(msg.actions),
            "robot_time_s": str(msg.robot_time_s), "failure_mode": msg.failure_mode or "",
            **{f"provenance/{s}": info for s, info in sorted(msg.provenance.items())}})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgtm record", description="Record bus messages to an MCAP file.")
    add_bus_args(p)
    p.add_argument("--out", required=True, help="MCAP file to write")
    p.add_argument("--keys", nargs="+", default=[keys.ALL], help=f"key expressions to record (default {keys.ALL})")
    p.add_argument("--seed", default="", help="run seed, stored in the file's metadata")
    p.add_argument("--config", default="", help="run configuration (e.g. a JSON string or file name), stored in the metadata")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists (default: write beside it)")
    p.add_argument("--drain-idle", type=float, default=0.5, help="on stop, keep recording until the bus has been quiet this long (s)")
    p.add_argument("--drain-max", type=float, default=10.0, help="... but no longer than this (s)")
    p.add_argument("--meta", nargs="*", default=[], metavar="KEY=VALUE", help="more metadata")
    args = p.parse_args(argv)
    setup_logging("recorder")
    stop = stop_on_signals()
    cell = default_cell(args.cell)
    try:
        bus = Bus(args.bus, cell=cell, name="recorder", tls=args.tls)
    except BusError as e:
        log.error("%s", e)
        return 2
    meta = {"cell": cell, "keys": " ".join(args.keys), "bus": ",".join(bus.endpoints)} \
        | {k: v for k, v in (("seed", args.seed), ("config", args.config)) if v} | parse_meta(args.meta)
    out = args.out if args.overwrite else free_path(args.out)
    if out != args.out:
        log.warning("%s exists; recording to %s instead", args.out, out)
    sink = McapSink(out, metadata=meta)

    last_sample = [time.monotonic()]

    def on_sample(sample: zenoh.Sample) -> None:
        # every payload is written as it came, on its key, decodable or not (peek never
        # raises): a recording holds what was sent, the malformed payload that hurt included
        log_time = time.time_ns()
        last_sample[0] = time.monotonic()
        payload = sample.payload.to_bytes()
        stamp = codec.peek(payload).stamp_ns
        if not stamp and sample.timestamp is not None:
            stamp = sample.timestamp.get_time_as_ntp64().as_nanos()
        key = str(sample.key_expr)
        sink.write(key, payload, log_time, stamp or log_time)
        try:
            rollout_metadata(sink, key, payload)
        except Exception:
            log.exception("no rollout metadata from a payload of %d bytes on %s", len(payload), key)

    for k in args.keys:
        bus.subscribe_samples(k, on_sample)
    bus.announce("recorder")
    log.info("recording %s to %s", " ".join(args.keys), out)
    try:
        while not stop.wait(0.25):
            sink.maybe_flush()
        # drain: what is still in flight (a backlog in the router) is written before we go
        deadline = time.monotonic() + args.drain_max
        while time.monotonic() - last_sample[0] < args.drain_idle and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        bus.close()  # no more samples after this
        sink.close()
    log.info("recorded %d messages on %d keys to %s", sink.count, sink.channel_count, out)
    return 0

