"""The cable's pixels, by brightness: the paper's assumption that a white cable can be told
from a dark table by thresholding."""

from __future__ import annotations

import numpy as np


def cable_threshold(table: float, bright: float, least: float = 40.0) -> float:
    """The grey level that tells bright cable from dark table: halfway between the table's
    level and the cable's, and at least `least` (grey levels of 0..255) above the table."""
    return table + max(0.5 * (bright - table), least)


def grey(rgb: np.ndarray) -> np.ndarray:
    """The frame's grey levels (uint8 luminance; a grey frame as it is)."""
    import cv2  # here, not at import: the command line reads this package's constants without cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


def cable_mask(rgb: np.ndarray) -> np.ndarray:
    """H x W uint8, 1 on the cable: the threshold between the table's level (the frame's
    median) and the cable's (its 99.7th percentile)."""
    g = grey(rgb)
    thr = cable_threshold(float(np.median(g)), float(np.percentile(g, 99.7)))
    return (g > thr).astype(np.uint8)


MIN_DEPTH_SUPPORT = 0.15  # bright pixels around which less of the bright area has depth are not cable
DEPTH_SUPPORT_MM = 15.0  # ... within this distance


def depth_support(mask: np.ndarray, depth: np.ndarray, px_per_mm: float) -> np.ndarray:
    """Per pixel, the share of the bright pixels (`mask`) within DEPTH_SUPPORT_MM that have
    depth. A structured-light camera returns depth on most of the matte cable (about two
    thirds of its pixels) and none on the robot's shiny arms and grippers, which are as bright:
    bright areas without depth are the robot, whatever the pose of its arms."""
    import cv2

    k = max(3, int(round(2 * DEPTH_SUPPORT_MM * px_per_mm)) | 1)
    f = mask.astype(np.float32)
    has = cv2.boxFilter(f * (depth > 0), -1, (k, k), normalize=False)
    return has / np.maximum(cv2.boxFilter(f, -1, (k, k), normalize=False), 1.0)


def cable_mask_with_depth(rgb: np.ndarray, depth: np.ndarray, px_per_mm: float) -> np.ndarray:
    """`cable_mask` less the bright areas without depth (the robot): H x W uint8."""
    mask = cable_mask(rgb)
    return (mask.astype(bool) & (depth_support(mask, depth, px_per_mm) >= MIN_DEPTH_SUPPORT)).astype(np.uint8)
