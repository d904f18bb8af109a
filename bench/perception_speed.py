"""In-process speed of the perception networks as served, against their plain eval-mode form.

    python bench/perception_speed.py [--frames 6] [--rounds 5] [--seed 1000000]

Renders `--frames` held-out initial states (tiers 1-3 in turn), then times on one torch
thread, as each service runs: the frame's input maps (numpy's channel mean, as before,
against services.nets.frame_maps), the detector's forward pass and the cage-pinch ensemble
on a knot crop, each plain (`model.eval()`) against `services.nets.for_inference` (BatchNorm
folded, channels-last), and the whole `Detector.detect`. Baseline and new run interleaved
frame by frame, so the machine's noise hits both alike. Prints medians in ms and the ratio
plain / served, and the largest difference between the two outputs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from services.cagepinch import model as cagepinch_model  # noqa: E402
from services.detection import model as detection_model  # noqa: E402
from services.detection.detector import Detector  # noqa: E402
from services.nets import channels_last, for_inference, frame_maps, set_threads  # noqa: E402


def numpy_maps(rgb, depth):
    """The input maps as computed before services.nets.frame_maps (the baseline)."""
    grey = rgb.astype(np.float32).mean(axis=2) / 255.0
    valid = depth > 0
    table = float(np.median(depth[valid])) if valid.any() else 0.0
    return grey, np.where(valid, (table - depth) / 0.05, 0.0).astype(np.float32)


def render(n: int, seed: int):
    from services.world import truth
    from services.world.camera import Camera
    from services.world.world import World

    world = World()
    cam = Camera(world, 640, 480)
    frames = []
    for i in range(n):
        world.reset(i % 3 + 1, seed + i)
        P = world.cable_points()
        gt = truth.ground_truth(P, project=cam.project, image_size=(640, 480), truth=truth.analyse(P))
        f = cam.render(seed=seed + i)
        frames.append((f.rgb, f.depth, gt.knot_list[0].box_px))  # a knot box for the cage-pinch crop
        print(f"rendered {i + 1}/{n}", file=sys.stderr)
    cam.close()
    return frames


def timed(fn) -> tuple[float, object]:
    t = time.perf_counter()
    out = fn()
    return (time.perf_counter() - t) * 1e3, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=5, help="timed passes over the frames")
    ap.add_argument("--seed", type=int, default=1_000_000)
    args = ap.parse_args()
    set_threads(1)
    frames = render(args.frames, args.seed)

    det_plain, _, _ = detection_model.load()
    det_served = for_inference(det_plain)
    cp_ens = cagepinch_model.load()
    cp_served, cp_ref = cp_ens.members, cp_ens.height_ref  # load() folds them for serving
    cp_plain = [m.eval() for m in cagepinch_model.load(trainable=True).members]  # the same weights, plain
    detector = Detector()

    ref = det_plain.cfg.height_ref  # what the shipped weights were trained on
    t = {k: [] for k in ("maps numpy", "maps served", "maps, table plane", "detector plain", "detector served",
                         "cagepinch plain", "cagepinch served", "detect (whole)")}
    diff = {"detector": 0.0, "cagepinch": 0.0, "maps": 0.0}
    with torch.inference_mode():
        for r in range(args.rounds + 1):  # round 0 warms up
            for rgb, depth, box in frames:
                a, ga = timed(lambda: numpy_maps(rgb, depth))
                b, gb = timed(lambda: frame_maps(rgb, depth, ref))
                b2, _ = timed(lambda: frame_maps(rgb, depth, "table"))  # the height weights trained from now on see
                x = detection_model.frame_input(rgb, depth, ref)
                c, oa = timed(lambda: det_plain(torch.from_numpy(x)[None]))
                d, ob = timed(lambda: det_served(channels_last(x)))
                xc = cagepinch_model.crop_input(rgb, depth, cagepinch_model.crop_geometry(box), [], cp_ref)
                e, ca = timed(lambda: [torch.sigmoid(m(torch.from_numpy(xc)[None])) for m in cp_plain])
                f, cb = timed(lambda: [torch.sigmoid(m(channels_last(xc))) for m in cp_served])
                g, _ = timed(lambda: detector.detect(rgb, depth))
                if r == 0:
                    diff["maps"] = max(diff["maps"], float(np.abs(ga[0] - gb[0]).max()))
                    diff["detector"] = max(diff["detector"], max(float((oa[k] - ob[k]).abs().max()) for k in oa))
                    diff["cagepinch"] = max(diff["cagepinch"], max(float((p - q).abs().max()) for p, q in zip(ca, cb)))
                    continue
                for k, v in zip(t, (a, b, b2, c, d, e, f, g)):
                    t[k].append(v)
    med = {k: statistics.median(v) for k, v in t.items()}
    n = len(t["detect (whole)"])
    print(f"\n## Perception in process, one torch thread ({n} timings each, medians)\n")
    print("| part | plain / before ms | served ms | ratio | largest output difference |")
    print("|---|---|---|---|---|")
    for name, a, b, dk in ((f"input maps (frame, height from {ref})", "maps numpy", "maps served", "maps"),
                           ("detector forward (640x480)", "detector plain", "detector served", "detector"),
                           (f"cage-pinch ensemble ({len(cp_served)} x {cagepinch_model.CROP}x{cagepinch_model.CROP})", "cagepinch plain",
                            "cagepinch served", "cagepinch")):
        print(f"| {name} | {med[a]:.2f} | {med[b]:.2f} | {med[a] / med[b]:.2f}x | {diff[dk]:.1e} |")
    print(f"| input maps, height above the fitted table plane | | {med['maps, table plane']:.2f} | | |")
    print(f"| Detector.detect, whole (served) | | {med['detect (whole)']:.2f} | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
