"""From image pixels to the world: what the policy knows of the cable is what the frame shows.

Pixels go to the world frame through the frame's depth and the camera pose; the cable's pixels
are found by brightness (a white cable on a dark foam table, the paper's assumption; the mask
is perception's own, services/vision/cable.py), so that
the policy can find cable that leaves the robot's reach without any state of the simulator.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from schemas import messages as m
from services.robot import reachable, reachable_any
from services.vision.cable import MIN_DEPTH_SUPPORT, cable_mask, depth_support
from services.vision.scale import table_mm_per_pixel


CABLE_RADIUS_M = 0.0035  # the cable's nominal radius (its datasheet, as the policy would know it)
CABLE_MAX_HEIGHT_M = 0.06  # cable on the table lies no higher than a heap of a few strands
MIN_CABLE_BLOB_PX = 10  # bright specks smaller than this are sensor noise, not cable


def to_world(frame: m.CameraFrame, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """World points (..., 3) of pixels (u, v) at camera depths z."""
    K = frame.intrinsics
    pc = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z, np.ones_like(z)], -1)
    return (pc @ np.asarray(frame.camera_pose, float).T)[..., :3]


def to_pixel(frame: m.CameraFrame, xyz) -> tuple[float, float]:
    """The pixel (u, v) of a world point."""
    T = np.linalg.inv(np.asarray(frame.camera_pose, float))
    c = T[:3, :3] @ np.asarray(xyz, float) + T[:3, 3]
    K = frame.intrinsics
    return float(K.fx * c[0] / c[2] + K.cx), float(K.fy * c[1] / c[2] + K.cy)


def px_per_mm(frame: m.CameraFrame) -> float:
    """The frame's pixels per millimetre at the table (from its own depth and focal length)."""
    return 1.0 / table_mm_per_pixel(frame.depth_m(), frame.intrinsics.fx)


def table_depth(frame: m.CameraFrame) -> float:
    d = frame.depth_m()
    return float(np.median(d[d > 0])) if (d > 0).any() else 1.0


def deproject(frame: m.CameraFrame, uv) -> np.ndarray:
    """One pixel to a world point on the cable's top: the median of the five nearest depths
    in a 5x5 patch (the cable, not the table beside it; the nearest alone sits millimetres
    high, biased by the depth noise), the table's depth where the patch has none."""
    d = frame.depth_m()
    u, v = int(round(float(uv[0]))), int(round(float(uv[1])))
    patch = d[max(0, v - 2): v + 3, max(0, u - 2): u + 3]
    valid = np.sort(patch[patch > 0])
    z = float(np.median(valid[:5])) if len(valid) else table_depth(frame)
    return to_world(frame, np.array([float(uv[0])]), np.array([float(uv[1])]), np.array([z]))[0]


def snap_to_cable(frame: m.CameraFrame, uv, radius_px: float) -> tuple[float, float]:
    """The cable pixel nearest `uv` within `radius_px` (a predicted grasp pixel a few pixels
    off the cable would close on nothing), else `uv` itself."""
    u, v = float(uv[0]), float(uv[1])
    r = int(math.ceil(radius_px))
    mask = cable_mask(frame.image()).astype(bool)
    h, w = mask.shape
    u0, v0 = max(0, int(u) - r), max(0, int(v) - r)
    vs, us = np.nonzero(mask[v0: min(h, int(v) + r + 1), u0: min(w, int(u) + r + 1)])
    if len(us) == 0:
        return (u, v)
    d = np.hypot(us + u0 - u, vs + v0 - v)
    i = int(np.argmin(d))
    return (float(us[i] + u0), float(vs[i] + v0)) if d[i] <= radius_px else (u, v)


def grasp_point(frame: m.CameraFrame, uv, snap_px: float = 0.0) -> tuple[float, float, float]:
    """A grasp target for a pixel (first moved onto the cable within `snap_px`): the cable's
    centre line under its seen top, one nominal radius down, and no lower than that above the
    table."""
    if snap_px > 0:
        uv = snap_to_cable(frame, uv, snap_px)
    p = deproject(frame, uv)
    return (float(p[0]), float(p[1]), float(max(p[2] - CABLE_RADIUS_M, CABLE_RADIUS_M)))


def within_reach(points: np.ndarray) -> np.ndarray:
    """Which world points (K x 3) an arm reaches where they lie: on or just above the table
    (heights clipped to 0..5 cm, so a cable end hanging below the edge counts by where it is)."""
    p = np.asarray(points, float).copy()
    p[..., 2] = np.clip(p[..., 2], 0.0, 0.05)
    return reachable_any(p)


