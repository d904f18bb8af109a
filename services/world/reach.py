"""Reach and speed limits of the two arms (the robot's, from services.robot), and how much of
the simulated table they cover."""
from __future__ import annotations

import numpy as np

from services.robot import (ARM_BASES, ARM_REACH, ARM_Z_MAX, ARM_Z_MIN, DEFAULT_SPEED, MAX_SPEED,  # noqa: F401
                            MAX_WRIST_RATE, arm_index, reachable, reachable_any, reaches)

from .model import TABLE_HALF_X, TABLE_HALF_Y


def table_coverage(step: float = 0.01) -> float:
    """Share of the table surface (1.2 m x 0.75 m) that at least one arm reaches."""
    xs = np.arange(-TABLE_HALF_X + step / 2, TABLE_HALF_X, step)
    ys = np.arange(-TABLE_HALF_Y + step / 2, TABLE_HALF_Y, step)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X, Y, np.full_like(X, 0.01)], -1)
    return float(reachable_any(P).mean())
