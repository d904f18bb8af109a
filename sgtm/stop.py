"""`sgtm stop [--release] [--reason TEXT]`: the emergency stop. Publishes an `EmergencyStop` on
the cell's `motion/stop`, which every motion backend obeys (the running motion halts where the
arms are; every command after it is refused until `sgtm stop --release`), and waits for the
motion service's `MotionHalted` to report how long the halt took."""

from __future__ import annotations

import sys
import threading
import time


def add_parser(sub) -> None:
    p = sub.add_parser("stop", help="emergency stop: halt every motion of the cell now (--release: move again)")
    p.add_argument("--release", action="store_true", help="release the emergency stop")
    p.add_argument("--reason", default="", help="why (logged by the motion service, kept in the recording)")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to wait for the motion service's answer")
    p.add_argument("--bus", default=None, help="Zenoh endpoint (default: $SGTM_BUS or tcp/127.0.0.1:7447)")
    p.add_argument("--cell", default=None, help="robot cell (default: $SGTM_CELL or 'default')")
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="join a TLS bus as the client identity (DIR/client.pem from `sgtm certs`; default: $SGTM_TLS)")


def stop(bus, release: bool = False, reason: str = "", wait_s: float = 2.0):
    """Publish the stop (or release) on `bus`; the motion service's MotionHalted, or None when
    none came within `wait_s`."""
    from schemas import messages as m
    from schemas.codec import now_ns

    got: list = []
    done = threading.Event()
    sent: list[int] = []

    def on_halted(h: m.MotionHalted) -> None:
        if sent and h.stop_stamp_ns == sent[0]:
            got.append(h)
            done.set()

    sub = bus.subscribe_typed("motion", "stopped", on_halted)
    try:
        time.sleep(0.05)  # the answer's subscription reaches the router before the stop goes out
        msg = m.EmergencyStop(stamp_ns=now_ns(), reason=reason, release=release, sender=bus.name)
        sent.append(msg.stamp_ns)
        bus.publish("motion", "stop", msg)
        done.wait(wait_s)
    finally:
        sub.undeclare()
    return got[0] if got else None


def run(args) -> int:
    from services.bus import Bus, BusError, bus_endpoints, default_cell

    try:
        with Bus(",".join(bus_endpoints(args.bus)), cell=default_cell(args.cell), name="stop", tls=args.tls) as bus:
            h = stop(bus, args.release, args.reason, args.wait)
    except BusError as e:
        print(f"sgtm stop: {e}", file=sys.stderr)
        return 1
    if h is None:
        print(f"sgtm stop: no motion service answered within {args.wait:g} s (is one running in this cell?)",
              file=sys.stderr)
        return 1
    what = "released" if args.release else ("halted a running motion" if h.during_motion else "halted (no motion was running)")
    print(f"sgtm stop: {h.backend} {what} in {(h.halted_ns - h.stop_stamp_ns) / 1e6:.1f} ms")
    return 0
