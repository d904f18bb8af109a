"""YuMi-like reach and speed limits of the two arms (see model.py for the layout)."""
from __future__ import annotations

import numpy as np

from .model import ARM_BASES, ARM_REACH, ARM_Z_MAX, ARM_Z_MIN, TABLE_HALF_X, TABLE_HALF_Y

MAX_SPEED = 1.0          # m/s, the fastest a primitive may ask a gripper to move
DEFAULT_SPEED = 0.4      # m/s, the paper's code moved at about this speed
MAX_WRIST_RATE = 6.0     # rad/s


def arm_index(arm) -> int:
    if arm in (0, "left", "l"):
        return 0
    if arm in (1, "right", "r"):
        return 1
    raise ValueError(f"unknown arm {arm!r}; use 0/'left' or 1/'right'")


def reachable(arm, xyz) -> bool | np.ndarray:
    """Whether the gripper of `arm` can reach `xyz` (shape (3,) or (K, 3)): within ARM_REACH
    of the arm's base point and between the table top and ARM_Z_MAX."""
    a = arm_index(arm)
    p = np.asarray(xyz, float)
    d = np.linalg.norm(p - ARM_BASES[a], axis=-1)
    ok = (d <= ARM_REACH) & (p[..., 2] >= ARM_Z_MIN - 1e-3) & (p[..., 2] <= ARM_Z_MAX + 1e-9)
    return bool(ok) if ok.ndim == 0 else ok


def reachable_any(xyz) -> bool | np.ndarray:
    return reachable(0, xyz) | reachable(1, xyz)


def table_coverage(step: float = 0.01) -> float:
    """Share of the table surface (1.2 m x 0.75 m) that at least one arm reaches."""
    xs = np.arange(-TABLE_HALF_X + step / 2, TABLE_HALF_X, step)
    ys = np.arange(-TABLE_HALF_Y + step / 2, TABLE_HALF_Y, step)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X, Y, np.full_like(X, 0.01)], -1)
    return float(reachable_any(P).mean())
