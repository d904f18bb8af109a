"""The simulated PhoXi against the real one: renders held-out states with the simulated camera
and prints, beside the figures measured on a real frame of the paper's cell
(../shared/REAL-CELL-NOTES.md) and a tolerance each, what the simulated frames show.

    MUJOCO_GL=egl python bench/camera_match.py [--states 12] [--first-seed 1000000] [--pictures docs/pictures/phoxi]

Each state is a world seed's initial state (tiers 1-3 in turn), rendered once by the camera of
that seed's cell; every figure is the median over the frames. `--pictures DIR` also writes a
few frames (intensity, and depth as a picture, black where there is none).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from services.world import phoxi  # noqa: E402
from sgtm.seeds import EVAL_SEED_START  # noqa: E402

# figure -> (the real frame's, tolerance, what it is)
REAL = {
    "mm_per_px": (0.9, 0.1, "mm per pixel at the table"),
    "table_distance_m": (1.015, 0.06, "table plane's distance from the camera, m (0.96-1.07)"),
    "tilt_mm_per_col": (0.14, 0.05, "depth change per pixel column on the table, mm (an ~8 degree tilt)"),
    "cable_width_px": (8.0, 2.0, "cable width, px (6-10)"),
    "no_depth_share": (0.42, 0.06, "share of pixels without depth"),
    "cable_depth_share": (0.67, 0.08, "share of cable pixels with depth"),
    "foam_scatter_mm": (3.7, 1.0, "foam depth scatter about a fitted plane, mm (std)"),
    "foam_grey": (64.0, 12.0, "foam intensity, median of 255"),
    "cable_grey": (220.0, 25.0, "cable intensity, 95th percentile of its pixels"),
    "robot_rows": (0.12, 0.04, "share of rows at the bottom the robot fills"),
}


def figures(f) -> dict[str, float]:
    """The REAL figures of one simulated frame (the camera's classes tell foam, cable, robot)."""
    grey, depth, cls = f.rgb[..., 0].astype(float), f.depth, f.classes
    fx = f.intrinsics[0]
    h, w = depth.shape
    foam = (cls == phoxi.FOAM) & (depth > 0)
    cable = (cls == phoxi.CABLE)
    vs, us = np.nonzero(foam)
    A = np.column_stack([us, vs, np.ones(len(us))])
    coef, *_ = np.linalg.lstsq(A, depth[vs, us].astype(float), rcond=None)
    resid = depth[vs, us] - A @ coef
    dist = float(np.median(depth[foam]))
    robot_rows = np.nonzero((cls == phoxi.ROBOT).any(1))[0]
    import cv2

    # the cable's width: twice its distance transform's value along its middle (a ridge)
    dt = cv2.distanceTransform(cable.astype(np.uint8), cv2.DIST_L2, 5)
    ridge = cable & (dt >= cv2.dilate(dt, np.ones((3, 3), np.uint8)) - 1e-6) & (dt > 1)
    return {
        "mm_per_px": 1000 * dist / fx,
        "table_distance_m": dist,
        "tilt_mm_per_col": 1000 * abs(float(coef[0])),
        "cable_width_px": float(2 * np.median(dt[ridge])) if ridge.any() else 0.0,
        "no_depth_share": float((depth == 0).mean()),
        "cable_depth_share": float((depth[cable] > 0).mean()) if cable.any() else 0.0,
        "foam_scatter_mm": 1000 * float(np.std(resid)),
        "foam_grey": float(np.median(grey[cls == phoxi.FOAM])),
        "cable_grey": float(np.percentile(grey[cable], 95)) if cable.any() else 0.0,
        "robot_rows": float((h - robot_rows.min()) / h) if len(robot_rows) else 0.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=12)
    ap.add_argument("--first-seed", type=int, default=EVAL_SEED_START)
    ap.add_argument("--pictures", default=None, metavar="DIR", help="write the first frames here as PNG")
    ap.add_argument("--n-pictures", type=int, default=3)
    a = ap.parse_args()
    if a.first_seed < EVAL_SEED_START:
        print(f"benchmarks use world seeds from {EVAL_SEED_START:,} up", file=sys.stderr)
        return 2
    import cv2

    from services.world.camera import Camera
    from services.world.world import World

    world = World()
    cam = Camera(world, kind="phoxi")
    rows = []
    for i in range(a.states):
        seed = a.first_seed + i
        world.reset(i % 3 + 1, seed)
        f = cam.render(seed=seed, world_seed=seed)
        rows.append(figures(f))
        if a.pictures and i < a.n_pictures:
            out = Path(a.pictures)
            out.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(out / f"phoxi_{seed}_intensity.png"), f.rgb[..., 0])
            d = f.depth
            vis = np.where(d > 0, 40 + 215 * np.clip((1.1 - d) / 0.25, 0, 1), 0).astype(np.uint8)
            cv2.imwrite(str(out / f"phoxi_{seed}_depth.png"), vis)
    cam.close()
    print(f"| figure ({a.states} states from seed {a.first_seed}) | simulated (median) | real | tolerance | within |")
    print("|---|---|---|---|---|")
    bad = 0
    for k, (real, tol, what) in REAL.items():
        v = statistics.median(r[k] for r in rows)
        ok = abs(v - real) <= tol
        bad += not ok
        print(f"| {what} | {v:.3f} | {real:g} | ±{tol:g} | {'yes' if ok else '**no**'} |")
    print(f"\n{len(REAL) - bad} of {len(REAL)} figures within their tolerance")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
