"""YuMi motions from the primitives' waypoints (services/motion/primitives.py plan_*): each
straight tool line cut into STEP_M pieces, each piece's joints by IK (services/robot/ik.py,
seeded by the last, a joint jump over ik.MAX_JUMP refused), each piece timed so the tool
keeps to the commanded speed and no joint passes JOINT_SPEED_SHARE of its maximum velocity.
A straight line the arm cannot follow on one branch of its kinematics (a joint would jump:
near full stretch, where the YuMi's elbow is straight, the IK's branch flips) is planned as a
joint move instead: from the current joints to the goal's IK solution nearest them, joints
interpolated, every sampled tool point checked over the workspace and above the floor (the
tool leaves the line between its ends; a pull with the wrist's oscillation is never replaced);
where that is blocked too, two lines, vertical then horizontal or the other way. Home is the tool at the
simulation's HAND_HOME (over the table's near edge, where the camera sees the grippers in its
bottom rows), reached by a straight retreat up and a move there. The result is a list of
rapid.Move / rapid.Grip steps (services/robot/rapid.py).
"""
from __future__ import annotations

import functools

import numpy as np

from services.robot import GRIPPER_HOME, arm_index, ik, in_workspace, safety, yumi
from services.robot.rapid import Grip, Move

STEP_M = 0.02             # longest tool line between two MoveAbsJ points
JOINT_SPEED_SHARE = 0.5   # of each joint's maximum velocity
MIN_DT = 0.02             # s, the shortest move of one point
WRIST_SAMPLES = 8         # points per period of a wrist oscillation
WRIST_JOINT = 6           # chain index of joint 6, the wrist's roll about the tool axis
GRIP_TIME_S = 0.3         # what a gripper step is counted as (the SmartGripper's own time is not read)
JOINT_MOVE_SAMPLES = 40   # tool points checked along a joint move


HOME_TOOL = GRIPPER_HOME  # the simulation's home too (services/world/model.py HAND_HOME)
RETREAT_M = 0.05          # straight up from where a gripper let go, before it goes home


@functools.cache
def home_q(arm: int) -> np.ndarray:
    """Joints that put the arm's tool at HOME_TOOL, pointing down (solved once; the fake
    controller's arms start there)."""
    return ik.solve(arm, HOME_TOOL[arm]).q


