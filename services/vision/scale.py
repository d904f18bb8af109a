"""Scale from the camera: metres per pixel from a frame's own depth and focal length (a pinhole
camera), and the resampling that gives every camera, at any distance, the same scale in the
networks and the tracer (WORKING_MM_PER_PX, or the scale a network's weights record: the
detector's is coarser).

A perception service resamples its request's frame (or only the window it needs,
`working_window`) to its scale, works there, and replies in the request frame's pixels
(`to_frame`). A frame already as coarse is used as it is (nothing is ever upsampled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WORKING_MM_PER_PX = 1.5  # a 1032 x 772 PhoXi frame at 1 m (0.92 mm per pixel) becomes about 633 x 473


def metres_per_pixel(depth: np.ndarray, fx: float) -> np.ndarray:
    """H x W metres per pixel on the cable from a depth map (pinhole: depth / fx); pixels
    without depth take the median depth."""
    valid = depth > 0
    fill = float(np.median(depth[valid])) if valid.any() else 1.0
    return np.where(valid, depth, fill).astype(np.float32) / float(fx)


def table_mm_per_pixel(depth: np.ndarray, fx: float) -> float:
    """Millimetres per pixel at the table: the median depth of the frame's middle (the table
    fills it; the floor or the robot may fill the margins) over the focal length."""
    h, w = depth.shape
    mid = depth[h // 4: 3 * h // 4, w // 4: 3 * w // 4]
    valid = mid[mid > 0]
    return 1000.0 * (float(np.median(valid)) if len(valid) else 1.0) / float(fx)


def scaled_uv(uv, s: float) -> np.ndarray:
    """Pixel coordinates (..., 2, or any flat run of them) in a frame resampled by `s`: pixel
    centres map to centres."""
    return (np.asarray(uv, float) + 0.5) * s - 0.5


def scaled_intrinsics(fx: float, fy: float, cx: float, cy: float, s: float) -> list[float]:
    """The pinhole intrinsics of a frame resampled by `s`."""
    return [float(fx * s), float(fy * s), *(float(c) for c in scaled_uv([cx, cy], s))]


@dataclass(frozen=True)
class Working:
    """A frame (or a window of it whose first pixel is frame pixel `origin`) at the working
    scale: `s` working pixels per frame pixel (<= 1)."""

    rgb: np.ndarray
    depth: np.ndarray
    fx: float
    s: float
    origin: tuple[float, float] = (0.0, 0.0)

    def to_frame(self, uv) -> np.ndarray:
        """Working pixels (..., 2) to the request frame's pixels (pixel centres map to centres)."""
        return (np.asarray(uv, float) + 0.5) / self.s - 0.5 + self.origin

    def from_frame(self, uv) -> np.ndarray:
        return scaled_uv(np.asarray(uv, float) - self.origin, self.s)

    def box_to_frame(self, box) -> tuple[float, float, float, float]:
        (x0, y0), (x1, y1) = self.to_frame([box[0], box[1]]), self.to_frame([box[2], box[3]])
        return float(x0), float(y0), float(x1), float(y1)

    def box_from_frame(self, box) -> tuple[float, float, float, float]:
        (x0, y0), (x1, y1) = self.from_frame([box[0], box[1]]), self.from_frame([box[2], box[3]])
        return float(x0), float(y0), float(x1), float(y1)


def scale_factor(depth: np.ndarray, fx: float, mm_per_px: float | None) -> float:
    """Working pixels per frame pixel of `working` at `mm_per_px` (1: the frame as it is)."""
    if mm_per_px is None:
        return 1.0
    s = min(1.0, table_mm_per_pixel(depth, fx) / mm_per_px)
    return 1.0 if s > 0.98 else s  # within 2%: not worth a blur


def working_window(rgb: np.ndarray, depth: np.ndarray, fx: float, s: float, box) -> Working:
    """The frame's window that holds `box` (frame pixels x0, y0, x1, y1, with a pixel's
    margin; clipped to the frame) resampled by `s`, as `working` resamples the whole frame:
    a service that needs one region does not resample the rest."""
    h, w = depth.shape
    x0, y0 = max(0, int(np.floor(box[0])) - 2), max(0, int(np.floor(box[1])) - 2)
    x1, y1 = min(w, int(np.ceil(box[2])) + 3), min(h, int(np.ceil(box[3])) + 3)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"the region {tuple(round(float(v), 1) for v in box)} lies outside the {w} x {h} frame")
    part = working(rgb[y0:y1, x0:x1], depth[y0:y1, x0:x1], fx, s=s)
    return Working(part.rgb, part.depth, part.fx, part.s, (float(x0), float(y0)))


def working(rgb: np.ndarray, depth: np.ndarray, fx: float, mm_per_px: float | None = WORKING_MM_PER_PX,
            s: float | None = None) -> Working:
    """The frame resampled to `mm_per_px` (None: as it is), or by the factor `s` when given.
    Intensity by area averaging; depth by averaging the pixels that have depth (a pixel that is
    mostly hole stays a hole)."""
    if mm_per_px is None and s is None:
        return Working(rgb, depth, float(fx), 1.0)
    if s is None:
        s = scale_factor(depth, fx, mm_per_px)
    if s > 0.98:  # within 2%: not worth a blur
        return Working(rgb, depth, float(fx), 1.0)
    import cv2

    h, w = depth.shape
    size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
    s = size[0] / w  # exact, so pixel maps hold on both axes to within a pixel's rounding
    rgb_s = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    valid = (depth > 0).astype(np.float32)
    num = cv2.resize(depth * valid, size, interpolation=cv2.INTER_AREA)
    den = cv2.resize(valid, size, interpolation=cv2.INTER_AREA)
    depth_s = np.where(den >= 0.5, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    return Working(rgb_s, depth_s, float(fx) * s, s)
