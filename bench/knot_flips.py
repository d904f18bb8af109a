"""Would test-time flips raise knot recall? Each knot box the detection service keeps is scored
again by the same network on flipped and transposed copies of the frame (the eight symmetries
of the square image grid; the knot heatmap mapped back, its peak in the box's 3x3 cells), the
views' logits averaged. For each set of views, the knot score's 0.99 step is set as
`sgtm train detection --cumulative-at 0.99` sets it (the lowest raw score of a true kept box
at which 99% of the kept boxes at or above are true) on held-out calibration frames, and knot
recall and precision at that step are measured on the held-out states of
`sgtm eval perception --scenes FILE` (seeds from 1,000,000):

    python bench/knot_flips.py --val data/calib_like_eval data/split/train_val \
        --scenes data/eval_scenes_200.pkl

Each view is one more forward pass of the whole frame (about 40 ms on one core here): the
"forwards" column is the detector's cost as a multiple of today's.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.detection import model as detection_model  # noqa: E402
from services.detection.detector import Detector  # noqa: E402
from services.detection.knotfilter import kept_knots  # noqa: E402
from services.detection.train import lowest_raw_at_precision, match, scored_boxes  # noqa: E402
from services.nets.datasets import load_split, read_frame  # noqa: E402
from services.nets import channels_last, set_threads  # noqa: E402
from sgtm.seeds import EVAL_SEED_START  # noqa: E402
from tqdm import tqdm  # noqa: E402

KNOT = detection_model.CLASSES.index("knot")
RAW_FLOOR = 0.05
# a view: (transpose, flip rows, flip columns) of the C x H x W input
VIEWS = {"id": (False, False, False), "h": (False, False, True), "v": (False, True, False), "hv": (False, True, True),
         "t": (True, False, False), "th": (True, False, True), "tv": (True, True, False), "thv": (True, True, True)}
VIEW_SETS = ("id", "id+hv", "id+h+v+hv", "id+t+h+v+hv", "id+h+v+hv+t+th+tv+thv")


def view_of(x: np.ndarray, view: tuple[bool, bool, bool]) -> np.ndarray:
    t, fr, fc = view
    y = x.transpose(0, 2, 1) if t else x
    y = y[:, ::-1] if fr else y
    return np.ascontiguousarray(y[:, :, ::-1] if fc else y)


def heat_back(h: np.ndarray, view: tuple[bool, bool, bool]) -> np.ndarray:
    """A view's H x W heatmap in the frame's own orientation."""
    t, fr, fc = view
    h = h[:, ::-1] if fc else h
    h = h[::-1] if fr else h
    return np.ascontiguousarray(h.T if t else h)


def view_scores(det: Detector, rgb, depth) -> list[tuple[tuple, dict[str, float]]]:
    """The kept knot boxes of the frame (as the service keeps them, raw score RAW_FLOOR or
    more), each with its raw score in every view."""
    import torch

    x = detection_model.frame_input(rgb, depth, det.model.cfg.height_ref)
    with torch.inference_mode():
        out = det.model(channels_last(x))
        boxes = kept_knots(rgb, [(b, float(r)) for b, r in det._raw_knots(out, RAW_FLOOR)], det.loop_filter)
        heats = {"id": torch.sigmoid(out["heat"][0, KNOT]).numpy()}
        for name, view in VIEWS.items():
            if name != "id":
                heats[name] = heat_back(torch.sigmoid(det.model(channels_last(view_of(x, view)))["heat"][0, KNOT]).numpy(), view)
    rows = []
    for box, _ in boxes:
        j = int(round(((box[0] + box[2]) / 2 + 0.5) / detection_model.STRIDE - 0.5))
        i = int(round(((box[1] + box[3]) / 2 + 0.5) / detection_model.STRIDE - 0.5))
        cells = (slice(max(0, i - 1), i + 2), slice(max(0, j - 1), j + 2))
        rows.append((box, {name: float(h[cells].max()) for name, h in heats.items()}))
    return rows


def combined(raws: dict[str, float], views: str) -> float:
    """The views' mean logit, as a probability (the identity view alone: its raw score)."""
    p = np.clip([raws[v] for v in views.split("+")], 1e-6, 1 - 1e-6)
    return float(1 / (1 + np.exp(-np.mean(np.log(p) - np.log1p(-p)))))


def scored(frames, views: str) -> list[list]:
    return [[("knot", box, combined(raws, views)) for box, raws in rows] for rows, _, _ in frames]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=detection_model.WEIGHTS)
    ap.add_argument("--val", nargs="+", required=True, help="`sgtm datagen` folders held out from the weights' training")
    ap.add_argument("--scenes", required=True, help="held-out states kept by `sgtm eval perception --scenes FILE`")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    set_threads(args.threads)
    det = Detector(args.weights)
    with open(args.scenes, "rb") as f:
        scenes = pickle.load(f)["scenes"]
    if any(sc.seed < EVAL_SEED_START for sc in scenes):
        raise SystemExit(f"{args.scenes}: held-out states have seeds from 1,000,000 up")
    cal_frames, cal = load_split(args.val), []
    for s in tqdm(cal_frames, desc="calibration frames", unit="frame"):
        rgb, depth = read_frame(s)
        cal.append((view_scores(det, rgb, depth), [(KNOT, tuple(k["box"])) for k in s["knots"]], rgb.shape[1]))
    held = []
    for sc in tqdm(scenes, desc="held-out states", unit="state"):
        rgb = sc.frame.image()
        held.append((view_scores(det, rgb, sc.frame.depth_m()), [(KNOT, k.box_px) for k in sc.truth.knot_list], rgb.shape[1]))
    n_cal, n_held = sum(len(t) for _, t, _ in cal), sum(len(t) for _, t, _ in held)
    print(f"\n## Knot recall with test-time flips ({args.weights}; calibrated on {len(cal)} frames, "
          f"{n_cal} knots; held out: {len(held)} states, {n_held} knots)\n")
    print("| views | forwards | step (score) | calibration knots kept | held-out recall | held-out precision |")
    print("|---|---|---|---|---|---|")
    for views in VIEW_SETS:
        cal_preds = scored(cal, views)
        at = lowest_raw_at_precision(*scored_boxes(cal_preds, cal_frames, "knot"), 0.99)  # as `--cumulative-at` sets it
        counts = np.zeros(4)  # calibration knots kept, held-out knots kept, boxes, true boxes
        for preds, (_, truth, width) in zip(cal_preds, cal):
            counts[0] += match([p for p in preds if p[2] >= at], truth, "knot")[1]
        for preds, (_, truth, width) in zip(scored(held, views), held):
            flags, found = match([p for p in preds if p[2] >= at], truth, "knot")
            counts[1:] += (found, len(flags), sum(flags))
        print(f"| {views} | {len(views.split('+'))} | {at:.4f} | {counts[0] / n_cal:.3f} | {counts[1] / n_held:.3f} | "
              f"{counts[3] / max(1, counts[2]):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
