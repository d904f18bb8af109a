"""How far the calibrated camera pose a simulated cell's frames carry puts a grasp from where
the camera saw it: for each world seed's rig (services/world/phoxi.py, the true pose off the
nominal one, the reported pose off the true one by a hand-eye calibration's error), points on
the table across the view are seen by the true camera and placed back with the reported pose;
prints the table-plane error (mm) over seeds, beside the pinch's grasp tolerance.

    MUJOCO_GL=egl python bench/pose_error.py [--seeds 40] [--first-seed 1000000] [--per-seed]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from services.world import phoxi  # noqa: E402
from services.world.camera import Camera  # noqa: E402
from services.world.world import GRASP_TOLERANCE, World  # noqa: E402

XS, YS = np.linspace(-0.45, 0.40, 6), np.linspace(-0.05, 0.45, 5)  # across the PhoXi's view of the table


def table_errors_mm(nominal: np.ndarray, world_seed: int) -> np.ndarray:
    """The table-plane error (mm) at each of the view's points for the cell of `world_seed`."""
    r = phoxi.rig(world_seed)
    true = nominal @ r.true_from_nominal
    placed_from_seen = (true @ r.reported_from_true) @ np.linalg.inv(true)
    p = np.array([[x, y, 0.0035, 1.0] for x in XS for y in YS])
    return np.linalg.norm((p @ placed_from_seen.T - p)[:, :2], axis=1) * 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=1_000_000)
    ap.add_argument("--per-seed", action="store_true", help="a row per seed too")
    a = ap.parse_args()
    cam = Camera(World(), kind="phoxi")
    try:
        nominal = cam.nominal.copy()
    finally:
        cam.close()
    per = {s: table_errors_mm(nominal, s) for s in range(a.first_seed, a.first_seed + a.seeds)}
    med = np.array([np.median(e) for e in per.values()])
    worst = max(float(e.max()) for e in per.values())
    tol = GRASP_TOLERANCE * 1000
    print(f"\n## Grasp error at the table from the calibrated pose, {a.seeds} seeds from {a.first_seed}\n")
    print("| per-seed median, median over seeds (mm) | 90th percentile (mm) | max at any point (mm) "
          f"| seeds with median over the {tol:.0f} mm grasp tolerance |")
    print("|---|---|---|---|")
    print(f"| {np.median(med):.1f} | {np.percentile(med, 90):.1f} | {worst:.1f} | {int((med > tol).sum())} of {a.seeds} |")
    if a.per_seed:
        print("\n| seed | median (mm) | max (mm) |\n|---|---|---|")
        for s, e in per.items():
            print(f"| {s} | {np.median(e):.1f} | {e.max():.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
