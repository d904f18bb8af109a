"""Network backbones shared by the perception services (library, plain torch).

A small residual encoder with a light top-down decoder (an FPN-like U-Net), chosen to run a
640x480 frame in tens of milliseconds on one CPU thread. Detection reads its output at
stride 4; the cage-pinch FCN at stride 1 on a knot crop.
"""

from __future__ import annotations

import copy
import os

import cv2
import numpy as np
import torch
from torch import nn
import torch.nn.functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval

from services.vision.table import HEIGHT_REFS, table_plane_depth


def set_threads(n: int | None = None) -> int:
    """One torch thread per service by default: two busy torch processes on 2 cores with
    2 threads each slow each other many times over (SIM-NOTES). $SGTM_TORCH_THREADS overrides."""
    n = n or int(os.environ.get("SGTM_TORCH_THREADS", "1"))
    torch.set_num_threads(n)
    return n


class ConvBN(nn.Sequential):
    def __init__(self, cin: int, cout: int, k: int = 3, stride: int = 1):
        super().__init__(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.a = ConvBN(cin, cout, 3, stride)
        self.b = nn.Sequential(nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))
        self.skip = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
                     if stride != 1 or cin != cout else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.b(self.a(x)) + self.skip(x))


class UNetLite(nn.Module):
    """An optional stem convolution (stride 2), then residual stages that each halve the
    resolution, then a decoder that adds each stage's lateral back up to `out_stride`
    (1 = the input resolution, with one more refinement at full size)."""

    def __init__(self, in_ch: int, widths: tuple[int, ...] = (16, 32, 64, 96), out_stride: int = 4,
                 dec_ch: int = 32, stem_ch: int = 0, depths: tuple[int, ...] = ()):
        super().__init__()
        self.out_stride = out_stride
        self.stem = ConvBN(in_ch, stem_ch, 3, 2) if stem_ch else None
        c, stride = (stem_ch, 2) if stem_ch else (in_ch, 1)
        self.stages = nn.ModuleList()
        self.strides = []
        depths = tuple(depths) + (2,) * (len(widths) - len(depths))  # residual blocks per stage, 2 unless given
        for w, d in zip(widths, depths):
            self.stages.append(nn.Sequential(ResBlock(c, w, 2), *(ResBlock(w, w) for _ in range(d - 1))))
            stride *= 2
            self.strides.append(stride)
            c = w
        if out_stride > 1 and out_stride not in self.strides:
            raise ValueError(f"out_stride {out_stride} is not one of the stage strides {self.strides}")
        self.lateral = nn.ModuleList(nn.Conv2d(w, dec_ch, 1) for w in widths)
        self.smooth = ConvBN(dec_ch, dec_ch)
        self.full_res = None
        if out_stride == 1:  # one more step up to the input resolution
            self.full_res = nn.Sequential(ConvBN(dec_ch + in_ch, dec_ch), ConvBN(dec_ch, dec_ch))
        self.out_channels = dec_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.stem(x) if self.stem is not None else x
        feats = []
        for st in self.stages:
            h = st(h)
            feats.append(h)
        # top-down: deepest first, upsample and add the lateral of each shallower stage
        last = self.strides.index(self.out_stride) if self.out_stride > 1 else 0
        y = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, last - 1, -1):
            y = F.interpolate(y, size=feats[i].shape[-2:], mode="nearest") + self.lateral[i](feats[i])
        y = self.smooth(y)
        if self.full_res is not None:
            y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
            y = self.full_res(torch.cat([y, x], 1))
        return y


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


_GREY = np.full((1, 3), 1.0 / (3 * 255.0), np.float32)


def frame_maps(rgb: np.ndarray, depth: np.ndarray, height_ref: str,
               median_depth: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The frame's intensity (the mean of its channels, 0..1) and height above `height_ref`
    (see HEIGHT_REFS; in 5 cm units, 0 where depth is unknown), both float32. cv2 averages the
    channels about 10x faster than numpy's mean over the last axis. Maps of a window of a
    frame take the whole frame's `median_depth` ("median" is the frame's, not the window's)."""
    if height_ref not in HEIGHT_REFS:
        raise ValueError(f"height_ref is one of {HEIGHT_REFS}, not {height_ref!r}")
    grey = cv2.transform(rgb.astype(np.float32), _GREY)
    valid = depth > 0
    ref = table_plane_depth(grey, depth) if height_ref == "table" else None
    if ref is None and median_depth is not None:
        ref = np.float32(median_depth)
    if ref is None:  # "median", or too little cable to fit the table by
        ref = np.float32(np.median(depth[valid])) if valid.any() else np.float32(0.0)
    height = np.where(valid, (ref - depth) / np.float32(0.05), np.float32(0.0)).astype(np.float32)
    return grey, height


def for_inference(model: nn.Module) -> nn.Module:
    """An eval-mode copy for serving: every BatchNorm folded into the convolution before it and
    the weights in channels-last order; faster on one CPU thread (bench/perception_speed.py
    measures it), outputs equal to about 1e-5. Feed it `channels_last(x)`."""
    model = copy.deepcopy(model).eval()
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        names = list(seq._modules)
        for a, b in zip(names, names[1:]):
            conv, bn = seq._modules[a], seq._modules[b]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                seq._modules[a], seq._modules[b] = fuse_conv_bn_eval(conv, bn), nn.Identity()
    return model.to(memory_format=torch.channels_last)


def channels_last(x: np.ndarray) -> torch.Tensor:
    """A C x H x W (or N x C x H x W) float32 array as a batch in channels-last order."""
    t = torch.from_numpy(x)
    return (t[None] if t.ndim == 3 else t).contiguous(memory_format=torch.channels_last)
