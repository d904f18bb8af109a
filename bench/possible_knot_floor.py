"""Which possible-knot floor: the knot traces from each detected endpoint (as `sgtm eval
perception` makes them), certain and at the right knot or not, when a trace through a possible
knot (a kept knot box scored from the floor up to below 0.99) is made uncertain, for several
floors. Choose the floor on frames held out from the detector's training, not on the
evaluation's held-out states:

    python bench/possible_knot_floor.py --frames data/calib_like_eval
    python bench/possible_knot_floor.py --scenes data/eval_scenes_200.pkl

The right knot is the first true knot along the cable from the endpoint, at IoU 0.5, as the
evaluation counts it.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sgtm import eval_perception  # noqa: E402
from orchestrator.policy import centre  # noqa: E402
from services.detection import model as detection_model  # noqa: E402
from services.detection.detector import Detector  # noqa: E402
from services.vision.boxes import iou  # noqa: E402
from services.nets.datasets import load_split, read_frame  # noqa: E402
from services.nets import set_threads  # noqa: E402
from services.tracing.tracer import Tracer, boxes_passed  # noqa: E402
from services.vision.scale import metres_per_pixel  # noqa: E402

FLOORS = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 0.9)
LOWEST = min(FLOORS)


def frames_of(args):
    """(rgb, depth, fx, truth-like scene) of each frame; the scene has what the eval's matching
    and `first_knot_from` read."""
    if args.scenes:
        with open(args.scenes, "rb") as f:
            scenes = pickle.load(f)["scenes"]
        for sc in scenes:
            yield sc.frame.image(), sc.frame.depth_m(), sc.frame.intrinsics.fx, sc
        return
    for s in load_split(args.frames):
        rgb, depth = read_frame(s)
        truth = SimpleNamespace(endpoints_px=[e["px"] for e in s["endpoints"]],
                                endpoints_visible=[e["visible"] for e in s["endpoints"]],
                                knot_list=[SimpleNamespace(box_px=tuple(k["box"]), arc=tuple(k["arc"])) for k in s["knots"]])
        yield rgb, depth, s["intrinsics"][0], SimpleNamespace(truth=truth)


def traces(det: Detector, frames) -> list[tuple[bool, bool, float]]:
    """(certain, right, highest score of a possible knot the best path passes through, 0 if
    none) of every knot trace."""
    tracer, out = Tracer(), []
    for rgb, depth, fx, sc in frames:
        boxes, possible = det.detect_with_possible(rgb, depth)
        got_e, _ = eval_perception.match_detections(boxes, sc, rgb.shape[1], eval_perception.Results())
        knots = [b for b in boxes if b.cls == "knot"]
        if not knots:
            continue
        mpp = metres_per_pixel(depth, fx)
        for e, eb in got_e.items():
            t = tracer.trace(rgb, centre(eb.box), "knot", [tuple(k.box) for k in knots], mpp)
            want = eval_perception.first_knot_from(sc, e)
            right = t.target >= 0 and want is not None and iou(knots[t.target].box, sc.truth.knot_list[want].box_px) >= 0.5
            pts = t.paths[t.best].pts[:-1] if t.paths else []
            passed = [possible[i].score for i in boxes_passed(pts, [b.box for b in possible])]
            out.append((t.status == "TRACE_CERTAIN", right, max(passed, default=0.0)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", help="held-out states kept by `sgtm eval perception --scenes FILE`")
    src.add_argument("--frames", nargs="+", help="`sgtm datagen` folders held out from the detector's training")
    ap.add_argument("--weights", type=Path, default=None, help="detector weights (default: the shipped ones)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    set_threads(args.threads)
    det = Detector(args.weights or detection_model.WEIGHTS, possible_floor=LOWEST)
    rows = traces(det, frames_of(args))
    certain = [(r, p) for c, r, p in rows if c]
    print(f"\n## Knot traces through possible knots: {len(rows)} traces ({args.scenes or ' '.join(args.frames)})\n")
    print("| floor | certain share | certain at the right knot | certain and wrong | right ones made uncertain |")
    print("|---|---|---|---|---|")
    for floor in (None, *FLOORS):
        kept = [r for r, p in certain if floor is None or p < floor]
        print(f"| {'none' if floor is None else floor} | {len(kept) / max(1, len(rows)):.3f} | "
              f"{np.mean(kept) if kept else float('nan'):.3f} | {len(kept) - sum(kept)} | "
              f"{sum(r for r, _ in certain) - sum(kept)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
