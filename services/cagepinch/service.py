"""`python -m services.cagepinch`: cage and pinch points for a knot, with the ensemble's
certainty (NETWORK_CERTAIN when max(cage) x max(pinch) >= kappa; the paper's kappa = 0.35 by
default, `--kappa` for a calibrated value)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from schemas import Array
from schemas import messages as m
from services.bus import run_service
from services.bus.frames import FrameCache, frame_of
from services.cagepinch import model as cagepinch_model
from services.nets import set_threads
from services.vision.scale import scale_factor, working_window


class CagePinch:
    def __init__(self, weights: Path, kappa: float | None, members: int | None):
        self.ens = cagepinch_model.load(weights)
        self.kappa = self.ens.kappa if kappa is None else kappa
        self.members = members
        self.frames = None  # the service's FrameCache: requests may refer to frames seen on the bus

    def __call__(self, req: m.CagePinchRequest) -> m.CagePinchResult:
        f = frame_of(req.frame, self.frames)  # worked on at the ensemble's scale, replied in the frame's pixels
        rgb, depth = f.image(), f.depth_m()
        s = scale_factor(depth, f.intrinsics.fx, self.ens.mm_per_px)
        min_crop = cagepinch_model.min_crop_px(self.ens.mm_per_px)
        # only the crop's window of the frame is resampled: the crop's square in frame pixels
        gf = cagepinch_model.crop_geometry(req.crop_box, min_size=min_crop / s)
        w = working_window(rgb, depth, f.intrinsics.fx, s, (gf.x0, gf.y0, gf.x0 + gf.size, gf.y0 + gf.size))
        g = cagepinch_model.crop_geometry(w.box_from_frame(req.crop_box), min_size=min_crop)
        tail = w.from_frame(np.asarray(req.trace_tail, float).reshape(-1, 2))
        every2nd = depth[::2, ::2]  # the whole frame's median depth, as the ensemble was trained (not the window's)
        median = float(np.median(every2nd[every2nd > 0])) if (every2nd > 0).any() else 0.0
        x = cagepinch_model.crop_input(w.rgb, w.depth, g, tail, self.ens.height_ref, median)
        o = self.ens(x, req.members or self.members)
        cage, pinch = w.to_frame(g.to_frame(o.cage)), w.to_frame(g.to_frame(o.pinch))
        certain = o.cage_score * o.pinch_score >= self.kappa
        return m.CagePinchResult(
            id=req.id, status="NETWORK_CERTAIN" if certain else "NETWORK_UNCERTAIN",
            cage=(round(float(cage[0]), 2), round(float(cage[1]), 2)),
            pinch=(round(float(pinch[0]), 2), round(float(pinch[1]), 2)),
            cage_score=round(o.cage_score, 6), pinch_score=round(o.pinch_score, 6), kappa=self.kappa,
            heatmaps=Array.of(o.heatmaps.astype(np.float32)) if req.want_heatmaps else None)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", default=str(cagepinch_model.WEIGHTS))
    p.add_argument("--kappa", type=float, default=None, help=f"certainty threshold (default: the weights', the paper's {cagepinch_model.PAPER_KAPPA})")
    p.add_argument("--members", type=int, default=None, help="use only the first N ensemble members (1: the -U ablation)")
    p.add_argument("--threads", type=int, default=None)


def make_handler(args, bus):
    set_threads(args.threads)
    try:
        cp = CagePinch(Path(args.weights), args.kappa, args.members)
    except FileNotFoundError as e:
        raise SystemExit(f"cagepinch: {e}")
    cp.frames = FrameCache(bus)
    return cp


def main(argv: list[str] | None = None) -> int:
    return run_service("cagepinch", make_handler, description=__doc__, add_args=add_args, argv=argv)
