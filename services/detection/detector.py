"""The detector as the service runs it: the network, its calibration, the loop filter,
possible knots and (with its weights) the knot verifier. `services/detection/service.py`
serves it; tools and tests use it in process."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from msgspec.structs import replace

from schemas import messages as m
from services.detection import model as detection_model
from services.detection import verifier as knot_verifier
from services.vision.boxes import suppress_overlaps
from services.detection.knotfilter import kept_knots, not_loops
from services.bus.frames import frame_of
from services.nets import channels_last, for_inference
from services.vision.scale import working

OPERATING_THRESHOLD = 0.99
PROPOSAL_RAW = 0.1  # the verifier sees knot boxes of this raw score or more (each costs time)
# knot boxes from this score up to the threshold are possible knots; 0.3 was chosen on frames
# held out from the detector's training (docs/perception.md)
POSSIBLE_KNOT_FLOOR = 0.3


class Detector:
    """The detector network, its calibration, the loop filter and (when given its weights)
    the knot verifier, which then gives knot boxes their scores."""

    def __init__(self, weights: Path = detection_model.WEIGHTS, threshold: float = OPERATING_THRESHOLD, loop_filter: bool = True,
                 verifier: Path | None = None, possible_floor: float = POSSIBLE_KNOT_FLOOR):
        model, self.calib, self.meta = detection_model.load(weights)
        self.model = for_inference(model)
        self.threshold = threshold
        self.possible_floor = possible_floor
        self.loop_filter = loop_filter
        self.verifier = knot_verifier.Verifier(verifier) if verifier is not None else None
        self.frames = None  # the service's FrameCache: requests may refer to frames seen on the bus
        if self.verifier is not None and self.verifier.height_ref != model.cfg.height_ref:
            raise ValueError(f"{verifier}: the knot verifier was trained beside a detector whose height channel is "
                             f"measured from {self.verifier.height_ref!r}, but {weights} measures it from "
                             f"{model.cfg.height_ref!r}: train the verifier again with `sgtm train verifier --detector {weights}`")
        if self.verifier is not None and self.verifier.mm_per_px != model.cfg.mm_per_px:
            scale = lambda mm: f"{mm} mm per pixel" if mm else "the frames' own scale"  # noqa: E731
            raise ValueError(f"{verifier}: the knot verifier was trained beside a detector that works at "
                             f"{scale(self.verifier.mm_per_px)}, but {weights} works at {scale(model.cfg.mm_per_px)}: "
                             f"train the verifier again with `sgtm train verifier --detector {weights}`")

    @torch.inference_mode()
    def _forward(self, rgb, depth) -> tuple[np.ndarray, dict]:
        """The network's input for the frame, and its output."""
        x = detection_model.frame_input(rgb, depth, self.model.cfg.height_ref)
        return x, self.model(channels_last(x))

    def knot_proposals(self, rgb, depth) -> tuple[np.ndarray, list]:
        """The network's input, and its knot boxes of raw score PROPOSAL_RAW or more that no
        simple loop fills, as (box, raw score)."""
        x, out = self._forward(rgb, depth)
        return x, self._knots(out, rgb)

    def _knots(self, out, rgb) -> list:
        raw = self._raw_knots(out, PROPOSAL_RAW)
        return not_loops(rgb, raw) if self.loop_filter else raw

    def _raw_knots(self, out, floor: float) -> list:
        """The network's knot boxes of raw score `floor` or more, as (box, raw score), best first."""
        return [(box, raw) for cls, box, raw in detection_model.decode(out, detection_model.Calibration(), floor, self.model.cfg.max_boxes) if cls == "knot"]

    def detect(self, rgb, depth, threshold: float | None = None, fx: float | None = None) -> list[m.Box]:
        """The boxes scored `threshold` (default: the operating threshold) or more."""
        return self.detect_with_possible(rgb, depth, threshold, fx)[0]

    def detect_with_possible(self, rgb, depth, threshold: float | None = None,
                             fx: float | None = None) -> tuple[list[m.Box], list[m.Box]]:
        """`detect_at_scale` on the frame resampled to the scale the weights were trained at
        (given the frame's focal length `fx`; without it, the frame as it is), the boxes in the
        frame's pixels."""
        mm = self.model.cfg.mm_per_px if fx is not None else None
        w = working(rgb, depth, fx or 1.0, mm)
        found, possible = self.detect_at_scale(w.rgb, w.depth, threshold)
        back = lambda bs: [replace(b, box=tuple(round(v, 2) for v in w.box_to_frame(b.box))) for b in bs]  # noqa: E731
        return (found, possible) if w.s == 1.0 else (back(found), back(possible))

    @torch.inference_mode()
    def detect_at_scale(self, rgb, depth, threshold: float | None = None) -> tuple[list[m.Box], list[m.Box]]:
        """The boxes scored `threshold` or more, and the possible knots: knot boxes scored from
        the possible-knot floor up to below it. Both are kept together (one box per knot, no
        simple loop), so the first list is what it would be alone: a box at the threshold is
        only ever dropped for a better one."""
        thr = self.threshold if threshold is None else threshold
        floor = min(thr, self.possible_floor)
        x, out = self._forward(rgb, depth)
        endpoints = [f for f in detection_model.decode(out, self.calib, thr, self.model.cfg.max_boxes) if f[0] == "endpoint"]
        if self.verifier is None:  # the detector's calibrated scores; one box per knot, no simple loops
            cands = self._raw_knots(out, 0.0)
            scores = self.calib("knot", np.array([r for _, r in cands], float))
            # the loop filter on those above the floor only; the calibration keeps the raw order
            knots = kept_knots(rgb, [(b, float(sc)) for (b, _), sc in zip(cands, scores) if sc >= floor], self.loop_filter)
        else:  # every proposal scored by the verifier, as it was trained; one box per knot
            cands = self._knots(out, rgb)
            boxes = [b for b, _ in cands]
            scores = self.verifier.scores(x, boxes, [r for _, r in cands])
            knots = [(boxes[i], float(scores[i])) for i in suppress_overlaps(boxes, scores) if scores[i] >= floor]
        found = endpoints + [("knot", box, sc) for box, sc in knots if sc >= thr]
        possible = [("knot", box, sc) for box, sc in knots if sc < thr]
        return _boxes(found), _boxes(possible)

    def __call__(self, req: m.DetectRequest) -> m.DetectResult:
        f = frame_of(req.frame, self.frames)
        boxes, possible = self.detect_with_possible(f.image(), f.depth_m(), req.threshold, f.intrinsics.fx)
        return m.DetectResult(id=req.id, frame_seq=f.seq, boxes=boxes,
                              threshold=self.threshold if req.threshold is None else req.threshold, possible_knots=possible)


def _boxes(found) -> list[m.Box]:
    return [m.Box(cls=cls, box=tuple(round(float(v), 2) for v in box), score=round(score, 6)) for cls, box, score in found]
