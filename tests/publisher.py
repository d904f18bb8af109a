"""Test publisher: a mix of small messages and 640x480 RGB-D frames, logged as it sends.

usage: python -m tests.publisher LOG.jsonl --frames N --small M [--fps F] [--cell C] [--seconds S]
Each line of LOG is {"key", "sha", "stamp_ns"} for one payload, in send order.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time

import msgspec
import numpy as np

import schemas as s
from services.bus import Bus


def make_frame(seq: int, rng: np.random.Generator) -> s.CameraFrame:
    rgb = np.full((480, 640, 3), 40, np.uint8)
    rgb[rng.integers(0, 480, 2000), rng.integers(0, 640, 2000)] = 255  # some content per frame
    depth = np.full((480, 640), 0.8, np.float32) + rng.random((480, 640), dtype=np.float32) * 1e-3
    return s.CameraFrame(seq=seq, rgb=s.Array.of(rgb), depth=s.Array.of(depth),
                         intrinsics=s.Intrinsics(640, 480, 600.0, 600.0, 320.0, 240.0),
                         camera_pose=np.eye(4).tolist(), source="test")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("log")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--small", type=int, default=10)
    p.add_argument("--fps", type=float, default=0.0, help="pace frames (0: as fast as possible)")
    p.add_argument("--seconds", type=float, default=0.0, help="keep sending frames this long instead of --frames")
    p.add_argument("--cell", default="rec")
    a = p.parse_args()
    rng = np.random.default_rng(1)
    bus = Bus(None, cell=a.cell, name="publisher")
    time.sleep(0.3)
    with open(a.log, "w") as log:
        def send(service: str, topic: str, msg: s.Message) -> None:
            msg = msgspec.structs.replace(msg, stamp_ns=time.time_ns())
            data = s.encode(msg)
            bus.put(bus.key(service, topic), data)
            log.write(json.dumps({"key": bus.key(service, topic), "sha": hashlib.sha256(data).hexdigest(),
                                  "stamp_ns": msg.stamp_ns}) + "\n")
            log.flush()

        start = time.monotonic()
        i = 0
        while (time.monotonic() - start < a.seconds) if a.seconds else (i < max(a.frames, a.small)):
            if i < a.small or a.seconds:
                send("orchestrator", "decision", s.PolicyDecision(step=i, branch="test", primitive=""))
            if i < a.frames or a.seconds:
                send("sensing", "frame", make_frame(i, rng))
            i += 1
            if a.fps:
                time.sleep(max(0.0, start + i / a.fps - time.monotonic()))
    time.sleep(0.3)
    bus.close()


if __name__ == "__main__":
    main()
