"""The frames of `sgtm datagen` folders as the trainers and benches read them (no torch)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np


def load_split(folders: str | list[str]) -> list[dict]:
    """The frames of one or more `sgtm datagen` folders (for example the first data and the
    states met in rollouts, DAgger-style)."""
    out = []
    for folder in [folders] if isinstance(folders, str) else folders:
        root = Path(folder)
        if not (root / "labels.jsonl").exists():
            raise FileNotFoundError(f"{root}: no labels.jsonl (make data with `sgtm datagen`)")
        for line in open(root / "labels.jsonl"):
            s = json.loads(line)
            s["_root"] = str(root)
            out.append(s)
    return out


LEGACY_MM_PER_PX = 2.55  # frames of the first, far-away camera at 640 px width, whose labels record no scale


def sample_mm_per_px(s: dict) -> float:
    """Millimetres per pixel at the table of a datagen frame."""
    return float(s.get("mm_per_px") or LEGACY_MM_PER_PX * 640 / s["width"])


def working_scale_of(samples: list[dict]) -> float | None:
    """The scale the frames were resampled to (services/vision/scale.py), or None for frames of
    the first camera, kept as rendered."""
    from services.vision.scale import WORKING_MM_PER_PX

    return WORKING_MM_PER_PX if samples and all("mm_per_px" in s for s in samples) else None


def read_frame(s: dict) -> tuple[np.ndarray, np.ndarray]:
    rgb = cv2.cvtColor(cv2.imread(str(Path(s["_root"]) / s["image"]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(Path(s["_root"]) / s["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    return rgb, depth
