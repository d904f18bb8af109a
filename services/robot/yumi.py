"""A MuJoCo model of the ABB YuMi IRB 14000, written from the kinematic table of the public
YuMi URDF (../shared/REAL-CELL-NOTES.md): two 7-axis arms, their joint limits and velocities,
the SmartGrippers' fingers, and a tool site `tool_{l,r}` between the fingertips.

The model lives in the table frame (schemas/messages.py): the robot stands behind the table's
near edge (y = -0.375), facing +y, so the URDF's base x (forward) is the table's +y and its y
(the robot's left) is the table's -x: the left arm works at negative x, as in services.world.
Kinematics only: the bodies carry token inertias so MuJoCo accepts them; nothing collides.

Joint names follow the URDF, `yumi_joint_{1,2,7,3,4,5,6}_{l,r}` in chain order (joint 7, the
elbow roll, is the chain's third joint).
"""
from __future__ import annotations

import functools

import numpy as np

import mujoco

ARMS = ("l", "r")  # arm 0 = left, arm 1 = right, as services.robot.ARM_NAMES
CHAIN = ("1", "2", "7", "3", "4", "5", "6")  # joint suffixes along each arm

# (joint, origin xyz, origin rpy, (lower, upper), max velocity rad/s); joint 1 per arm below
_J1 = {"r": ((0.05355, -0.0725, 0.41492), (-0.9795, -0.5682, -2.3155)),
       "l": ((0.05355, 0.0725, 0.41492), (0.9781, -0.5716, 2.3180))}
_JOINTS = [
    ("1", None, None, (-2.94088, 2.94088), 3.1416),
    ("2", (0.03, 0.0, 0.1), (1.5708, 0.0, 0.0), (-2.50455, 0.75922), 3.1416),
    ("7", (-0.03, 0.17283, 0.0), (-1.5708, 0.0, 0.0), (-2.94088, 2.94088), 3.1416),
    ("3", (-0.04188, 0.0, 0.07873), (1.5708, -1.5708, 0.0), (-2.15548, 1.39626), 3.1416),
    ("4", (0.0405, 0.16461, 0.0), (-1.5708, 0.0, 0.0), (-5.06145, 5.06145), 6.9813),
    ("5", (-0.027, 0.0, 0.10039), (1.5708, 0.0, 0.0), (-1.53589, 2.40855), 6.9813),
    ("6", (0.027, 0.029, 0.0), (-1.5708, 0.0, 0.0), (-3.99680, 3.99680), 6.9813),
]
GRIPPER_BASE = ((0.0, 0.0, 0.007), (0.0, 0.0, 3.1416))  # link_7 -> gripper_base, fixed
FINGER_Z = 0.0837           # the fingers' joint origins above gripper_base
FINGER_Y = 0.0065
FINGER_STROKE = 0.025       # each finger's prismatic range (REAL-CELL-NOTES: 0-25 mm)
# The grasp point: the notes give 0.13-0.19 m beyond link_7 by the fingers fitted; short fingers.
TOOL_FROM_LINK7 = 0.14

# Where base_link stands in the table frame: centred on x, 0.115 m behind the near edge, on a
# pedestal 0.10 m below the table top (its shoulders then sit 0.31 m above the foam).
BASE_POS = np.array([0.0, -0.32, -0.10])
BASE_YAW = np.pi / 2        # base x -> table +y

LIMITS = {s: lim for s, _, _, lim, _ in _JOINTS}
MAX_VEL = {s: v for s, _, _, _, v in _JOINTS}


