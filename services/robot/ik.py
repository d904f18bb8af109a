"""Inverse kinematics of the YuMi model (services/robot/yumi.py) with `mink`: a tool point with
the gripper pointing straight down (its yaw about the vertical left free), within joint limits.

`solve` iterates mink's differential IK (a QP with the joint limits as constraints, so every
iterate stays inside them) from a seed until the tool is within TOL_POS / TOL_ANG of the
target; a point it cannot reach is refused with the reason (`Unreachable`). `solve_path`
solves waypoints in order, each seeded by the last, and refuses a joint jump (a branch flip
the arm would have to swing through) between successive waypoints.
"""
from __future__ import annotations

import dataclasses
import functools

import mink
import numpy as np

from services.robot import yumi

TOL_POS = 2e-4               # m: converged when the tool is this close...
TOL_ANG = np.radians(0.2)    # ...and this close to pointing down
MAX_ITERS = 150
POSTURE_COST = 1e-3
STALL_ITERS, STALL_POS = 60, 0.02  # still this far off after this many iterations: stuck
DT = 0.05                    # integration step of the differential IK (it is a gain, not a time)
MAX_JUMP = 0.5               # rad: most any joint may move between successive waypoints
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # tool z down, x along table x

# Seeds: poses of each arm with the gripper pointing down over a grid of its side of the table
# (x mirrored for the right arm), solved once, each from the last; a target is tried from the
# seeds nearest it first, until one converges (one seed alone falls into local minima where
# another converges: measured, a 3 x 3 grid missed 7% of the points a 21-seed one reaches).
_HOME_TARGET = np.array([[-0.22, -0.05, 0.12], [0.22, -0.05, 0.12]])
_SEED_XYZ = [(-0.22, -0.05, 0.12), (-0.22, -0.25, 0.12), (-0.22, 0.2, 0.12), (-0.45, 0.2, 0.12), (-0.45, -0.05, 0.12),
             (-0.45, -0.3, 0.12), (0.05, -0.3, 0.12), (0.05, -0.05, 0.12), (0.05, 0.2, 0.12)]
_SEED_XYZ += [(x, y, 0.05) for x in (-0.22, -0.45, -0.05, 0.12) for y in (-0.05, -0.3, 0.2)]


class Unreachable(ValueError):
    """No joint configuration within limits puts the tool at the target; the message says why."""


class JointJump(Unreachable):
    """Each point is reachable, but a joint would jump more than MAX_JUMP between two of them
    (the IK's branch flips): the line cannot be followed as one."""


@dataclasses.dataclass
class Solution:
    q: np.ndarray          # the arm's 7 joints, chain order (rad)
    pos_err: float         # m, tool position error
    ang_err: float         # rad, angle between the tool's z and straight down
    iters: int


class _Solver:
    """One arm's IK state: a mink Configuration and a FrameTask on the tool site."""

    def __init__(self, arm: int):
        self.arm = arm
        self.model = yumi.model()
        self.cfg = mink.Configuration(self.model)
        self.idx = yumi.arm_qpos(arm)
        self.lim = yumi.arm_limits(arm)
        # yaw about the tool's own z is free: only the tilt of its axis is costed
        self.task = mink.FrameTask(f"tool_{yumi.ARMS[arm]}", "site", position_cost=1.0,
                                   orientation_cost=[0.3, 0.3, 0.0], lm_damping=1e-3)
        # a light pull toward the seed keeps the elbow in the seed's configuration instead of
        # drifting into a joint limit and stalling there (measured: 6 of 68 misses from one seed
        # without it over the left half at z = 0.12, many more with a stronger pull)
        self.posture = mink.PostureTask(self.model, cost=POSTURE_COST)
        self.limits = [mink.ConfigurationLimit(self.model)]

    def errors(self, target) -> tuple[float, float]:
        p, R = yumi.tool_pose(self.arm, self.cfg.q[self.idx])
        return float(np.linalg.norm(p - target)), float(np.arccos(np.clip(-R[2, 2], -1.0, 1.0)))

    def run(self, target, q0) -> Solution:
        q = np.zeros(self.model.nq)
        q[self.idx] = np.clip(q0, self.lim[:, 0], self.lim[:, 1])
        self.cfg.update(q)
        self.posture.set_target(q)
        self.task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(DOWN), np.asarray(target, float)))
        for it in range(1, MAX_ITERS + 1):
            v = mink.solve_ik(self.cfg, [self.task, self.posture], DT, solver="daqp", damping=1e-4, limits=self.limits)
            self.cfg.integrate_inplace(v, DT)
            if it % 5 == 0 or it == MAX_ITERS:
                pe, ae = self.errors(target)
                if pe < TOL_POS and ae < TOL_ANG:
                    break
                if it >= STALL_ITERS and pe > STALL_POS:  # stuck at a limit far off: give up early
                    break
        pe, ae = self.errors(target)
        return Solution(self.cfg.q[self.idx].copy(), pe, ae, it)


