"""YuMi motions from the primitives' waypoints (services/motion/primitives.py plan_*): each
straight tool line cut into STEP_M pieces, each piece's joints by IK (services/robot/ik.py,
seeded by the last, a joint jump over ik.MAX_JUMP refused), each piece timed so the tool
keeps to the commanded speed and no joint passes JOINT_SPEED_SHARE of its maximum velocity.
The result is a list of rapid.Move / rapid.Grip steps (services/robot/rapid.py).
"""
from __future__ import annotations

import numpy as np

from services.robot import arm_index, ik, yumi
from services.robot.rapid import Grip, Move

STEP_M = 0.02             # longest tool line between two MoveAbsJ points
JOINT_SPEED_SHARE = 0.5   # of each joint's maximum velocity
MIN_DT = 0.02             # s, the shortest move of one point
WRIST_SAMPLES = 8         # points per period of a wrist oscillation
WRIST_JOINT = 6           # chain index of joint 6, the wrist's roll about the tool axis
GRIP_TIME_S = 0.3         # what a gripper step is counted as (the SmartGripper's own time is not read)


def home_xyz(arm: int) -> np.ndarray:
    return yumi.tool_pose(arm, ik.home(arm))[0]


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
        """Straight tool lines to `targets` ({arm: xyz}) together, the longest at `speed`."""
        goal = {arm_index(a): np.asarray(p, float) for a, p in targets.items()}
        start = {a: self.tool(a) for a in goal}
        dist = max(float(np.linalg.norm(goal[a] - start[a])) for a in goal)
        n = max(1, int(np.ceil(dist / STEP_M)))
        if wrist_amp and wrist_hz:
            n = max(n, int(np.ceil(dist / speed * wrist_hz * WRIST_SAMPLES)))
        f = np.arange(1, n + 1)[:, None] / n
        joints = {}
        for a in goal:
            pts = start[a] + f * (goal[a] - start[a])
            q = ik.solve_path(a, np.vstack([start[a], pts]), self.q[a])[1:]
            jump = np.abs(q[0] - self.q[a])
            if jump.max() > ik.MAX_JUMP:
                j = int(np.argmax(jump))
                raise ik.Unreachable(f"{np.round(pts[0], 3).tolist()}: joint {yumi.arm_joints(a)[j]} would jump "
                                     f"{jump[j]:.2f} rad (> {ik.MAX_JUMP})")
            joints[a] = q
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

    def grasp(self, arm, point, mode: str, speed: float, approach_height: float, approach_speed: float) -> None:
        """Over the point, straight down onto it, close the jaws (`mode`)."""
        p = np.asarray(point, float)
        self.move({arm: p + [0.0, 0.0, approach_height]}, speed)
        self.move({arm: p}, min(speed, approach_speed))
        self.grip(arm, mode)

    def release_and_home(self, arms, speed: float) -> None:
        for a in arms:
            self.grip(a, "open")
        self.move({a: home_xyz(arm_index(a)) for a in arms}, speed)
