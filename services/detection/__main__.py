"""`python -m services.detection`: endpoints and knots as scored boxes from one RGB-D frame.

Scores are calibrated probabilities (see services/detection/model.py); boxes below the
operating threshold (the paper's 0.99, `--threshold`) are dropped, and so are knot boxes
that a simple loop of cable fills (services/detection/knotfilter.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from schemas import messages as m
from services.bus import run_service
from services.detection import model as D
from services.detection.knotfilter import is_simple_loop
from services.nets import set_threads
from services.tracing.tracer import cable_mask

OPERATING_THRESHOLD = 0.99


class Detector:
    def __init__(self, weights: Path = D.WEIGHTS, threshold: float = OPERATING_THRESHOLD, loop_filter: bool = True):
        self.model, self.calib, self.meta = D.load(weights)
        self.threshold = threshold
        self.loop_filter = loop_filter

    @torch.inference_mode()
    def detect(self, rgb, depth, threshold: float | None = None) -> list[m.Box]:
        thr = self.threshold if threshold is None else threshold
        out = self.model(torch.from_numpy(D.frame_input(rgb, depth))[None])
        boxes, mask = [], None
        for cls, box, score in D.decode(out, self.calib, thr, self.model.cfg.max_boxes):
            if cls == "knot" and self.loop_filter:
                mask = cable_mask(rgb) if mask is None else mask  # once per frame, not per box
                if is_simple_loop(rgb, box, mask):
                    continue
            boxes.append(m.Box(cls=cls, box=tuple(round(float(x), 2) for x in box), score=round(score, 6)))
        return boxes

    def __call__(self, req: m.DetectRequest) -> m.DetectResult:
        f = req.frame
        boxes = self.detect(f.rgb.numpy(), f.depth.numpy(), req.threshold)
        return m.DetectResult(id=req.id, frame_seq=f.seq, boxes=boxes,
                              threshold=self.threshold if req.threshold is None else req.threshold)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", default=str(D.WEIGHTS))
    p.add_argument("--threshold", type=float, default=OPERATING_THRESHOLD, help="calibrated score threshold (the paper's 0.99)")
    p.add_argument("--no-loop-filter", action="store_true", help="keep knot boxes that a simple loop fills")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default $SGTM_TORCH_THREADS or 1)")


def make_handler(args, bus):
    set_threads(args.threads)
    try:
        return Detector(Path(args.weights), args.threshold, not args.no_loop_filter)
    except FileNotFoundError as e:
        raise SystemExit(f"detection: {e}")


if __name__ == "__main__":
    sys.exit(run_service("detection", make_handler, description=__doc__, add_args=add_args))
