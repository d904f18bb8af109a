"""`python bench/calibration.py --runs 8 --views 12`: how well `sgtm calibrate camera`'s math
recovers the simulated PhoXi over cells and board poses: per run (a cell's rig by world seed,
board poses and noise by seed) the error of world_from_camera (mm, degrees) and of the
intrinsics (px), with the reported gripper poses exact and with 0.1 degree of joint noise.
The renders are those of tests/services/sensing/calib_scene.py."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.sensing import calibration as cal  # noqa: E402
from tests.services.sensing.calib_scene import render_views  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--runs", type=int, default=8)
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--no-distortion", action="store_true")
    a = p.parse_args()
    rows = []
    for run in range(a.runs):
        with tempfile.TemporaryDirectory() as d:
            greys, exact, noisy, T, K_true = render_views(Path(d), n=a.views, seed=run, world_seed=run)
        row = []
        for poses in (exact, noisy):
            r = cal.calibrate(greys, poses, cal.Board(), distortion=not a.no_distortion)
            D = cal.inv(T) @ np.array(r["world_from_camera"])
            dK = np.array([r["fx"], r["fy"], r["cx"], r["cy"]]) - K_true
            row += [1000 * np.linalg.norm(D[:3, 3]), cal.angle_deg(D[:3, :3]), float(np.abs(dK).max())]
        rows.append(row)
        print(f"run {run}: {len(r['images_used'])}/{a.views} views; exact poses {row[0]:.2f} mm {row[1]:.3f} deg; "
              f"joint noise {row[3]:.2f} mm {row[4]:.3f} deg; intrinsics max |error| {row[5]:.2f} px", flush=True)
    R = np.array(rows)
    print(f"joint noise 0.1 deg: world_from_camera median {np.median(R[:, 3]):.2f} mm, max {R[:, 3].max():.2f} mm; "
          f"median {np.median(R[:, 4]):.3f} deg, max {R[:, 4].max():.3f} deg; intrinsics max {R[:, 5].max():.2f} px "
          f"(exact poses: max {R[:, 0].max():.2f} mm, {R[:, 1].max():.3f} deg)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