def rpy_matrix(rpy) -> np.ndarray:
    """The URDF's fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _quat(rpy) -> str:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, rpy_matrix(rpy).ravel())
    return " ".join(f"{v:.9g}" for v in q)


def _vec(v) -> str:
    return " ".join(f"{x:.9g}" for x in v)


_INERTIAL = '<inertial pos="0 0 0" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>'


def _arm_xml(a: str) -> str:
    """The nested bodies of arm `a`: each joint's body at its URDF origin, rotating about z."""
    open_, close = [], []
    for i, (s, xyz, rpy, (lo, hi), _) in enumerate(_JOINTS):
        if s == "1":
            xyz, rpy = _J1[a]
        nxt = _JOINTS[i + 1][1] if i + 1 < len(_JOINTS) else GRIPPER_BASE[0]
        open_.append(
            f'<body name="link_{s}_{a}" pos="{_vec(xyz)}" quat="{_quat(rpy)}">{_INERTIAL}'
            f'<joint name="yumi_joint_{s}_{a}" axis="0 0 1" range="{lo} {hi}"/>'
            f'<geom type="capsule" size="0.03" fromto="0 0 0 {_vec(nxt)}" rgba="0.85 0.85 0.87 1"/>')
        close.append("</body>")
    tool = f"0 0 {TOOL_FROM_LINK7 - GRIPPER_BASE[0][2]:.9g}"
    gripper = (
        f'<body name="gripper_{a}" pos="{_vec(GRIPPER_BASE[0])}" quat="{_quat(GRIPPER_BASE[1])}">{_INERTIAL}'
        f'<geom type="box" size="0.03 0.04 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.32 1"/>'
        f'<site name="tool_{a}" pos="{tool}" size="0.005"/>'
        f'<body name="finger_{a}_0" pos="0 {-FINGER_Y} {FINGER_Z}">{_INERTIAL}'
        f'<joint name="gripper_{a}_joint_0" type="slide" axis="-1 0 0" range="0 {FINGER_STROKE}"/>'
        f'<geom type="box" size="0.004 0.01 0.025" pos="0 0 0.025"/></body>'
        f'<body name="finger_{a}_1" pos="0 {FINGER_Y} {FINGER_Z}">{_INERTIAL}'
        f'<joint name="gripper_{a}_joint_1" type="slide" axis="1 0 0" range="0 {FINGER_STROKE}"/>'
        f'<geom type="box" size="0.004 0.01 0.025" pos="0 0 0.025"/></body>'
        "</body>")
    return "".join(open_) + gripper + "".join(close)


def yumi_xml() -> str:
    return f"""<mujoco model="yumi">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>
  <default><geom contype="0" conaffinity="0" density="0"/><joint limited="true" damping="1"/></default>
  <worldbody>
    <body name="base_link" pos="{_vec(BASE_POS)}" quat="{_quat((0.0, 0.0, BASE_YAW))}">
      <geom type="box" size="0.12 0.2 0.2" pos="-0.05 0 0.2" rgba="0.7 0.7 0.72 1"/>
      {_arm_xml("l")}
      {_arm_xml("r")}
    </body>
  </worldbody>
</mujoco>"""


@functools.cache
def model() -> mujoco.MjModel:
    """The YuMi model (built once; read-only: make your own MjData)."""
    return mujoco.MjModel.from_xml_string(yumi_xml())


def arm_joints(arm: int) -> list[str]:
    """Joint names of `arm` (0 left, 1 right) in chain order."""
    return [f"yumi_joint_{s}_{ARMS[arm]}" for s in CHAIN]


def arm_qpos(arm: int) -> np.ndarray:
    """Indices into qpos of `arm`'s 7 joints, in chain order."""
    m = model()
    return np.array([m.jnt_qposadr[m.joint(n).id] for n in arm_joints(arm)])


def arm_limits(arm: int) -> np.ndarray:
    """(7, 2) lower/upper limits of `arm`'s joints, chain order."""
    return np.array([LIMITS[s] for s in CHAIN])


def arm_max_vel(arm: int) -> np.ndarray:
    return np.array([MAX_VEL[s] for s in CHAIN])


def tool_pose(arm: int, q_arm, data: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics: the tool site's position (3,) and rotation (3, 3) in the table frame
    for `arm`'s joints `q_arm` (chain order)."""
    m = model()
    d = data if data is not None else mujoco.MjData(m)
    d.qpos[arm_qpos(arm)] = q_arm
    mujoco.mj_kinematics(m, d)
    s = m.site(f"tool_{ARMS[arm]}").id
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy()
