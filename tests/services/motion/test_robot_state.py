"""The sim's RobotState (services/motion/robot_state.py): the joints put the YuMi's tools where
the world's grippers are; widths follow the gripper mode."""
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import msgspec  # noqa: E402
import numpy as np  # noqa: E402

from schemas import messages as m  # noqa: E402
from services.motion.robot_state import WIDTH, RobotStateSource  # noqa: E402
from services.robot import yumi  # noqa: E402


def test_robot_state_joints_reach_the_grippers():
    from services.world.world import World

    w = World()
    w.reset(1, 1_000_001)
    src = RobotStateSource()
    for target in (None, (-0.2, 0.05, 0.08)):
        if target is not None:
            w.move("left", target)
        s = src.state(w, seq=7)
        s = msgspec.msgpack.decode(msgspec.msgpack.encode(s), type=m.RobotState)  # it travels
        assert s.seq == 7 and len(s.joints) == 14 and s.joint_names[2] == "yumi_joint_7_l"
        assert s.joints_valid == (True, True) and s.gripper_mode == ("open", "open")
        assert s.gripper_width_m == (WIDTH["open"],) * 2 and abs(WIDTH["open"] - 0.024) < 1e-9
        for a in (0, 1):
            q = np.array(s.joints[7 * a:7 * a + 7])
            lim = yumi.arm_limits(a)
            assert ((q >= lim[:, 0] - 1e-9) & (q <= lim[:, 1] + 1e-9)).all()
            p, R = yumi.tool_pose(a, q)
            assert np.linalg.norm(p - w.hand_pose(a)[0]) < 1e-3 and R[2, 2] < -0.9998
            assert np.allclose(s.tool_pos[a], w.hand_pose(a)[0])
    assert np.allclose(s.tool_pos[0], (-0.2, 0.05, 0.08), atol=1e-6)


def test_out_of_reach_gripper_is_flagged():
    from services.world.world import World

    w = World()
    w.reset(1, 1_000_001)
    w.move("right", (0.3, 0.6, 0.05), check=False)  # past the far edge, beyond the YuMi's reach
    s = RobotStateSource().state(w, seq=1)
    assert s.joints_valid == (True, False) and s.joints[7:] == [0.0] * 7
