"""Motion safety (services/robot/safety.py), one place for every backend: each limit refused
with its reason before anything moves, for each primitive of the motion service."""
from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from schemas import messages as m  # noqa: E402
from services.robot import safety  # noqa: E402
from services.robot import MAX_WRIST_RATE, in_workspace, reachable  # noqa: E402

NAN = float("nan")


def test_every_non_finite_number_in_a_command_is_refused():
    safety.check_finite(m.CagePinchDilation(id="", cage=(0.1, 0, 0.004), pinch=(0, 0.1, 0.004), separation_m=0.4))
    with pytest.raises(safety.Unsafe, match="wrist_amplitude_rad is nan"):
        safety.check_finite(m.CagePinchDilation(id="", cage=(0.1, 0, 0.004), pinch=(0, 0.1, 0.004), separation_m=0.4,
                                                wrist_amplitude_rad=NAN))
    with pytest.raises(safety.Unsafe, match=r"grasp\[1\] is inf"):
        safety.check_finite(m.Exposure(id="", grasp=(0.1, math.inf, 0.004), target=(0, 0, 0.02)))


@pytest.mark.parametrize("xyz, why", [((0.0, -0.45, 0.02), "past the workspace"),  # 7.5 cm past the near edge
                                      ((0.66, 0.0, 0.02), "past the workspace"),
                                      ((0.0, 0.0, 0.002), "below the floor"),
                                      ((0.0, 0.0, -0.05), "below the floor"),
                                      ((0.0, -0.1, 0.5), "above the arms"),
                                      ((0.2, 0.35, 0.02), "out of the left arm's joint limits"),
                                      ((-0.1, -0.15, 0.12), "out of the left arm's joint limits"),  # folded under the shoulder
                                      ((NAN, 0.0, 0.02), "not a finite")])
def test_a_point_past_a_limit_is_refused_with_the_limit(xyz, why):
    with pytest.raises(safety.Unsafe, match=why):
        safety.check_point("left", xyz, "grasp")


def test_the_workspace_is_the_table_plus_5_cm_and_reach_keeps_to_it():
    assert in_workspace((0.64, 0.42, 0.0)) and not in_workspace((0.66, 0.0, 0.0)) and not in_workspace((0.0, -0.43, 0.0))
    # the arms' reach spheres overhang the near edge; the workspace does not
    assert not reachable("left", (-0.25, -0.45, 0.02)) and reachable("left", (-0.25, -0.40, 0.02))
    safety.check_point("left", (-0.25, -0.40, safety.FLOOR_Z), "grasp")


def test_speed_wrist_and_separation_limits():
    safety.check_speed(1.0)
    for bad in (0.0, 1.01, NAN, -0.1):
        with pytest.raises(safety.Unsafe):
            safety.check_speed(bad)
    safety.check_wrist(0.35, 3.0)  # SGTM 2.0's dilation: 6.6 rad/s, within the YuMi's 6.98
    with pytest.raises(safety.Unsafe, match="peaks at"):
        safety.check_wrist(0.5, 3.0)
    with pytest.raises(safety.Unsafe):
        safety.check_wrist(NAN, 3.0)
    with pytest.raises(safety.Unsafe):
        safety.check_wrist_rate(MAX_WRIST_RATE * 1.1)
    with pytest.raises(safety.Unsafe):
        safety.check_separation(1.2)


G = (0.1, -0.05, 0.0035)  # a grasp both arms reach
T = (0.0, 0.05, 0.02)
PAST_END = (0.78, 0.0, 0.0035)  # 18 cm past the table's end
PAST_NEAR = (0.0, -0.7, 0.0035)  # 33 cm past its near edge
BELOW = (0.1, -0.05, -0.01)
FAR = (-0.58, 0.40, 0.0035)  # the far left corner, in the workspace: neither arm reaches it

UNSAFE_COMMANDS = [
    (m.CagePinchDilation(id="", cage=G, pinch=(0.0, 0.05, 0.0035), separation_m=0.4, wrist_amplitude_rad=NAN), "nan"),
    (m.CagePinchDilation(id="", cage=G, pinch=(0.0, 0.05, 0.0035), separation_m=0.4, wrist_amplitude_rad=0.6), "peaks at"),
    (m.CagePinchDilation(id="", cage=BELOW, pinch=(0.0, 0.05, 0.0035), separation_m=0.4), "below the floor"),
    (m.PartialCagePinchDilation(id="", cage=G, pinch=PAST_NEAR), "past the workspace"),
    (m.ReidemeisterMove(id="", left_grasp=(-0.2, 0.0, 0.0035), right_grasp=PAST_END), "past the workspace"),
    (m.IncrementalReidemeisterStage(id="", left_grasp=BELOW, right_grasp=(0.2, 0.0, 0.0035), stage=0), "below the floor"),
    (m.Exposure(id="", grasp=G, target=PAST_END), "past the workspace"),
    (m.Exposure(id="", grasp=G, target=PAST_NEAR), "past the workspace"),
    (m.Exposure(id="", grasp=BELOW, target=T), "below the floor"),
    (m.CageCageDilation(id="", a=G, b=PAST_NEAR, separation_m=0.4), "past the workspace"),
    (m.Shake(id="", grasp=G, place=PAST_END), "past the workspace"),
    (m.Shake(id="", grasp=G, place=T, amplitude_m=NAN), "nan"),
    (m.PhysicalTrace(id="", hold=PAST_NEAR, cage=G), "past the workspace"),
    (m.PhysicalTrace(id="", hold=G, cage=(0.2, -0.05, 0.0035), speed_m_s=math.inf), "inf"),
    # inside the workspace, above the floor, but no joints within limits reach it (the far corner)
    (m.CagePinchDilation(id="", cage=FAR, pinch=(0.0, 0.05, 0.0035), separation_m=0.4), "joint limits"),
    (m.PartialCagePinchDilation(id="", cage=G, pinch=FAR), "joint limits"),
    (m.ReidemeisterMove(id="", left_grasp=FAR, right_grasp=(0.2, 0.0, 0.0035)), "joint limits"),
    (m.IncrementalReidemeisterStage(id="", left_grasp=FAR, right_grasp=(0.2, 0.0, 0.0035), stage=0), "joint limits"),
    (m.Exposure(id="", grasp=FAR, target=T), "joint limits"),
    (m.Exposure(id="", grasp=G, target=(-0.15, 0.42, 0.02)), "joint limits"),
    (m.CageCageDilation(id="", a=G, b=FAR, separation_m=0.4), "joint limits"),
    (m.Shake(id="", grasp=FAR, place=T), "joint limits"),
    (m.PhysicalTrace(id="", hold=FAR, cage=G), "joint limits"),
]


@pytest.fixture(scope="module")
def world():
    from services.world.world import World

    w = World()
    w.reset(0, 1_000_001)
    return w


@pytest.mark.parametrize("cmd, why", UNSAFE_COMMANDS, ids=lambda x: x.__struct_config__.tag if hasattr(x, "id") else "")
def test_every_primitive_refuses_an_unsafe_command_before_anything_moves(world, cmd, why):
    from services.motion.primitives import execute

    qpos, mocap = world.data.qpos.copy(), world.data.mocap_pos.copy()
    t = world.data.time
    r = execute(world, cmd)
    assert r.status == "error" and r.reason.startswith("refused") and why in r.reason, r.reason
    assert world.data.time == t and np.array_equal(world.data.qpos, qpos) and np.array_equal(world.data.mocap_pos, mocap)
