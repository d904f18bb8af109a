"""How well detector weights rank knot boxes: the share of true knots kept at the operating
threshold (calibrated 0.99) and the share of those boxes that are true, and the most that any
threshold on the raw score could keep at 99%, 98% and 97% precision (the ranking's ceiling,
which no calibration can pass).

On the held-out states of `sgtm eval perception --scenes FILE` (seeds from 1,000,000) or on
`sgtm datagen` frames held out from the weights' training:

    python bench/knot_ranking.py --weights services/detection/weights/detector.safetensors data/det_ft.safetensors \
        --scenes data/eval_scenes_200.pkl
    python bench/knot_ranking.py --weights data/det_ft.safetensors --frames data/calib_eval_val

A box is true when it overlaps a true knot's box at IoU 0.5 (as the eval counts); a second
box on a knot already found is false. The boxes ranked are those the detection service keeps
(one per knot, no simple loop) of raw score 0.05 or more.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.detection.detector import Detector  # noqa: E402
from services.detection.model import CLASSES  # noqa: E402
from services.vision.boxes import iou  # noqa: E402
from services.detection.knotfilter import kept_knots  # noqa: E402
from services.detection.train import MATCH_IOU as KNOT_IOU, match  # noqa: E402
from services.nets.datasets import load_split, read_frame  # noqa: E402
from services.nets import set_threads  # noqa: E402
from services.vision.scale import working  # noqa: E402
from sgtm.seeds import EVAL_SEED_START  # noqa: E402

KNOT = CLASSES.index("knot")
PRECISIONS = (0.99, 0.98, 0.97)
RAW_FLOOR = 0.05


def frames_of(args) -> list[tuple[np.ndarray, np.ndarray, list, float]]:
    """(rgb, depth, true knot boxes, focal length) of each frame: each detector resamples the
    frame to the scale its weights record, as the service does."""
    if args.scenes:
        with open(args.scenes, "rb") as f:
            scenes = pickle.load(f)["scenes"]
        if any(sc.seed < EVAL_SEED_START for sc in scenes):
            raise SystemExit(f"{args.scenes}: held-out states have seeds from 1,000,000 up")
        return [(sc.frame.image(), sc.frame.depth_m(), [k.box_px for k in sc.truth.knot_list], sc.frame.intrinsics.fx)
                for sc in scenes]
    out = []
    for s in load_split(args.frames):
        rgb, depth = read_frame(s)
        out.append((rgb, depth, [tuple(k["box"]) for k in s["knots"]], s["intrinsics"][0]))
    return out


def truth_index(box, truths: list) -> tuple[float, int]:
    ious = [iou(box, t) for t in truths]
    return (max(ious), int(np.argmax(ious))) if ious else (0.0, -1)


def ranking(det: Detector, frames) -> dict:
    n_true = sum(len(t) for _, _, t, _ in frames)
    ranked, kept_at_99, boxes_at_99, true_at_99 = [], 0, 0, 0  # ranked: (frame, raw, IoU with nearest true knot, it)
    for fi, (rgb, depth, truths, fx) in enumerate(frames):
        at_99 = [(b.cls, b.box, b.score) for b in det.detect(rgb, depth, fx=fx)]
        flags, found = match(at_99, [(KNOT, t) for t in truths], "knot")
        kept_at_99, boxes_at_99, true_at_99 = kept_at_99 + found, boxes_at_99 + len(flags), true_at_99 + sum(flags)
        w = working(rgb, depth, fx, det.model.cfg.mm_per_px)
        _, out = det._forward(w.rgb, w.depth)
        for box, raw in kept_knots(w.rgb, [(b, float(r)) for b, r in det._raw_knots(out, RAW_FLOOR)], det.loop_filter):
            ranked.append((fi, raw, *truth_index(w.box_to_frame(box), truths)))
    ranked.sort(key=lambda r: -r[1])
    ceilings = {}
    for p in PRECISIONS:
        seen, tp, best = set(), 0, 0.0
        for k, (fi, _, q, ti) in enumerate(ranked, 1):
            if q >= KNOT_IOU and (fi, ti) not in seen:
                seen.add((fi, ti))
                tp += 1
            if tp / k >= p:
                best = len(seen) / max(1, n_true)
        ceilings[p] = best
    return {"true knots": n_true, "kept at 0.99": kept_at_99 / max(1, n_true),
            "true of those at 0.99": true_at_99 / max(1, boxes_at_99), "ceilings": ceilings}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="+", required=True, type=Path, help="detector weights to compare")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", help="held-out states kept by `sgtm eval perception --scenes FILE`")
    src.add_argument("--frames", help="an `sgtm datagen` folder held out from the weights' training")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    set_threads(args.threads)
    frames = frames_of(args)
    print(f"\n## Knot ranking on {len(frames)} frames ({args.scenes or args.frames})\n")
    print("| weights | height ref | true knots | kept at 0.99 | boxes at 0.99 true | "
          + " | ".join(f"ceiling at {p:.0%}" for p in PRECISIONS) + " |")
    print("|---|---|---|---|---|" + "---|" * len(PRECISIONS))
    for w in args.weights:
        det = Detector(w)
        r = ranking(det, frames)
        print(f"| {w} | {det.model.cfg.height_ref} | {r['true knots']} | {r['kept at 0.99']:.3f} | "
              f"{r['true of those at 0.99']:.3f} | "
              + " | ".join(f"{r['ceilings'][p]:.3f}" for p in PRECISIONS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
