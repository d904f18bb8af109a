"""The cage-pinch network: an ensemble of fully convolutional networks on a knot crop.

Input, a square crop around the knot box resized to CROP x CROP, three channels: intensity,
height above the table (from depth), and a Gaussian heatmap of the trace's incoming segment
(which breaks the symmetry between the cage and the pinch point). Output: a cage and a pinch
heatmap (sigmoid). The ensemble is combined by the pixelwise minimum (the paper's worst case);
the argmax of each gives the point; max(cage) x max(pinch) below kappa is NETWORK_UNCERTAIN.

The paper uses a ResNet-34 FCN (21 M parameters); this is a residual U-Net of about 0.5 M
parameters, which runs three times (the ensemble) well inside the latency budget on one CPU
thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from services.nets import HEIGHT_REFS, UNetLite, channels_last, for_inference, frame_maps, weights
from services.vision.scale import WORKING_MM_PER_PX

CROP = 96
TAIL_SIGMA_PX = 2.0  # the incoming segment's Gaussian, in crop pixels
WEIGHTS = Path(__file__).resolve().parent / "weights" / "cagepinch.safetensors"
PAPER_KAPPA = 0.35
MIN_CROP_MM = 100.0  # the smallest crop, at the table: 40 px of the 2.55 mm frames it was first trained on


@dataclass
class CropGeometry:
    """Where a crop sits in the frame: crop pixel = (frame pixel - origin) * scale."""

    x0: float
    y0: float
    size: float  # side of the square in frame pixels

    @property
    def scale(self) -> float:
        return CROP / self.size

    def to_crop(self, uv) -> np.ndarray:
        return (np.asarray(uv, float) - [self.x0, self.y0]) * self.scale

    def to_frame(self, uv) -> np.ndarray:
        return np.asarray(uv, float) / self.scale + [self.x0, self.y0]


def min_crop_px(mm_per_px: float | None) -> float:
    """The smallest crop side in pixels of frames at `mm_per_px` (None: the first weights' 40 px)."""
    return 40.0 if mm_per_px is None else MIN_CROP_MM / mm_per_px


def crop_geometry(box, pad: float = 0.15, min_size: float = 40.0) -> CropGeometry:
    x0, y0, x1, y1 = box
    side = max(x1 - x0, y1 - y0, min_size) * (1 + 2 * pad)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return CropGeometry(cx - side / 2, cy - side / 2, side)


def crop_from_maps(grey: np.ndarray, height: np.ndarray, g: CropGeometry, tail_px, origin=(0.0, 0.0)) -> np.ndarray:
    """The network input for crop `g` from maps whose pixel (0, 0) is frame pixel `origin`
    (a window of the frame, so training can keep small windows in memory)."""
    ox, oy = origin
    A = np.array([[g.scale, 0, -(g.x0 - ox) * g.scale], [0, g.scale, -(g.y0 - oy) * g.scale]], np.float32)
    grey_c = cv2.warpAffine(grey, A, (CROP, CROP), flags=cv2.INTER_AREA, borderValue=float(np.median(grey)))
    height_c = cv2.warpAffine(height, A, (CROP, CROP), flags=cv2.INTER_NEAREST, borderValue=0.0)
    tail = np.zeros((CROP, CROP), np.float32)
    pts = g.to_crop(tail_px) if len(tail_px) else np.zeros((0, 2))
    if len(pts) >= 2:
        cv2.polylines(tail, [np.round(pts * 4).astype(np.int32)], False, 1.0, 1, cv2.LINE_AA, shift=2)
    elif len(pts) == 1:
        cv2.circle(tail, tuple(int(round(c)) for c in pts[0]), 1, 1.0, -1)
    tail = cv2.GaussianBlur(tail, (0, 0), TAIL_SIGMA_PX)
    tail /= max(float(tail.max()), 1e-6)
    return np.stack([(grey_c - 0.25) / 0.25, np.clip(height_c, -1, 4), tail]).astype(np.float32)


def crop_input(rgb: np.ndarray, depth: np.ndarray, g: CropGeometry, tail_px, height_ref: str,
               median_depth: float | None = None) -> np.ndarray:
    """3 x CROP x CROP float32: intensity, height above `height_ref` (services.nets.HEIGHT_REFS),
    the trace tail's heatmap. Of a window of the frame, give the frame's `median_depth`."""
    grey, height = frame_maps(rgb, depth, height_ref, median_depth)
    return crop_from_maps(grey, height, g, tail_px)


class CagePinchFCN(nn.Module):
    def __init__(self, widths=(16, 32, 64, 96), dec_ch: int = 24):
        super().__init__()
        self.widths, self.dec_ch = tuple(widths), dec_ch
        self.body = UNetLite(3, self.widths, out_stride=1, dec_ch=dec_ch)
        self.head = nn.Conv2d(dec_ch, 2, 1)  # cage, pinch logits

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(x))


