"""The simulated robot's RobotState: the YuMi joints that put its tools where the world's
grippers are (IK, services/robot/ik.py, seeded by the last joints so a step costs ~2 ms an arm),
the grippers' opening by mode, the tool poses from the world."""
from __future__ import annotations

import numpy as np

from schemas import messages as m
from services.robot import ik, yumi
from services.world import model as world_model
from services.world.world import MODE_NAMES

# between the finger pads (services/world/model.py): open 2 x 12 mm; a pinch closes on the 7 mm
# cable (FINGER_CLOSED); a cage leaves the cable its clearance
WIDTH = {"open": 2 * (world_model.FINGER_OPEN - world_model.FINGER_HALF),
         "pinch": 2 * (world_model.FINGER_CLOSED - world_model.FINGER_HALF),
         "cage": 2 * world_model.CAGE_INNER}
JOINT_NAMES = yumi.arm_joints(0) + yumi.arm_joints(1)


class RobotStateSource:
    def __init__(self):
        self.q = [None, None]  # the last joints solved per arm: the next solve's seed

    def state(self, world, seq: int) -> m.RobotState:
        joints, valid, pos, quat, modes = [], [], [], [], []
        for a in (0, 1):
            p, yaw = world.hand_pose(a)
            try:
                self.q[a] = ik.solve(a, p, self.q[a]).q
                valid.append(True)
            except ik.Unreachable:
                valid.append(False)
            joints += (self.q[a] if self.q[a] is not None else np.zeros(7)).tolist()
            pos.append(tuple(float(v) for v in p))
            quat.append((float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))))  # the world's yaw-only gripper
            modes.append(MODE_NAMES[int(world.mode[a])])
        return m.RobotState(seq=seq, time_s=float(world.sim_time), joint_names=JOINT_NAMES, joints=joints,
                            joints_valid=tuple(valid), gripper_width_m=tuple(WIDTH[k] for k in modes),
                            gripper_mode=tuple(modes), tool_pos=tuple(pos), tool_quat=tuple(quat))