class Planner:
    """Steps from the arms' current joints on; `q` follows the plan."""

    def __init__(self, q: dict[int, np.ndarray]):
        self.q = {a: np.asarray(v, float).copy() for a, v in q.items()}
        self.steps: list = []
        self.robot_time_s = 0.0

    def tool(self, arm: int) -> np.ndarray:
        return yumi.tool_pose(arm, self.q[arm])[0]

    def grip(self, arm, mode: str) -> None:
        self.steps.append(Grip(arm_index(arm), mode))
        self.robot_time_s += GRIP_TIME_S

    def move(self, targets: dict, speed: float, wrist_amp: float = 0.0, wrist_hz: float = 0.0) -> None:
        """Straight tool lines to `targets` ({arm: xyz}) together, the longest at `speed`; where
        that cannot be planned (nor as a joint move), two legs: vertical then horizontal, or
        horizontal then vertical (a Reidemeister lay-out from the arms' widest spread). The
        first reason is raised if none can."""
        try:
            return self._line_move(targets, speed, wrist_amp, wrist_hz)
        except ik.Unreachable as e:
            if wrist_amp:  # a pull with the wrist's oscillation stays one line
                raise
            first = e
        goal = {arm_index(a): np.asarray(p, float) for a, p in targets.items()}
        start = {a: self.tool(a) for a in goal}
        for via in ({a: np.array([*start[a][:2], goal[a][2]]) for a in goal},    # vertical first
                    {a: np.array([*goal[a][:2], start[a][2]]) for a in goal}):   # horizontal first
            saved = ({a: q.copy() for a, q in self.q.items()}, len(self.steps), self.robot_time_s)
            try:
                self._line_move(via, speed)
                self._line_move(goal, speed)
                return None
            except ik.Unreachable:
                self.q, self.robot_time_s = saved[0], saved[2]
                del self.steps[saved[1]:]
        raise first

    def _line_move(self, targets: dict, speed: float, wrist_amp: float = 0.0, wrist_hz: float = 0.0) -> None:
        goal = {arm_index(a): np.asarray(p, float) for a, p in targets.items()}
        start = {a: self.tool(a) for a in goal}
        dist = max(float(np.linalg.norm(goal[a] - start[a])) for a in goal)
        if dist < 1e-9:  # already there (a leg along one axis only)
            return
        n = max(1, int(np.ceil(dist / STEP_M)))
        if wrist_amp and wrist_hz:
            n = max(n, int(np.ceil(dist / speed * wrist_hz * WRIST_SAMPLES)))
        f = np.arange(1, n + 1)[:, None] / n
        joints = {}
        for a in goal:
            try:
                joints[a] = self._line(a, start[a], start[a] + f * (goal[a] - start[a]))
            except ik.JointJump as e:  # out of reach stays out of reach
                if wrist_amp:  # a pull with the wrist's oscillation stays one line
                    raise
                joints[a] = self._joint_move(a, goal[a], n, e)
        dt_line = dist / n / speed
        wrist_base = {a: joints[a][:, WRIST_JOINT].copy() for a in goal}
        times = np.empty(n)
        t = 0.0
        for k in range(n):
            dq = max(float(np.max(np.abs((joints[a][k] - (joints[a][k - 1] if k else self.q[a])) / yumi.arm_max_vel(a))))
                     for a in goal)
            times[k] = max(dt_line, dq / JOINT_SPEED_SHARE, MIN_DT)
            t += times[k]
            if wrist_amp and wrist_hz:
                for a in goal:
                    lo, hi = yumi.arm_limits(a)[WRIST_JOINT]
                    joints[a][k, WRIST_JOINT] = np.clip(joints[a][k, WRIST_JOINT]
                                                        + wrist_amp * np.sin(2 * np.pi * wrist_hz * t), lo, hi)
        if wrist_amp and wrist_hz:  # the oscillation ends where the path does
            for a in goal:
                joints[a][-1, WRIST_JOINT] = wrist_base[a][-1]
        for a in goal:
            self.q[a] = joints[a][-1].copy()
        self.steps.append(Move(joints, times))
        self.robot_time_s += float(times.sum())

    def _line(self, a: int, start: np.ndarray, pts: np.ndarray) -> np.ndarray:
        q = ik.solve_path(a, np.vstack([start, pts]), self.q[a])[1:]
        jump = np.abs(q[0] - self.q[a])
        if jump.max() > ik.MAX_JUMP:
            j = int(np.argmax(jump))
            raise ik.JointJump(f"{np.round(pts[0], 3).tolist()}: joint {yumi.arm_joints(a)[j]} would jump "
                                 f"{jump[j]:.2f} rad (> {ik.MAX_JUMP})")
        return q

    def _joint_move(self, a: int, goal: np.ndarray, n: int, why: ik.Unreachable) -> np.ndarray:
        """(n, 7) joints (MoveAbsJ interpolates in joint space between them) from the current
        ones to the goal's IK solution nearest them whose way there stays over the workspace and
        above the floor; Unreachable (with the straight line's reason too) if none does."""
        q0 = self.q[a]
        sols = []
        for seed in [q0, *ik.seeds(a, goal)]:
            try:
                sols.append(ik.solve(a, goal, seed).q)
            except ik.Unreachable:
                pass
        if not sols:
            raise why
        blocked = ""
        for q1 in sorted(sols, key=lambda q: float(np.max(np.abs(q - q0)))):
            blocked = self._blocked(a, q0, q1)
            if not blocked:
                return q0 + (np.arange(1, n + 1)[:, None] / n) * (q1 - q0)  # timed by the joints' speed (move)
        raise ik.Unreachable(f"{why}; and a joint move there passes {blocked}")

    @staticmethod
    def _blocked(a: int, q0: np.ndarray, q1: np.ndarray) -> str:
        """Where the tool leaves the workspace or goes below the floor between q0 and q1 ("" if nowhere)."""
        for f in np.linspace(0.0, 1.0, JOINT_MOVE_SAMPLES + 1)[1:]:
            p = yumi.tool_pose(a, q0 + f * (q1 - q0))[0]
            if not in_workspace(p) or p[2] < safety.FLOOR_Z:
                return f"{np.round(p, 3).tolist()}, {'below the floor' if in_workspace(p) else 'past the workspace'}"
        return ""

    def grasp(self, arm, point, mode: str, speed: float, approach_height: float, approach_speed: float) -> None:
        """Over the point, straight down onto it, close the jaws (`mode`)."""
        p = np.asarray(point, float)
        self.move({arm: p + [0.0, 0.0, approach_height]}, speed)
        self.move({arm: p}, min(speed, approach_speed))
        self.grip(arm, mode)

    def release_and_home(self, arms, speed: float) -> None:
        """Open the jaws, straight up RETREAT_M (where the arm reaches), then home (a line, or
        where it would flip the IK's branch a joint move)."""
        arms = [arm_index(a) for a in arms]
        for a in arms:
            self.grip(a, "open")
        up = {a: self.tool(a) + [0.0, 0.0, RETREAT_M] for a in arms if self.tool(a)[2] < HOME_TOOL[a][2]}
        if up:
            try:
                self.move(up, speed)
            except ik.Unreachable:  # no room above: home from where it is
                pass
        self.move({a: HOME_TOOL[a] for a in arms}, speed)
