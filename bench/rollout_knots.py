"""Knot recall on the frames of recorded rollouts: the states the policy meets (knots loosened by
dilations, cables laid out), not the states `sgtm datagen` makes. Each camera frame is paired
with the world state the motion service published last before it (evaluation only), and each
detector's boxes are matched to the true knots as the eval does (IoU 0.5 at the operating
threshold). Knots are grouped by their box's size in millimetres: the loose ones are the big ones.
A second table gives, per group, the size of a box round the knot's own crossings
(`knot_crossings` of services/world/truth.py) instead of its whole arc: what a knot box would be
if it were drawn round the tangle, not round the loop. `--weights` may be left out for that table
alone.

    python bench/rollout_knots.py --weights services/detection/weights/detector.safetensors data/det.safetensors \
        --recordings docs/bench/RUN/recordings/*.mcap

Rollouts of training seeds (< 1,000,000) are left out unless `--training-seeds`: their states may
have been trained on (the DAgger round).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.detection.detector import Detector  # noqa: E402
from services.detection.train import MATCH_IOU  # noqa: E402
from services.nets import set_threads  # noqa: E402
from services.vision.boxes import area, iou  # noqa: E402
from services.world.camera import Camera  # noqa: E402
from services import topology  # noqa: E402
from services.world.truth import crossing_box_px, ground_truth, knot_crossings  # noqa: E402
from services.world.world import World  # noqa: E402
from sgtm.seeds import EVAL_SEED_START  # noqa: E402

IN_VIEW = 0.8
THRESHOLD = 0.99  # the operating threshold
LOW = 0.5  # the verification's done_below: a view's knot at this score doubts a DONE
SIZES_MM = (0, 200, 300, 450, 1e9)  # knot box diagonal bins, mm
SMALL_MM = 250.0  # about the generated training knots' 90th percentile box diagonal


def frames_with_truth(path: str, training_seeds: bool, every: int, world, cam):
    """(seed, frame, true knots, their own-crossing boxes) for each camera frame after a world
    state with a knot: the state restored and its knots' boxes projected by the camera where the
    seed's cell has it (its true pose, not the nominal one the frame carries)."""
    state, n = None, 0
    for r in Recording(path):
        p = keys.parse(r.key)
        if not p:
            continue
        if p[1:] == ("motion", "state"):
            state = codec.decode(r.data, m.SimState)
        elif p[1:] == ("sensing", "rep") and codec.peek(r.data).type == "CameraFrame/1":
            if state is None or (state.seed < EVAL_SEED_START and not training_seeds):
                continue
            world.set_state({k: a.numpy() for k, a in state.state.items()})
            cam.use_rig(state.seed)
            frame = codec.decode(r.data, m.CameraFrame)
            h, w = frame.depth.numpy().shape[:2]
            P = world.cable_points()
            knots = [k for k in ground_truth(P, project=cam.project, image_size=(w, h)).knot_list
                     if in_view(k.box_px, w, h)]
            if not knots:
                continue
            n += 1
            if n % every == 0:
                cr = topology.crossings(P)
                yield state.seed, frame, knots, [crossing_box(P, k.arc, cam.project, cr) for k in knots]


def crossing_box(points: np.ndarray, arc, project, cr=None):
    """Pixel box round the knot's own crossings (services/world/truth.py `crossing_box_px`, the
    box `--knot-boxes crossings` labels draw); None for a knot without one."""
    P = np.asarray(points, float)
    kc = knot_crossings(P, tuple(arc), cr)
    return crossing_box_px(project(P), list(zip(kc.s_over, kc.s_under)))


def in_view(box, w: int, h: int) -> bool:
    """Most of the knot's box (IN_VIEW of its area) inside the image: a knot the camera sees."""
    whole = area(box)
    cut = max(0.0, min(box[2], w) - max(box[0], 0)) * max(0.0, min(box[3], h) - max(box[1], 0))
    return whole > 0 and cut >= IN_VIEW * whole


def size_mm(box, frame: m.CameraFrame) -> float:
    """The box's diagonal in mm on the table (the frame's focal length and the median depth)."""
    depth = frame.depth_m()
    z = float(np.median(depth[depth > 0])) if (depth > 0).any() else 1.0
    return float(np.hypot(box[2] - box[0], box[3] - box[1]) * z / frame.intrinsics.fx * 1000)


def knot_scores(det: Detector, frame: m.CameraFrame, scale: float = 1.0) -> list:
    """Every knot box the service keeps (one per knot, no simple loop), whatever its calibrated
    score, as (box, score) in the frame's pixels. `scale` > 1 shows the detector the frame
    that many times coarser than its weights' scale (the focal length told it multiplied), so
    a loose knot looks as small as the knots it was trained on."""
    return [(x.box, x.score) for x in det.detect(frame.image(), frame.depth_m(), threshold=0.0, fx=frame.intrinsics.fx * scale)
            if x.cls == "knot"]


def best_score(scored: list, truth_box) -> float:
    """The highest score of a kept knot box at IoU 0.5 with the true knot (0 without one)."""
    return max([sc for b, sc in scored if iou(b, truth_box) >= MATCH_IOU], default=0.0)