@functools.cache
def _reach_bound(arm: int) -> tuple[np.ndarray, float]:
    """(joint 1's origin in the table frame, the longest distance from it to link_7's origin):
    the sum of the chain's link offsets, so a wrist point farther away is out of reach for sure."""
    import mujoco
    m = yumi.model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    a = yumi.ARMS[arm]
    o = d.xpos[m.body(f"link_1_{a}").id].copy()
    length = sum(np.linalg.norm(xyz) for s, xyz, *_ in yumi._JOINTS if xyz is not None)
    return o, float(length)


@functools.cache
def _solver(arm: int) -> _Solver:
    return _Solver(arm)


@functools.cache
def home(arm: int) -> np.ndarray:
    """A seed pose of `arm`: gripper down over its half of the table (solved once)."""
    s = _solver(arm)
    q0 = np.zeros(7)
    q0[[1, 3]] = -1.0, -0.5   # shoulder and elbow bent toward the table, to leave the zero pose's crossing
    sol = s.run(_HOME_TARGET[arm], q0)
    return sol.q


@functools.cache
def _seeds(arm: int) -> tuple[np.ndarray, np.ndarray]:
    """(tool points (S, 3), joints (S, 7)) of the seed poses."""
    s, q, pts, qs = _solver(arm), home(arm), [], []
    for x, y, z in _SEED_XYZ:
        p = np.array([x if arm == 0 else -x, y, z])
        sol = s.run(p, q)
        if sol.pos_err < 1e-3:
            pts.append(p)
            qs.append(sol.q)
            q = sol.q
    return np.array(pts), np.array(qs)


def seeds(arm: int, xyz) -> list[np.ndarray]:
    """The seed poses, nearest `xyz` first."""
    pts, qs = _seeds(arm)
    order = np.argsort(np.linalg.norm(pts - xyz, axis=1))
    return [qs[i] for i in order]


def solve(arm: int, xyz, q0=None) -> Solution:
    """Joints of `arm` (0 left, 1 right) that put its tool at `xyz` (table frame) pointing down,
    within joint limits, seeded by `q0` (else the home pose). Raises Unreachable."""
    target = np.asarray(xyz, float)
    if target.shape != (3,) or not np.isfinite(target).all():
        raise Unreachable(f"{xyz!r} is not a finite (x, y, z)")
    o, length = _reach_bound(arm)
    wrist = target + [0.0, 0.0, yumi.TOOL_FROM_LINK7]  # the tool points down from link_7's origin
    if np.linalg.norm(wrist - o) > length:
        raise Unreachable(f"{np.round(target, 3).tolist()} out of the {('left', 'right')[arm]} arm's joint limits "
                          f"(its wrist would be {np.linalg.norm(wrist - o):.2f} m from the shoulder, the arm is {length:.2f} m)")
    s = _solver(arm)
    tries = ([np.asarray(q0, float)] if q0 is not None else []) + seeds(arm, target)
    best = None
    for q in tries:
        sol = s.run(target, q)
        if sol.pos_err < 1e-3 and sol.ang_err < np.radians(1.0):
            return sol
        if best is None or sol.pos_err < best.pos_err:
            best = sol
    raise Unreachable(f"{np.round(target, 3).tolist()} out of the {('left', 'right')[arm]} arm's joint limits "
                      f"(nearest tool pose {best.pos_err * 1000:.0f} mm off, tilted {np.degrees(best.ang_err):.0f} deg)")


@functools.lru_cache(maxsize=4096)
def _check(arm: int, x: float, y: float, z: float) -> str | None:
    try:
        solve(arm, (x, y, z))
        return None
    except Unreachable as e:
        return str(e)


def check(arm: int, xyz) -> str | None:
    """None if `arm` reaches `xyz` pointing down, else the reason (cached per exact point: a
    primitive's points are checked by safety, then again by the world as it moves)."""
    x, y, z = (float(v) for v in xyz)
    return _check(arm, x, y, z)


def solve_path(arm: int, waypoints, q0=None) -> np.ndarray:
    """Joints (K, 7) for successive tool points (K, 3), each seeded by the last; Unreachable if
    one is out of reach or a joint would jump more than MAX_JUMP between two of them."""
    out, q = [], q0
    for k, p in enumerate(np.asarray(waypoints, float)):
        sol = solve(arm, p, q)
        if q is not None and k > 0:
            jump = np.abs(sol.q - q)
            j = int(np.argmax(jump))
            if jump[j] > MAX_JUMP:
                raise JointJump(f"waypoint {k} {np.round(p, 3).tolist()}: joint {yumi.arm_joints(arm)[j]} would "
                                  f"jump {jump[j]:.2f} rad (> {MAX_JUMP})")
        q = sol.q
        out.append(q)
    return np.array(out)
