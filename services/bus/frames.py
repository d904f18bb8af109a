"""The camera frames a perception service has seen on the bus, so that a request may refer to
a frame (schemas.messages.FrameRef) instead of carrying it: each frame then travels, and is
recorded, once, however many requests use it.

The cache subscribes to sensing's replies in the service's cell and keeps the newest frames up
to a bound in bytes. A reference to a frame not seen yet waits a bounded time for it (the
frame and the request reach the service on different paths); one that never comes, or was
evicted, is refused with UnresolvedFrame, which the service answers as an ErrorReply whose
reason says UNRESOLVED (the orchestrator then sends the frame inline).
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict

from schemas import codec
from schemas import messages as m

log = logging.getLogger("sgtm.frames")

CACHE_BYTES = 32 * 2**20  # ~13 PhoXi frames of 2.4 MB (grey, 16-bit depth): a step uses one to three
WAIT_S = 2.0  # how long a reference waits for its frame to arrive
UNRESOLVED = "unresolved frame"


class UnresolvedFrame(LookupError):
    pass


class FrameCache:
    def __init__(self, bus, max_bytes: int = CACHE_BYTES, wait_s: float = WAIT_S):
        self.max_bytes, self.wait_s = max_bytes, wait_s
        self._frames: OrderedDict[tuple[int, str], m.CameraFrame] = OrderedDict()
        self._bytes = 0
        self._cv = threading.Condition()
        self.sub = bus.subscribe(bus.key("sensing", "rep"), self._on_payload)

    def close(self) -> None:
        self.sub.undeclare()

    def _on_payload(self, _key: str, payload: bytes) -> None:
        if codec.peek(payload).type != "CameraFrame/1":
            return  # sensing's Pongs and error replies
        try:
            f = codec.decode(payload, m.CameraFrame)
        except codec.SchemaError as e:
            log.warning("a frame on sensing/rep does not decode: %s", e)
            return
        if f.digest:
            self.add(f)

    def add(self, f: m.CameraFrame) -> None:
        size = len(f.rgb.data) + len(f.depth.data)
        with self._cv:
            k = (f.seq, f.digest)
            if k in self._frames:
                return
            self._frames[k] = f
            self._bytes += size
            while self._bytes > self.max_bytes and len(self._frames) > 1:
                _, old = self._frames.popitem(last=False)
                self._bytes -= len(old.rgb.data) + len(old.depth.data)
            self._cv.notify_all()

    def __len__(self) -> int:
        return len(self._frames)

    def resolve(self, frame: m.FrameOrRef) -> m.CameraFrame:
        """The frame itself: an inline one as it is, a reference from the cache (waiting up to
        wait_s for it), else UnresolvedFrame."""
        if isinstance(frame, m.CameraFrame):
            return frame
        k = (frame.seq, frame.digest)
        with self._cv:
            if self._cv.wait_for(lambda: k in self._frames, self.wait_s):
                self._frames.move_to_end(k)  # in use: kept longest
                return self._frames[k]
        raise UnresolvedFrame(f"{UNRESOLVED} {frame.seq} ({frame.digest[:12]}): not among the {len(self._frames)} "
                              f"frames this service saw on sensing/rep within {self.wait_s:g} s; send it inline")


def frame_of(frame: m.FrameOrRef, cache: FrameCache | None) -> m.CameraFrame:
    """The request's frame: inline as it is, a reference through `cache` (a service without one,
    a tool in process, takes inline frames only)."""
    if isinstance(frame, m.CameraFrame):
        return frame
    if cache is None:
        raise UnresolvedFrame(f"{UNRESOLVED} {frame.seq}: this perception runs without the bus's frames; send it inline")
    return cache.resolve(frame)
