"""The YuMi model against the URDF table in REAL-CELL-NOTES: forward kinematics by MuJoCo equals
the chain of the table's transforms, computed here independently, at zero and other poses."""
import numpy as np
import pytest

from services.robot import yumi

# the table, copied from ../shared/REAL-CELL-NOTES.md (xyz, rpy), chain order 1, 2, 7, 3, 4, 5, 6
J1 = {0: ((0.05355, 0.0725, 0.41492), (0.9781, -0.5716, 2.3180)),
      1: ((0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155))}
CHAIN = [((0.03, 0, 0.1), (1.5708, 0, 0)), ((-0.03, 0.17283, 0), (-1.5708, 0, 0)),
         ((-0.04188, 0, 0.07873), (1.5708, -1.5708, 0)), ((0.0405, 0.16461, 0), (-1.5708, 0, 0)),
         ((-0.027, 0, 0.10039), (1.5708, 0, 0)), ((0.027, 0.029, 0), (-1.5708, 0, 0))]
LIMITS = [(-2.94088, 2.94088), (-2.50455, 0.75922), (-2.94088, 2.94088), (-2.15548, 1.39626),
          (-5.06145, 5.06145), (-1.53589, 2.40855), (-3.99680, 3.99680)]


def _rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _tf(xyz, rpy):
    T = np.eye(4)
    T[:3, :3] = _rot(2, rpy[2]) @ _rot(1, rpy[1]) @ _rot(0, rpy[0])
    T[:3, 3] = xyz
    return T


def _fk(arm, q):
    T = _tf(yumi.BASE_POS, (0, 0, yumi.BASE_YAW))
    for (xyz, rpy), qi in zip([J1[arm]] + CHAIN, q):
        T = T @ _tf(xyz, rpy) @ _tf((0, 0, 0), (0, 0, qi))
    T = T @ _tf((0, 0, 0.007), (0, 0, 3.1416)) @ _tf((0, 0, yumi.TOOL_FROM_LINK7 - 0.007), (0, 0, 0))
    return T[:3, 3], T[:3, :3]


@pytest.mark.parametrize("arm", [0, 1])
def test_fk_matches_the_urdf_chain(arm):
    rng = np.random.default_rng(arm)
    lim = np.array(LIMITS)
    for q in [np.zeros(7)] + [rng.uniform(lim[:, 0], lim[:, 1]) for _ in range(20)]:
        p, R = yumi.tool_pose(arm, q)
        p_ref, R_ref = _fk(arm, q)
        assert np.linalg.norm(p - p_ref) < 1e-6, q
        assert np.abs(R - R_ref).max() < 1e-6, q


def test_limits_and_tool_frame():
    m = yumi.model()
    for arm in (0, 1):
        names = yumi.arm_joints(arm)
        assert names[2].startswith("yumi_joint_7")  # the elbow roll is the chain's third joint
        assert np.allclose([m.joint(n).range for n in names], LIMITS)
        assert np.allclose(yumi.arm_limits(arm), LIMITS)
        # the tool sits TOOL_FROM_LINK7 along link_7's z axis
        d = __import__("mujoco").MjData(m)
        p, _ = yumi.tool_pose(arm, np.zeros(7), d)
        link7 = m.body(f"link_6_{yumi.ARMS[arm]}").id  # the body joint 6 turns is link_7
        z = d.xmat[link7].reshape(3, 3)[:, 2]
        assert np.allclose(p, d.xpos[link7] + yumi.TOOL_FROM_LINK7 * z, atol=1e-9)
        # both grippers' finger joints: 0-25 mm
        for f in (0, 1):
            assert np.allclose(m.joint(f"gripper_{yumi.ARMS[arm]}_joint_{f}").range, (0, 0.025))


def test_arms_mirror_and_base_in_the_table_frame():
    """The arms are mirror images across x = 0 (the URDF's rpy are mirrored to 4 digits), the
    left arm works at negative x, and the shoulders overhang the table's near edge."""
    pl, _ = yumi.tool_pose(0, np.zeros(7))
    pr, _ = yumi.tool_pose(1, np.zeros(7))
    assert np.linalg.norm(pl * [-1, 1, 1] - pr) < 0.005
    m = yumi.model()
    d = __import__("mujoco").MjData(m)
    __import__("mujoco").mj_kinematics(m, d)
    sl, sr = d.xpos[m.body("link_2_l").id], d.xpos[m.body("link_2_r").id]
    assert sl[0] < 0 < sr[0]
    assert -0.375 < sl[1] < -0.1 and 0.2 < sl[2] < 0.4
