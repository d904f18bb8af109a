"""The endpoint and knot detector: a CenterNet-style network on one RGB-D frame.

Input: two channels at full resolution, the grey image and the height above the table from
depth (measured from what the weights were trained on: services.nets.HEIGHT_REFS). Output at
stride 4: a centre heatmap per class (endpoint, knot), the box size, and the sub-pixel offset
of the centre. Peaks of the heatmap are boxes; their raw scores are mapped
through a calibration (fitted on held-out data by training) so that a score means the
measured probability that the box is true, and the paper's 99% threshold means something.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

from services.nets import HEIGHT_REFS, UNetLite, frame_maps, weights
from services.vision.scale import WORKING_MM_PER_PX

CLASSES = ("endpoint", "knot")
STRIDE = 4
WEIGHTS = Path(__file__).resolve().parent / "weights" / "detector.safetensors"


@dataclass
class DetectorConfig:
    widths: tuple[int, ...] = (24, 48, 96, 128)  # strides 4, 8, 16, 32 (after the stride-2 stem)
    depths: tuple[int, ...] = ()  # residual blocks per stage; 2 for each stage not given
    stem_ch: int = 12
    dec_ch: int = 24
    max_boxes: int = 20
    height_ref: str = "table"  # weights saved without it were trained on "median" (see HEIGHT_REFS)
    # the scale of the frames it sees: the service resamples to it (services/vision/scale.py);
    # weights saved without it saw frames as they came
    mm_per_px: float | None = WORKING_MM_PER_PX


def frame_input(rgb: np.ndarray, depth: np.ndarray, height_ref: str) -> np.ndarray:
    """2 x H x W float32: grey in about [-1, 3], height above `height_ref` in 5 cm units."""
    grey, height = frame_maps(rgb, depth, height_ref)
    return np.stack([(grey - np.float32(0.25)) / np.float32(0.25), np.clip(height, -1.0, 4.0)]).astype(np.float32)


class CenterNetLite(nn.Module):
    def __init__(self, cfg: DetectorConfig | None = None):
        super().__init__()
        self.cfg = cfg or DetectorConfig()
        self.body = UNetLite(2, self.cfg.widths, out_stride=STRIDE, dec_ch=self.cfg.dec_ch, stem_ch=self.cfg.stem_ch,
                             depths=self.cfg.depths)
        c = self.body.out_channels
        self.heat = nn.Conv2d(c, len(CLASSES), 1)
        self.size = nn.Conv2d(c, 2, 1)  # log box width, height in pixels
        self.offset = nn.Conv2d(c, 2, 1)
        nn.init.constant_(self.heat.bias, -2.19)  # prior 0.1, CenterNet's start

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        f = self.body(x)
        return {"heat": self.heat(f), "size": self.size(f), "offset": self.offset(f)}


@dataclass
class Calibration:
    """Raw peak score -> probability the box is true: isotonic steps fitted on held-out data,
    per class. Identity until fitted."""

    knots: dict[str, list[tuple[float, float]]] = field(default_factory=dict)  # class -> [(raw, p)]
    _arrays: dict = field(default_factory=dict, repr=False, compare=False)  # class -> (pts, xs, ys), made once

    def __call__(self, cls: str, raw: np.ndarray) -> np.ndarray:
        pts = self.knots.get(cls)
        if not pts:
            return raw
        if self._arrays.get(cls, (None,))[0] is not pts:  # thousands of steps: converting them per call cost 0.4 ms
            self._arrays[cls] = (pts, *np.array(pts, float).T)
        _, xs, ys = self._arrays[cls]
        return np.interp(raw, xs, ys)


def decode(out: dict[str, torch.Tensor], calib: Calibration, threshold: float, max_boxes: int = 20
           ) -> list[tuple[str, tuple[float, float, float, float], float]]:
    """Peaks (3x3 local maxima) of the heatmaps of one frame as (class, box, score)."""
    heat = torch.sigmoid(out["heat"][0])
    peaks = (heat == F.max_pool2d(heat[None], 3, 1, 1)[0]) & (heat > 0.01)
    size = out["size"][0].exp()
    off = out["offset"][0]
    boxes = []
    for ci, cls in enumerate(CLASSES):
        ys, xs = torch.nonzero(peaks[ci], as_tuple=True)
        if len(xs) == 0:
            continue
        raw = heat[ci, ys, xs].numpy()
        score = calib(cls, raw)
        for k in np.argsort(-score)[:max_boxes]:
            if score[k] < threshold:
                break
            y, x = int(ys[k]), int(xs[k])
            cu = (x + float(off[0, y, x]) + 0.5) * STRIDE - 0.5
            cv = (y + float(off[1, y, x]) + 0.5) * STRIDE - 0.5
            w, h = float(size[0, y, x]), float(size[1, y, x])
            boxes.append((cls, (cu - w / 2, cv - h / 2, cu + w / 2, cv + h / 2), float(score[k])))
    return boxes


def _with_config(model: CenterNetLite, **changes) -> CenterNetLite:
    """A network of `model`'s config with `changes`, holding all of `model`'s weights (the
    layers the changes add keep their fresh initialisation)."""
    out = CenterNetLite(DetectorConfig(**{**model.cfg.__dict__, **changes}))
    out.load_state_dict(model.state_dict(), strict=False)
    return out


def grown(model: CenterNetLite, width: int) -> CenterNetLite:
    """`model` with one more stage of `width` channels at twice its deepest stride. The new
    stage's lateral starts at zero, so the grown network answers exactly as `model` did until
    training moves it: a warm start for a larger receptive field (a stride-32 stage sees about
    twice as far as the stride-16 one; the loose knots the three-stage detector missed were
    60-80 px boxes). The shipped detector was grown so, from three stages to four."""
    out = _with_config(model, widths=tuple(model.cfg.widths) + (int(width),))
    nn.init.zeros_(out.body.lateral[-1].weight)
    nn.init.zeros_(out.body.lateral[-1].bias)
    return out.train(model.training)


def deepened(model: CenterNetLite, strides: tuple[int, ...]) -> CenterNetLite:
    """`model` with one more residual block at the end of the stage of each of `strides`
    (counted from the input: 4, 8, 16, 32). A new block's last BatchNorm starts at zero, so it
    passes its input through unchanged (the input is a ReLU's output) and the deepened network
    answers exactly as `model` did until training moves it: more capacity where the context of
    a whole knot is seen, at little cost (those stages have 1/16 and 1/64 of the pixels of the
    stride-4 one)."""
    body = model.body
    depths = [len(st) for st in body.stages]
    for s in strides:
        if s not in body.strides:
            raise ValueError(f"no stage at stride {s} (the stages are at strides {body.strides})")
        depths[body.strides.index(s)] += 1
    out = _with_config(model, depths=tuple(depths))
    for old, stage in zip(body.stages, out.body.stages):
        for new in list(stage)[len(old):]:
            nn.init.zeros_(new.b[1].weight)
            nn.init.zeros_(new.b[1].bias)
    return out.train(model.training)


def save(model: CenterNetLite, calib: Calibration, path: Path, meta: dict) -> None:
    weights.save(path, "detector", model.state_dict(), {"config": model.cfg.__dict__, "calibration": calib.knots, "meta": meta})


def load(path: Path = WEIGHTS) -> tuple[CenterNetLite, Calibration, dict]:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no detector weights (train them with `sgtm train detection`)")
    tensors, f = weights.load(path, "detector")
    return build(f["config"], tensors, f["calibration"], f["meta"], path)


def build(config: dict, state_dict: dict, calibration: dict, meta: dict, path: Path | str = "weights"
          ) -> tuple[CenterNetLite, Calibration, dict]:
    """The detector a weight file's fields make (what `load` returns; the conversion of the
    earlier torch files too)."""
    cfg = DetectorConfig(**{"height_ref": "median", "mm_per_px": None} | {k: tuple(v) if isinstance(v, list) else v
                                                       for k, v in config.items()})
    if cfg.height_ref not in HEIGHT_REFS:
        raise ValueError(f"{path}: unknown height reference {cfg.height_ref!r}")
    model = CenterNetLite(cfg)
    model.load_state_dict(state_dict)
    model.eval()
    calib = Calibration({k: [tuple(p) for p in v] for k, v in calibration.items()})
    return model, calib, meta
