"""Ground truth from the physics state alone (for evaluation and labels; never for the policy).

Knot counting itself lives in topology.py; this module wraps it and adds what needs only
geometry: which vertices lie off the table or out of the arms' reach, strand
interpenetration, endpoints.
"""
from __future__ import annotations

import numpy as np

from . import geometry as G
from .model import CABLE_RADIUS, TABLE_HALF_X, TABLE_HALF_Y, TABLE_TOP_Z
from .reach import reachable_any


def off_table(points: np.ndarray) -> np.ndarray:
    """Vertices not above the table surface (beyond its edges, or hanging below its top)."""
    p = np.asarray(points, float)
    return (np.abs(p[:, 0]) > TABLE_HALF_X) | (np.abs(p[:, 1]) > TABLE_HALF_Y) | \
        (p[:, 2] < TABLE_TOP_Z - 0.005)


def out_of_reach(points: np.ndarray) -> np.ndarray:
    """Vertices that neither arm's gripper can reach (points on or above the table are
    checked at their own height, at least the table top)."""
    p = np.asarray(points, float).copy()
    below = p[:, 2] < TABLE_TOP_Z - 0.005
    p[:, 2] = np.maximum(p[:, 2], TABLE_TOP_Z)
    return below | ~reachable_any(p)


def outside_workspace(points: np.ndarray) -> np.ndarray:
    """Vertices off the table or out of reach: where the paper's exposure action applies."""
    return off_table(points) | out_of_reach(points)


def strand_gap(points: np.ndarray) -> float:
    """Smallest surface-to-surface distance between segments that share no vertex (metres);
    negative means the strands interpenetrate by that much."""
    return G.min_nonadjacent_distance(np.asarray(points, float), min_gap=2) - 2 * CABLE_RADIUS


def count_knots(points: np.ndarray):
    """The topology module's knot count (closed several ways, `agreed` when they agree)."""
    from services.topology import count_knots as _count
    return _count(np.asarray(points, float))


def summary(world) -> dict:
    """A small dict of ground truth for the world's current state."""
    P = world.cable_points()
    kc = count_knots(P)
    return {
        "knots": int(kc.count),
        "knot_types": list(kc.types),
        "agreed": bool(kc.agreed),
        "untangled": bool(kc.count == 0 and kc.agreed),
        "endpoints": world.endpoints(),
        "off_table": off_table(P),
        "out_of_reach": out_of_reach(P),
        "strand_gap": strand_gap(P),
    }
