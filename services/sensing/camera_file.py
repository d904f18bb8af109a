"""The camera file a source reads: `camera.json` of source files, or what `sgtm calibrate camera`
writes ({"fx", "fy", "cx", "cy", "world_from_camera": 4x4, and optionally "width", "height",
"dist"}). One reader, so every source takes the same keys (services/sensing/calibration.py
makes the file)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Calibration:
    K: tuple[float, float, float, float] | None  # fx, fy, cx, cy in pixels; None when the file has none
    world_from_camera: np.ndarray  # 4 x 4 (identity when the file has none)
    size: tuple[int, int] | None = None  # (width, height) the intrinsics are for, when the file says

    def intrinsics_for(self, width: int, height: int) -> tuple[float, float, float, float]:
        """The file's intrinsics for a frame of this size: scaled when the file was made at
        another size of the same sensor (a PhoXi at full 2064x1544 or half 1032x772 size)."""
        if self.K is None:
            raise ValueError("the calibration file has no intrinsics (fx, fy, cx, cy) and the camera gives none")
        fx, fy, cx, cy = self.K
        if self.size is None or self.size == (width, height):
            return self.K
        sx, sy = width / self.size[0], height / self.size[1]
        return fx * sx, fy * sy, cx * sx, cy * sy


def read_calibration(path: str | Path, need_intrinsics: bool = True) -> Calibration:
    p = Path(path)
    if not p.exists():
        raise SystemExit(f"{p}: missing (fx, fy, cx, cy, world_from_camera)")
    try:
        c = json.loads(p.read_text())
        K = tuple(float(c[k]) for k in ("fx", "fy", "cx", "cy")) if all(k in c for k in ("fx", "fy", "cx", "cy")) else None
        pose = np.asarray(c.get("world_from_camera", np.eye(4)), float)
        size = (int(c["width"]), int(c["height"])) if "width" in c and "height" in c else None
    except (ValueError, TypeError, KeyError) as e:
        raise SystemExit(f"{p}: not a calibration file ({e})") from None
    if pose.shape != (4, 4):
        raise SystemExit(f"{p}: world_from_camera must be 4 x 4, not {pose.shape}")
    if need_intrinsics and K is None:
        raise SystemExit(f"{p}: needs fx, fy, cx, cy")
    return Calibration(K, pose, size)
