"""Every conversion between this project's conventions and the ABB controller's, in one place.

| quantity  | here (services/robot/yumi.py, schemas)        | on the controller (RAPID, RWS)            |
|-----------|-----------------------------------------------|-------------------------------------------|
| angles    | rad                                           | deg                                       |
| lengths   | m                                             | mm                                        |
| speeds    | m/s, rad/s                                    | mm/s, deg/s (speeddata)                   |
| joints    | chain order 1, 2, 7, 3, 4, 5, 6 (per arm)     | robax 1..6 = joints 1-6, eax_a = joint 7  |
| rotations | quaternion (w, x, y, z): MuJoCo's and RAPID's | orient [q1, q2, q3, q4] = (w, x, y, z)    |

Joint 7 (the elbow roll) is the third joint of the chain; the controller numbers the arm's
six axes without it and carries it as the first external axis (REAL-CELL-NOTES). Unused
external axes are 9E9 in RAPID.
"""
from __future__ import annotations

import numpy as np

from services.robot.yumi import CHAIN
# chain index of each controller robax (joints 1..6), and of eax_a (joint 7)
ROBAX_FROM_CHAIN = np.array([CHAIN.index(s) for s in ("1", "2", "3", "4", "5", "6")])
EAX_A_FROM_CHAIN = CHAIN.index("7")
EAX_UNUSED = 9e9


def mm(m_):
    return np.asarray(m_, float) * 1000.0


def m(mm_):
    return np.asarray(mm_, float) / 1000.0


def chain_to_controller(q_chain) -> tuple[np.ndarray, float]:
    """One arm's 7 joints (rad, chain order) -> (robax (6,) deg, eax_a deg)."""
    q = np.asarray(q_chain, float)
    if q.shape != (7,):
        raise ValueError(f"an arm has 7 joints, got shape {q.shape}")
    d = np.degrees(q)
    return d[ROBAX_FROM_CHAIN], float(d[EAX_A_FROM_CHAIN])


def controller_to_chain(robax_deg, eax_a_deg: float) -> np.ndarray:
    """(robax (6,) deg, eax_a deg) -> one arm's 7 joints (rad, chain order)."""
    r = np.asarray(robax_deg, float)
    if r.shape != (6,):
        raise ValueError(f"robax has 6 axes, got shape {r.shape}")
    q = np.empty(7)
    q[ROBAX_FROM_CHAIN] = np.radians(r)
    q[EAX_A_FROM_CHAIN] = np.radians(float(eax_a_deg))
    return q


def quat_wxyz_to_xyzw(q) -> np.ndarray:
    q = np.asarray(q, float)
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_wxyz(q) -> np.ndarray:
    q = np.asarray(q, float)
    return np.array([q[3], q[0], q[1], q[2]])


def quat_to_rapid(q_wxyz) -> np.ndarray:
    """A quaternion (w, x, y, z) as RAPID's orient [q1, q2, q3, q4] (q1 = w), normalised."""
    q = np.asarray(q_wxyz, float)
    return q / np.linalg.norm(q)


def speed_to_rapid(v_m_s: float, w_rad_s: float) -> tuple[float, float]:
    """A tool speed (m/s) and rotation rate (rad/s) as speeddata's (v_tcp mm/s, v_ori deg/s)."""
    return float(v_m_s) * 1000.0, float(np.degrees(w_rad_s))
