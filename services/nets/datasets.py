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


def knot_boxes_of(samples: list[dict]) -> str:
    """What the frames' knot boxes are drawn round (services/world/truth.py KNOT_BOXES): "arc"
    for frames labelled before there was a choice. ValueError for frames of both kinds: a
    network learns one (`sgtm datagen --relabel DIR --knot-boxes KIND` makes a folder one)."""
    kinds = sorted({s.get("knot_boxes", "arc") for s in samples})
    if len(kinds) > 1:
        folders = sorted({s.get("_root", "?") for s in samples if s.get("knot_boxes", "arc") != kinds[0]})
        raise ValueError(f"frames with knot boxes round {' and round '.join(kinds)} (those of {', '.join(folders)} "
                         f"are not {kinds[0]}): relabel them alike with `sgtm datagen --relabel DIR --knot-boxes KIND`")
    return kinds[0] if kinds else "arc"


LEGACY_MM_PER_PX = 2.55  # frames of the first, far-away camera at 640 px width, whose labels record no scale


def sample_mm_per_px(s: dict) -> float:
    """Millimetres per pixel at the table of a datagen frame."""
    return float(s.get("mm_per_px") or LEGACY_MM_PER_PX * 640 / s["width"])


def working_scale_of(samples: list[dict]) -> float | None:
    """The scale the frames were resampled to (services/vision/scale.py, or `at_scale`), or
    None for frames of the first camera, kept as rendered."""
    from services.vision.scale import WORKING_MM_PER_PX

    if not samples or not all("mm_per_px" in s for s in samples):
        return None
    return samples[0].get("_scale", WORKING_MM_PER_PX)


def read_frame(s: dict) -> tuple[np.ndarray, np.ndarray]:
    rgb = cv2.cvtColor(cv2.imread(str(Path(s["_root"]) / s["image"]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(Path(s["_root"]) / s["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    if "_resample" in s:  # a frame of `at_scale`: resampled as the services resample theirs
        from services.vision.scale import working

        w = working(rgb, depth, 1.0, s=s["_resample"])
        rgb, depth = w.rgb, w.depth
    return rgb, depth


def at_scale(samples: list[dict], mm_per_px: float) -> list[dict]:
    """The frames as they are seen at the coarser scale `mm_per_px` (a detector that works
    there): each one's pixel labels restated at that scale and its frame resampled when read
    (`read_frame`). Frames already as coarse are kept as they are (nothing is upsampled)."""
    from services.vision.scale import scaled_intrinsics, scaled_uv

    out = []
    for s in samples:
        f = sample_mm_per_px(s) / mm_per_px
        if f > 0.98:
            out.append(dict(s, _scale=mm_per_px))
            continue
        w, h = max(1, int(round(s["width"] * f))), max(1, int(round(s["height"] * f)))
        f = w / s["width"]  # as `working` rounds it
        t = dict(s, _resample=f, _scale=mm_per_px, width=w, height=h, mm_per_px=round(sample_mm_per_px(s) / f, 4))
        t["endpoints"] = [dict(e, px=scaled_uv(e["px"], f).tolist(), box=scaled_uv(e["box"], f).tolist())
                          for e in s["endpoints"]]
        t["knots"] = [dict(k, box=scaled_uv(k["box"], f).tolist(),
                           **{key: scaled_uv(k[key], f).tolist() for key in ("cage_px", "pinch_px") if k.get(key) is not None})
                      for k in s["knots"]]
        if "centerline" in s:
            t["centerline"] = scaled_uv(s["centerline"], f).tolist()
        if "crossings" in s:
            t["crossings"] = [[i, j, scaled_uv(uv, f).tolist()] for i, j, uv in s["crossings"]]
        if "intrinsics" in s:
            t["intrinsics"] = scaled_intrinsics(*s["intrinsics"], f)
        out.append(t)
    return out