def cable_world_points(frame: m.CameraFrame, stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (K x 2, u v) of the cable, every `stride`-th, and their world points (K x 3):
    bright pixels no higher above the table than a heap of cable, specks of noise left out."""
    mask = cable_mask(frame.image()).astype(bool)
    _, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    mask &= (stats[:, cv2.CC_STAT_AREA] >= MIN_CABLE_BLOB_PX)[lab]  # not specks of sensor noise
    d = frame.depth_m()
    mask &= depth_support(mask, d, px_per_mm(frame)) >= MIN_DEPTH_SUPPORT  # not the robot's bright shapes
    vs, us = np.nonzero(mask[::stride, ::stride])
    us, vs = us * stride, vs * stride
    z = d[vs, us]
    z = np.where(z > 0, z, table_depth(frame))
    px, W = np.stack([us, vs], -1).astype(float), to_world(frame, us.astype(float), vs.astype(float), z)
    low = W[:, 2] < CABLE_MAX_HEIGHT_M  # bright things higher up are the grippers, not cable
    return px[low], W[low]


OFF_TABLE_DROP_M = 0.05  # a pixel whose world point lies this far below the table top is off it


def off_table(frame: m.CameraFrame) -> np.ndarray:
    """Pixels (h x w) whose depth puts them well below the table top: the floor beyond the
    table's edge, or cable hanging over it."""
    d = frame.depth_m().astype(float)
    vs, us = np.mgrid[0: d.shape[0], 0: d.shape[1]]
    z = to_world(frame, us.astype(float), vs.astype(float), d)[..., 2]
    return (d > 0) & (z < -OFF_TABLE_DROP_M)


def edge_points(frame: m.CameraFrame, band_m: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Cable pixels on the table and within reach that lie within `band_m` (in the image, at
    the table's scale) of off-table pixels: where the cable goes over the table's edge and
    hangs out of view."""
    px, W = cable_world_points(frame)
    off = off_table(frame)
    if len(px) == 0 or not off.any():
        return px[:0], W[:0]
    cand = np.nonzero(within_reach(W) & (W[:, 2] > -OFF_TABLE_DROP_M))[0]
    to_edge_px = cv2.distanceTransform((~off).astype(np.uint8), cv2.DIST_L2, 3)
    uv = px[cand].astype(int)
    keep = cand[to_edge_px[uv[:, 1], uv[:, 0]] * table_depth(frame) / frame.intrinsics.fx <= band_m]
    return px[keep], W[keep]


def _stretches_near(px, W, sel, points, radius_m: float, h: int, w: int) -> np.ndarray:
    """Which of the selected cable pixels `sel` belong to a stretch of them (connected in the
    image) that comes within `radius_m` of one of the world `points`."""
    mask = np.zeros((h, w), np.uint8)
    uv = px[sel].astype(int)
    mask[uv[:, 1], uv[:, 0]] = 1
    _, lab = cv2.connectedComponents(cv2.dilate(mask, np.ones((5, 5), np.uint8)), connectivity=8)
    labels = lab[uv[:, 1], uv[:, 0]]
    near = np.zeros(len(uv), bool)
    for c in points:
        near |= np.linalg.norm(W[sel][:, :2] - np.asarray(c)[:2], axis=1) <= radius_m
    out = np.zeros(len(px), bool)
    out[np.nonzero(sel)[0]] = np.isin(labels, labels[near])
    return out


def boundary_points(frame: m.CameraFrame, band_m: float = 0.04, clear=(), clear_m: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Cable pixels within reach that lie within `band_m` of cable out of reach or of the
    image border: where the cable leaves the reachable workspace, in the image. (Cable
    hanging over the table's edge lies below the table top: it counts as out of reach.)
    Cable out of reach that comes within `clear_m` of a world point of `clear` (an endpoint
    seen there: nothing lies beyond it), and all of that stretch, does not count."""
    px, W = cable_world_points(frame)
    if len(px) == 0:
        return px, W
    inside = within_reach(W) & (W[:, 2] > -OFF_TABLE_DROP_M)
    h, w = frame.depth.shape
    border = (px[:, 0] < 6) | (px[:, 1] < 6) | (px[:, 0] > w - 7) | (px[:, 1] > h - 7)
    out = ~inside | border
    if len(clear) and out.any():
        out &= ~_stretches_near(px, W, out, clear, clear_m, h, w)
    if not out.any():
        return px[:0], W[:0]
    cand = np.nonzero(inside & ~border)[0]
    if len(cand) == 0:
        return px[:0], W[:0]
    far = W[out][:, :2]
    near = np.array([np.min(np.linalg.norm(far - W[i, :2], axis=1)) for i in cand])
    keep = cand[near <= band_m]
    return px[keep], W[keep]


def on_table_plane(frame: m.CameraFrame, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World points (K x 3) where the rays of pixels (u, v) meet the table top's plane (z = 0),
    by the frame's camera pose alone: also where the depth has holes."""
    K, T = frame.intrinsics, np.asarray(frame.camera_pose, float)
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1) @ T[:3, :3].T
    t = -T[2, 3] / rays[:, 2]
    return T[:3, 3] + t[:, None] * rays


def view_x_range(frame: m.CameraFrame, y_lo: float, y_hi: float) -> tuple[float, float]:
    """The x range of the table that the frame sees along every line y in [y_lo, y_hi]:
    (greatest x of its left border there, least x of its right border)."""
    h, w = frame.depth.shape[:2]
    v = np.arange(h, dtype=float)
    left, right = on_table_plane(frame, np.zeros(h), v), on_table_plane(frame, np.full(h, w - 1.0), v)
    lx, rx = (p[(p[:, 1] >= y_lo) & (p[:, 1] <= y_hi), 0] for p in (left, right))
    return (float(lx.max()) if len(lx) else -np.inf), (float(rx.min()) if len(rx) else np.inf)


def pull_toward_centre(grasp: np.ndarray, centre: np.ndarray, distance: float) -> tuple[str, np.ndarray] | None:
    """An arm and a target that move `grasp` up to `distance` toward `centre` (shortened until
    one arm reaches both, also lifted 5 cm for the carry); None when no arm can."""
    g = np.array([grasp[0], grasp[1], max(float(grasp[2]), 0.0)])
    d = np.asarray(centre[:2], float) - g[:2]
    n = float(np.linalg.norm(d))
    if n < 1e-6:
        return None
    u = d / n
    up = np.array([0.0, 0.0, 0.05])
    for f in np.linspace(min(distance, n), 0.05, 10):
        t = np.array([*(g[:2] + f * u), 0.02])
        for arm in ("left", "right"):
            if all(bool(reachable(arm, p)) for p in (g, t, g + up, t + up)):
                return arm, t
    return None
