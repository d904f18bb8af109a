"""`python -m orchestrator`: the policy as a service of its cell.

A RunRollout request on `orchestrator/req` runs one rollout (reset, then the policy's steps
over sensing, detection, tracing, cage-pinch and motion) and is answered with a RolloutReport
on `orchestrator/rep`. Every step's decision goes out on `orchestrator/decision` and the
rollout's progress on `orchestrator/status`. `sgtm run` and `sgtm bench` are its clients.

A cell runs one rollout at a time. While one runs, another client's RunRollout is answered at
once with an ErrorReply of kind "busy" naming the running rollout; it is never queued.
"""

from __future__ import annotations

import os
import threading

from schemas import codec
from schemas import messages as m
from services.bus import provenance, run_service

RUN_ROLLOUT = m.RunRollout.__struct_config__.tag
PING = m.Ping.__struct_config__.tag


def add_args(p) -> None:
    p.add_argument("--retries", type=int, default=2, help="tries after the first of a call that gets no answer (default 2)")
    p.add_argument("--revive-s", type=float, default=20.0,
                   help="seconds to wait for a service that is gone to come back before a retry (default 20)")
    p.add_argument("--inline-frames", action="store_true", default=os.environ.get("SGTM_INLINE_FRAMES") == "1",
                   help="perception requests carry the camera frame instead of referring to sensing's reply "
                        "(each step then sends and records the frame up to five times; bench/recording_size.py; "
                        "default: $SGTM_INLINE_FRAMES=1)")


def busy_reason(cell: str, running: m.RunRollout) -> str:
    return (f"cell {cell!r} is busy with rollout {running.id} (tier {running.tier}, seed {running.seed}, "
            f"policy {running.policy}); try again when it ends, or use another cell (--cell)")


class RolloutServer:
    """The orchestrator's handler, with the admission that keeps a cell to one rollout.

    `admit` runs on the service's dispatcher thread as each request arrives; the rollout runs
    on the worker. The first RunRollout admitted holds the cell until its handler returns; a
    retry of it (the same id) is queued and answered from the retry cache; any other is busy.
    Pings are answered at once too, "idle" or "busy <id>", since the worker may be in a
    15-minute rollout.
    """

    def __init__(self, bus, retries: int, revive_s: float, inline_frames: bool = False):
        self.bus, self.retries, self.revive_s, self.inline_frames = bus, retries, revive_s, inline_frames
        self.lock = threading.Lock()
        self.running: m.RunRollout | None = None
        self.info = provenance.process_info()

    def admit(self, header: codec.Header, payload: bytes) -> m.Message | None:
        if header.type == PING:
            try:
                codec.decode(payload, m.Ping)
            except codec.SchemaError:
                return None  # the worker answers it as malformed
            with self.lock:
                text = "idle" if self.running is None else f"busy {self.running.id}"
            return m.Pong(id=header.id, service="orchestrator", text=text, info=self.info)
        if header.type != RUN_ROLLOUT:
            return None
        try:
            req = codec.decode(payload, m.RunRollout)
        except codec.SchemaError:
            return None  # the worker answers it as malformed
        with self.lock:
            if self.running is None:
                self.running = req
                return None
            if self.running.id == req.id:
                return None
            running = self.running
        return m.ErrorReply(id=req.id, service="orchestrator", reason=busy_reason(self.bus.cell, running), kind="busy")

    def __call__(self, req: m.RunRollout) -> m.Message:
        from orchestrator.rollout import run_rollout

        with self.lock:
            if self.running is not None and self.running.id != req.id:  # an old retry that left the cache
                return m.ErrorReply(id=req.id, service="orchestrator", reason=busy_reason(self.bus.cell, self.running),
                                    kind="busy")
        try:
            return run_rollout(self.bus, req, retries=self.retries, revive_s=self.revive_s, inline_frames=self.inline_frames)
        finally:
            with self.lock:
                if self.running is not None and self.running.id == req.id:
                    self.running = None


def make_handler(args, bus) -> RolloutServer:
    return RolloutServer(bus, args.retries, args.revive_s, args.inline_frames)


def main(argv: list[str] | None = None) -> int:
    return run_service("orchestrator", make_handler, argv=argv, description=__doc__, add_args=add_args,
                       prog="python -m orchestrator")
