"""The robot's kinematic limits as the software sees them: where each YuMi arm's gripper can
go and how fast. A library shared by the simulated world, the motion service and the policy
(which must not read the world, but may know the robot it commands).

Reach is the YuMi's: the MuJoCo model written from its URDF (yumi.py), inverse kinematics
with the gripper pointing down within joint limits (ik.py). `reaches` solves IK (exact, for
motion safety); `reachable`, which the policy plans with, reads the reach map precomputed
from the same IK over the workspace (reachmap.py), with no solve in the hot path. The old
reach spheres (ARM_BASES, ARM_REACH) remain as a rough description of the layout only.
"""
from __future__ import annotations

import numpy as np

ARM_NAMES = ("left", "right")
ARM_BASES = np.array([[-0.25, -0.20, 0.0], [0.25, -0.20, 0.0]])  # on the table top (z = 0)
ARM_REACH = 0.56
ARM_Z_MAX = 0.45            # highest gripper position above the table top
ARM_Z_MIN = 0.0             # lowest (the fingertips touch the foam)
WORKSPACE_CENTRE = np.array([0.0, 0.05, 0.0])  # in front of the robot, both arms reach it
LAYOUT_Y = 0.20             # a Reidemeister lay-out lets the ends go on this line (nearer, where the arms do not reach it)
MAX_SEPARATION = 1.05       # the grippers cannot be farther apart than this (two 0.56 m arms)
MIN_LIFT_Z = 0.07           # a Reidemeister move lifts each grasp at least this high, or is refused
# where the grippers wait: over the table's near edge, where the real cell's camera sees them
# across the bottom of its frame (the simulation's HAND_HOME, the YuMi backend's home)
GRIPPER_HOME = np.array([[-0.22, -0.31, 0.11], [0.22, -0.31, 0.11]])

MAX_SPEED = 1.0          # m/s, the fastest a primitive may ask a gripper to move
DEFAULT_SPEED = 0.4      # m/s, the paper's code moved at about this speed
MAX_WRIST_RATE = 6.9813  # rad/s, the YuMi's joint 6 (REAL-CELL-NOTES)

# the table (the foam and the cardboard strips either side), centred on the origin, and the
# workspace box every commanded tool point stays in (services/robot/safety.py)
TABLE_HALF_X = 0.6
TABLE_HALF_Y = 0.375
TABLE_TOP_Z = 0.0
WORKSPACE_MARGIN = 0.05


def arm_index(arm) -> int:
    if arm in (0, "left", "l"):
        return 0
    if arm in (1, "right", "r"):
        return 1
    raise ValueError(f"unknown arm {arm!r}; use 0/'left' or 1/'right'")


def in_workspace(xyz) -> bool | np.ndarray:
    """Whether `xyz` (shape (3,) or (K, 3)) lies over the table plus WORKSPACE_MARGIN."""
    p = np.asarray(xyz, float)
    ok = (np.abs(p[..., 0]) <= TABLE_HALF_X + WORKSPACE_MARGIN + 1e-9) & (np.abs(p[..., 1]) <= TABLE_HALF_Y + WORKSPACE_MARGIN + 1e-9)
    return bool(ok) if ok.ndim == 0 else ok


def _in_box(p: np.ndarray):
    return (p[..., 2] >= ARM_Z_MIN - 1e-3) & (p[..., 2] <= ARM_Z_MAX + 1e-9) & in_workspace(p)


def reachable(arm, xyz) -> bool | np.ndarray:
    """Whether the gripper of `arm` can reach `xyz` (shape (3,) or (K, 3)) pointing down, by the
    reach map (services/robot/reachmap.py), inside the workspace box and between the table top
    and ARM_Z_MAX. Conservative: a few points it refuses, IK reaches (`reaches`)."""
    from services.robot import reachmap
    a = arm_index(arm)
    p = np.asarray(xyz, float)
    if p.shape == (3,):  # one point: plain Python, ~10x faster than the array path
        x, y, z = (float(v) for v in p)
        return (abs(x) <= TABLE_HALF_X + WORKSPACE_MARGIN + 1e-9 and abs(y) <= TABLE_HALF_Y + WORKSPACE_MARGIN + 1e-9
                and ARM_Z_MIN - 1e-3 <= z <= ARM_Z_MAX + 1e-9 and reachmap.reachable(a, p))
    ok = _in_box(p) & reachmap.reachable(a, p)
    return bool(ok) if np.ndim(ok) == 0 else ok


def reaches(arm, xyz) -> bool:
    """Whether IK (services/robot/ik.py) finds joints within limits that put the gripper of
    `arm` at `xyz` ((3,)) pointing down, inside the workspace box: exact, 1-100 ms a call."""
    from services.robot import ik
    p = np.asarray(xyz, float)
    if p.shape != (3,) or not np.isfinite(p).all() or not _in_box(p):
        return False
    return ik.check(arm_index(arm), p) is None


def reachable_any(xyz) -> bool | np.ndarray:
    return reachable(0, xyz) | reachable(1, xyz)


def pairing_reaches(a, b, lift: float = 0.05) -> bool:
    """One arm reaches `a` and the other `b`, also lifted by `lift` (a dilation lifts before
    it pulls)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    up = np.array([0.0, 0.0, lift])
    return any(bool(reachable(x, a)) and bool(reachable(y, b)) and bool(reachable(x, a + up)) and bool(reachable(y, b + up))
               for x, y in (("left", "right"), ("right", "left")))
