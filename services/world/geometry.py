"""Small geometric helpers on polylines (numpy only, no MuJoCo)."""
from __future__ import annotations

import numpy as np


def arclength(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each point, starting at 0."""
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(d)])


def resample(points: np.ndarray, n: int) -> np.ndarray:
    """`n` points equally spaced in arc length along the polyline (ends kept)."""
    s = arclength(points)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])], axis=1)


def resample_spacing(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every `spacing` of arc length from the start (the last may fall short of the end)."""
    s = arclength(points)
    t = np.arange(0.0, s[-1] + 1e-12, spacing)
    return np.stack([np.interp(t, s, points[:, k]) for k in range(points.shape[1])], axis=1)


def segment_distances(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray,
                      full: bool = False):
    """Distances between segments [p, q] and [r, s] (arrays of shape (K, D)), vectorised.
    With full=True also the closest-point fractions (sN, tN) and difference vectors."""
    d1, d2, w = q - p, s - r, p - r
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d1, w)
    f = np.einsum("ij,ij->i", d2, w)
    den = a * e - b * b
    eps = 1e-15
    sN = np.where(den > eps, (b * f - c * e) / np.maximum(den, eps), 0.0)
    sN = np.clip(sN, 0.0, 1.0)
    tN = (b * sN + f) / np.maximum(e, eps)
    # clamp t and recompute s where needed
    t_lo, t_hi = tN < 0.0, tN > 1.0
    tN = np.clip(tN, 0.0, 1.0)
    sN = np.where(t_lo, np.clip(-c / np.maximum(a, eps), 0.0, 1.0), sN)
    sN = np.where(t_hi, np.clip((b - c) / np.maximum(a, eps), 0.0, 1.0), sN)
    diff = w + sN[:, None] * d1 - tN[:, None] * d2
    dist = np.linalg.norm(diff, axis=1)
    if full:
        return dist, sN, tN, diff
    return dist


def min_nonadjacent_distance(points: np.ndarray, min_gap: int = 2, return_pair: bool = False):
    """Smallest distance between segments i and j with j - i >= min_gap (centre lines).

    With min_gap=2 this compares every pair of segments that share no vertex.
    """
    n = len(points) - 1
    i, j = np.triu_indices(n, k=min_gap)
    d = segment_distances(points[i], points[i + 1], points[j], points[j + 1])
    k = int(np.argmin(d))
    if return_pair:
        return float(d[k]), int(i[k]), int(j[k])
    return float(d[k])


def planar_crossings(xy: np.ndarray, min_gap: int = 2):
    """Proper crossings of a planar polyline: arrays (i, j, u, v), segment i at fraction u
    crosses segment j at fraction v, i < j - 1."""
    n = len(xy) - 1
    a, b = xy[:-1], xy[1:]
    i, j = np.triu_indices(n, k=min_gap)
    # bounding-box prefilter
    lo_i, hi_i = np.minimum(a[i], b[i]), np.maximum(a[i], b[i])
    lo_j, hi_j = np.minimum(a[j], b[j]), np.maximum(a[j], b[j])
    keep = np.all((lo_i <= hi_j) & (lo_j <= hi_i), axis=1)
    i, j = i[keep], j[keep]
    p, r = a[i], b[i] - a[i]
    q, s = a[j], b[j] - a[j]
    den = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    qp = q - p
    ok = np.abs(den) > 1e-15
    den = np.where(ok, den, 1.0)
    u = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / den
    v = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / den
    hit = ok & (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
    return i[hit], j[hit], u[hit], v[hit]


def point_polyline_distance(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each point (M, D) to the polyline (K, D)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    ap = pts[:, None, :] - a[None, :, :]
    t = np.clip(np.einsum("mkj,kj->mk", ap, ab) / L2[None], 0.0, 1.0)
    c = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(pts[:, None, :] - c, axis=2).min(axis=1)
