"""`python -m services.tracing`: the analytic cable tracer as a service.

A TraceRequest names a frame, a start pixel, the mode (knot | endpoint | cable) and, in knot
and cable mode, the target boxes. The reply holds TRACE_CERTAIN / TRACE_UNCERTAIN (or
TRACE_OFF_CABLE when the start is not on the cable), every final candidate path and the
end-point box. In knot mode, a best path through one of the request's possible knots before its
target is uncertain. Pixel lengths become metres through the frame's depth and focal length.
"""

from __future__ import annotations

import numpy as np

from schemas import messages as m
from services.bus import run_service
from services.bus.frames import FrameCache, frame_of
from services.tracing.tracer import Tracer, TracerConfig
from services.vision.cable import cable_mask_with_depth
from services.vision.scale import metres_per_pixel, working


class LastFrame:
    """The working frame, its metres per pixel and its cable mask of the last frame traced on:
    the policy traces one frame several times (each endpoint, toward a knot and for a grasp),
    and a frame by reference is the cache's same object each time."""

    def __init__(self):
        self.frame, self.maps = None, None

    def __call__(self, f: m.CameraFrame):
        if f is not self.frame:
            w = working(f.image(), f.depth_m(), f.intrinsics.fx)
            mpp = metres_per_pixel(w.depth, w.fx)
            mask = cable_mask_with_depth(w.rgb, w.depth, 1.0 / (1000.0 * float(np.median(mpp))))  # not the robot
            self.frame, self.maps = f, (w, mpp, mask)
        return self.maps


def trace(tracer: Tracer, req: m.TraceRequest, frames: FrameCache | None = None,
          last: LastFrame | None = None) -> m.TraceResult:
    """Trace at the working scale (the request's frame resampled to WORKING_MM_PER_PX, as
    every camera is), reply in the request frame's pixels. A frame by reference is resolved
    through `frames`; `last` keeps the last frame's maps."""
    w, mpp, mask = (last or LastFrame())(frame_of(req.frame, frames))
    out = tracer.trace(w.rgb, tuple(w.from_frame(req.start)), req.mode, [w.box_from_frame(b.box) for b in req.targets],
                       mpp, [w.box_from_frame(b.box) for b in req.possible_knots], mask)
    paths = [[(round(float(u), 2), round(float(v), 2)) for u, v in w.to_frame(p.pts)] for p in out.paths]
    return m.TraceResult(id=req.id, status=out.status, paths=paths, best=out.best if paths else -1,
                         end_box=tuple(round(float(x), 2) for x in w.box_to_frame(out.end_box)), target=out.target,
                         length_m=round(float(out.paths[0].length_m), 4) if out.paths else 0.0, reason=out.reason)


def make_handler(args, bus):
    tracer, frames, last = Tracer(TracerConfig()), FrameCache(bus), LastFrame()
    return lambda req: trace(tracer, req, frames, last)


def main(argv: list[str] | None = None) -> int:
    return run_service("tracing", make_handler, description=__doc__, argv=argv)
