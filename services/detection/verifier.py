"""The knot verifier: a second look at each knot box the detector proposes.

The detector's false knots on held-out frames are mostly loops and double loops of cable over
crossings that tie nothing; only the over/under at those crossings tells them from a knot,
and the detector, whose heatmap loss weighs one pixel of a box like any other, scores them
0.4-0.8 like the loose knots it is unsure of. The verifier sees only the box: a crop of the
grey image and of the height above the table, scaled so that the box fills it, together
with the detector's raw score. It is trained on the detector's own proposals (hard
negatives), and its output is calibrated on held-out frames into the knot box's score.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from services.detection.model import Calibration
from services.nets import ConvBN, channels_last, for_inference, weights

WEIGHTS = Path(__file__).resolve().parent / "weights" / "knot_verifier.safetensors"
CROP = 64  # crop side in pixels, after scaling
MARGIN = 1.4  # crop side / the box's longer side
MIN_SIDE_PX = 32.0  # at 640 px width: small boxes are seen with some cable around them


@dataclass
class VerifierConfig:
    widths: tuple[int, ...] = (16, 32, 64)


def table_values(x: np.ndarray) -> tuple[float, ...]:
    """Each channel's value on the bare table (its median), to fill crops beyond the frame."""
    return tuple(float(np.median(ch[::4, ::4])) for ch in x)


def crop_of(x: np.ndarray, box: tuple[float, float, float, float], fill: tuple[float, ...], scale: float = 1.0,
            shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """C x CROP x CROP: the square around `box` of `x` (the detector's C x H x W input),
    side MARGIN times the box's longer side; beyond the frame, `fill` (the table)."""
    c, h, w = x.shape
    bw, bh = box[2] - box[0], box[3] - box[1]
    side = max(MARGIN * max(bw, bh), MIN_SIDE_PX * w / 640) * scale
    cu = (box[0] + box[2]) / 2 + shift[0] * side
    cv_ = (box[1] + box[3]) / 2 + shift[1] * side
    k = CROP / side
    # the window the crop reads (and a little more, for the blur), cut out first: cheap
    pad = side / 2 + 4
    x0, y0 = max(0, int(cu - pad)), max(0, int(cv_ - pad))
    x1, y1 = min(w, int(cu + pad) + 2), min(h, int(cv_ + pad) + 2)
    M = np.array([[k, 0, CROP / 2 - k * (cu - x0)], [0, k, CROP / 2 - k * (cv_ - y0)]], np.float32)
    out = []
    for ch, v in zip(x, fill):
        src = np.ascontiguousarray(ch[y0:y1, x0:x1]) if x1 > x0 and y1 > y0 else np.full((2, 2), v, np.float32)
        # downscaling by a warp samples, and would drop a 3 px cable: blur to the new pixel size first
        src = cv2.GaussianBlur(src, (0, 0), 0.5 / k) if k < 0.8 else src
        out.append(cv2.warpAffine(src, M, (CROP, CROP), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                  borderValue=v))
    return np.stack(out).astype(np.float32)


class KnotVerifier(nn.Module):
    """Convolutions to a pooled feature, joined by the detector's raw score, to one logit."""

    def __init__(self, cfg: VerifierConfig | None = None, in_ch: int = 2):
        super().__init__()
        self.cfg = cfg or VerifierConfig()
        w0 = self.cfg.widths[0]
        layers, c = [ConvBN(in_ch, w0, 3, 2)], w0  # stride 2 at once: the crop's cable is ~2 px wide, still seen
        for i, wd in enumerate(self.cfg.widths):
            layers += [ConvBN(c, wd), ConvBN(wd, wd)] + ([nn.MaxPool2d(2)] if i < len(self.cfg.widths) - 1 else [])
            c = wd
        self.body = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(2 * c + 1, 64), nn.ReLU(inplace=True), nn.Linear(64, 1))

    def forward(self, crops: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        f = self.body(crops)
        f = torch.cat([f.mean((2, 3)), f.amax((2, 3)), torch.logit(raw.clamp(1e-3, 1 - 1e-3))[:, None]], 1)
        return self.head(f)[:, 0]


class Verifier:
    """A loaded verifier: scores knot boxes of one frame as calibrated probabilities."""

    def __init__(self, path: Path = WEIGHTS):
        if not path.exists():
            raise FileNotFoundError(f"{path}: no knot verifier weights (train them with `sgtm train verifier`)")
        tensors, f = weights.load(path, "knot_verifier")
        net, calibration, self.meta = build(f["config"], tensors, f["calibration"], f["meta"])
        self.net = for_inference(net)
        self.calib = Calibration({"knot": calibration})
        # it crops the detector's input, so it serves only a detector of the same height channel;
        # verifiers saved without it were trained beside detectors of "median"
        self.height_ref = self.meta.get("height_ref", "median")
        # and of the same scale; verifiers saved without it were trained beside the first camera's, on frames as they came
        self.mm_per_px = self.meta.get("mm_per_px")

    @torch.inference_mode()
    def probabilities(self, x: np.ndarray, boxes: list, raw: list[float]) -> np.ndarray:
        """Uncalibrated P(knot) of each box (the verifier's sigmoid)."""
        if not boxes:
            return np.zeros(0)
        fill = table_values(x)
        crops = channels_last(np.stack([crop_of(x, b, fill) for b in boxes]))
        return torch.sigmoid(self.net(crops, torch.tensor(raw, dtype=torch.float32))).numpy().astype(np.float64)

    def scores(self, x: np.ndarray, boxes: list, raw: list[float]) -> np.ndarray:
        return self.calib("knot", self.probabilities(x, boxes, raw))


def build(config: dict, state_dict: dict, calibration: list, meta: dict) -> tuple[KnotVerifier, list[tuple[float, float]], dict]:
    """The verifier (as trained, not folded for serving) a weight file's fields make."""
    net = KnotVerifier(VerifierConfig(**{k: tuple(v) for k, v in config.items()}))
    net.load_state_dict(state_dict)
    return net.eval(), [tuple(p) for p in calibration], meta


def save(net: KnotVerifier, calibration: list[tuple[float, float]], path: Path, meta: dict) -> None:
    weights.save(path, "knot_verifier", net.state_dict(), {"config": net.cfg.__dict__, "calibration": calibration, "meta": meta})