@dataclass
class EnsembleOutput:
    cage: tuple[float, float]  # crop pixels
    pinch: tuple[float, float]
    cage_score: float
    pinch_score: float
    heatmaps: np.ndarray  # 2 x CROP x CROP, the pixelwise minimum over the ensemble


class Ensemble:
    def __init__(self, members: list[CagePinchFCN], kappa: float = PAPER_KAPPA, meta: dict | None = None,
                 height_ref: str = "table", mm_per_px: float | None = WORKING_MM_PER_PX):
        self.members = members
        self.kappa = kappa
        self.meta = meta or {}
        self.height_ref = height_ref  # what the members were trained on (crop_input's height_ref)
        self.mm_per_px = mm_per_px  # the scale of the frames they were trained on (None: as they came)

    @torch.inference_mode()
    def __call__(self, x: np.ndarray, members: int | None = None) -> EnsembleOutput:
        t = channels_last(x)
        maps = [torch.sigmoid(m(t))[0] for m in self.members[: members or len(self.members)]]
        h = torch.stack(maps).min(0).values.numpy()  # the worst case over the ensemble
        pts, scores = [], []
        for c in range(2):
            iy, ix = np.unravel_index(int(np.argmax(h[c])), h[c].shape)
            pts.append((float(ix), float(iy)))
            scores.append(float(h[c, iy, ix]))
        return EnsembleOutput(pts[0], pts[1], scores[0], scores[1], h)


def save(members: list[CagePinchFCN], path: Path, kappa: float, meta: dict, height_ref: str,
         mm_per_px: float | None = WORKING_MM_PER_PX) -> None:
    tensors = {f"members.{i}.{k}": v for i, m in enumerate(members) for k, v in m.state_dict().items()}
    weights.save(path, "cagepinch", tensors, {"widths": members[0].widths, "dec_ch": members[0].dec_ch, "kappa": kappa,
                                              "height_ref": height_ref, "mm_per_px": mm_per_px, "members": len(members),
                                              "meta": meta})


def load(path: Path = WEIGHTS, trainable: bool = False) -> Ensemble:
    """The ensemble as served (BatchNorm folded, channels-last), or with `trainable` as it
    was trained, to be trained on (`sgtm train cagepinch --init`)."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: no cage-pinch weights (train them with `sgtm train cagepinch`)")
    tensors, f = weights.load(path, "cagepinch")
    members = [{k.split(".", 2)[2]: v for k, v in tensors.items() if k.startswith(f"members.{i}.")} for i in range(f["members"])]
    ens = build(f, members, path)
    if not trainable:
        ens.members = [for_inference(m) for m in ens.members]
    return ens


def build(fields: dict, members: list[dict], path: Path | str = "weights") -> Ensemble:
    """The ensemble (members as trained) that a weight file's fields and member state dicts
    make (what `load` serves; the conversion of the earlier torch files too)."""
    nets = []
    for sd in members:
        m = CagePinchFCN(tuple(fields["widths"]), fields["dec_ch"])
        m.load_state_dict(sd)
        nets.append(m)
    height_ref = fields.get("height_ref", "median")  # weights saved without it were trained so
    if height_ref not in HEIGHT_REFS:
        raise ValueError(f"{path}: unknown height reference {height_ref!r}")
    return Ensemble(nets, float(fields["kappa"]), fields.get("meta", {}), height_ref, fields.get("mm_per_px"))