def inside(box, outer) -> bool:
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    return outer[0] <= cx <= outer[2] and outer[1] <= cy <= outer[3]


def bin_of(mm: float) -> str:
    i = int(np.searchsorted(SIZES_MM, mm, side="right")) - 1
    hi = SIZES_MM[i + 1]
    return f"{SIZES_MM[i]:.0f}-{hi:.0f} mm" if hi < 1e8 else f">= {SIZES_MM[i]:.0f} mm"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="*", default=[], type=Path, help="detector weights to compare")
    ap.add_argument("--recordings", nargs="+", required=True, help="rollout recordings (MCAP)")
    ap.add_argument("--every", type=int, default=1, help="take every k-th frame with a knot (default 1)")
    ap.add_argument("--training-seeds", action="store_true", help="also the rollouts of training seeds")
    ap.add_argument("--scales", nargs="+", type=float, default=[1.0],
                    help="run each detector at each of these: 1 its weights' scale, 2 twice as coarse (default 1)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    set_threads(args.threads)
    world = World()
    cam = Camera(world, kind="phoxi")
    try:
        samples = [s for p in args.recordings for s in frames_with_truth(p, args.training_seeds, args.every, world, cam)]
    finally:
        cam.close()
    runs = [(w, sc) for w in args.weights for sc in args.scales]
    loaded = {w: Detector(w) for w in args.weights}
    dets = [(loaded[w], sc) for w, sc in runs]
    best = [defaultdict(list) for _ in dets]  # per weights: size bin -> each true knot's best score
    seen = [[0, 0] for _ in dets]  # frames with a knot box at 0.99 / LOW anywhere (what keeps the policy from DONE)
    false = [0 for _ in dets]  # boxes at 0.99 that neither match a true knot nor lie centred in one
    own = defaultdict(list)  # size bin -> the own-crossing boxes' diagonals, mm
    for seed, frame, knots, xboxes in samples:
        kbins = [bin_of(size_mm(k.box_px, frame)) for k in knots]
        for b, xb in zip(kbins, xboxes):
            own[b].append(np.nan if xb is None else size_mm(xb, frame))
        for di, (det, scale) in enumerate(dets):
            scored = knot_scores(det, frame, scale)
            seen[di][0] += any(sc >= THRESHOLD for _, sc in scored)
            seen[di][1] += any(sc >= LOW for _, sc in scored)
            false[di] += sum(sc >= THRESHOLD and not any(iou(b, k.box_px) >= MATCH_IOU or inside(b, k.box_px) for k in knots)
                             for b, sc in scored)
            for k, b in zip(knots, kbins):
                best[di][b].append(best_score(scored, k.box_px))
    n = sum(len(v) for v in own.values())
    seeds = sorted({s for s, _, _, _ in samples})
    print(f"\n## Knot recall on {len(samples)} rollout frames, {n} true knots (seeds {', '.join(map(str, seeds))})\n")
    bins = [bin_of(lo + 1) for lo in SIZES_MM[:-1]]
    if dets:
        print(f"Recall: a kept knot box at IoU {MATCH_IOU} with the true knot scored {THRESHOLD} (or {LOW}); by the knot box's "
              "diagonal on the table, found at 0.99 / knots, and the median best score there.\n")
        print(f"| weights | recall at {THRESHOLD} | recall at {LOW} | " + " | ".join(bins)
              + f" | frames with a knot box at {THRESHOLD} / {LOW} | false boxes at {THRESHOLD} a frame |")
        print("|---|---|---|" + "---|" * len(bins) + "---|---|")
        for di, (w, scale) in enumerate(runs):
            allb = [v for b in bins for v in best[di][b]]
            at = lambda t: sum(v >= t for v in allb) / max(1, n)  # noqa: E731
            cells = [f"{sum(v >= THRESHOLD for v in best[di][b])}/{len(best[di][b])} ({np.median(best[di][b]) if best[di][b] else 0:.2f})"
                     for b in bins]
            print(f"| {w}{'' if scale == 1.0 else f' at x{scale:g}'} | {at(THRESHOLD):.3f} | {at(LOW):.3f} | " + " | ".join(cells)
                  + f" | {seen[di][0] / max(1, len(samples)):.3f} / {seen[di][1] / max(1, len(samples)):.3f}"
                  f" | {false[di] / max(1, len(samples)):.3f} |")
    print(f"\nThe knots' own crossings: by the arc box's diagonal as above, how many knots, the median (90th "
          f"percentile) diagonal of a box round their own crossings, and the share of those under {SMALL_MM:.0f} mm "
          "(the generated training knots' 90th percentile, docs/perception.md).\n")
    print("| arc box | knots | own-crossing box, mm | under " + f"{SMALL_MM:.0f} mm |")
    print("|---|---|---|---|")
    for b in bins:
        v = np.array(own[b], float)
        if not len(v):
            continue
        ok = v[~np.isnan(v)]
        med = f"{np.median(ok):.0f} ({np.percentile(ok, 90):.0f})" if len(ok) else "-"
        print(f"| {b} | {len(v)} | {med} | {np.mean(ok < SMALL_MM) if len(ok) else 0:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
