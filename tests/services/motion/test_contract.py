"""One contract, both motion backends: every primitive sent to the mujoco backend (SimMotion)
and to the yumi backend on the fake cell (tests/fake_cell.py: the fake controller's programs on
a simulated cable), each from the same freshly laid-out world: the same reply type and status,
and the grippers within 5 mm of each other wherever they close or open.

Slow (a world reset per primitive and backend, and their physics: ~3 min). The default run
has each primitive on the fake against its plan (tests/services/motion/test_yumi_backend.py).
"""
from __future__ import annotations

import numpy as np
import pytest

from schemas import messages as m
from services.motion.yumi_backend import YumiMotion
from services.robot.rws import Controller
from services.robot.safety import FLOOR_Z
from tests.fake_cell import WorldController

pytestmark = pytest.mark.slow

SEED = 1_000_003
TOL_M = 0.005


class StubBus:
    def __init__(self):
        self.published = []

    def publish(self, service, topic, msg):
        self.published.append((service, topic, msg))

    def subscribe_typed(self, *a):
        return None


def commands(P: np.ndarray) -> dict[str, list[m.MotionCommand]]:
    """Each primitive (the staged Reidemeister move as its three stages) on points of the laid
    cable `P` (the test reads the world: it is evaluation, not the policy)."""
    def pt(i):  # on the cable, no lower than the floor
        return (float(P[i][0]), float(P[i][1]), max(float(P[i][2]), FLOOR_Z))

    order = np.argsort(P[:, 0])
    lo, hi, mid = int(order[len(P) // 5]), int(order[4 * len(P) // 5]), len(P) // 2
    near = min(mid + 6, len(P) - 1)
    rm = dict(left_grasp=pt(lo), right_grasp=pt(hi))
    return {
        "exposure": [m.Exposure(id="e", grasp=pt(mid), target=(0.0, 0.0, 0.01))],
        "cage-pinch": [m.CagePinchDilation(id="c", cage=pt(mid), pinch=pt(near), separation_m=0.3)],
        "partial cage-pinch": [m.PartialCagePinchDilation(id="p", cage=pt(mid), pinch=pt(near), extra_m=0.05)],
        "reidemeister": [m.ReidemeisterMove(id="r", **rm)],
        "staged reidemeister": [m.IncrementalReidemeisterStage(id=f"i{k}", stage=k, n_stages=3, **rm) for k in range(3)],
        "cage-cage": [m.CageCageDilation(id="cc", a=pt(mid), b=pt(near), separation_m=0.3)],
        "shake": [m.Shake(id="s", grasp=pt(mid), place=(0.0, 0.05, 0.01), cycles=2, seed=3)],
    }


def sim_grips(world) -> list:
    """Record where the mujoco backend's world closes and opens each gripper (once per world)."""
    seen = []
    for name, mode in (("pinch", "pinch"), ("cage", "cage"), ("release", "open")):
        inner = getattr(world, name)

        def wrapped(arm, *a, _inner=inner, _mode=mode, **kw):
            out = _inner(arm, *a, **kw)
            seen.append((int(arm if isinstance(arm, int) else ("left", "right").index(arm)), _mode,
                         world.hand_pose(arm)[0]))
            return out
        setattr(world, name, wrapped)
    return seen


@pytest.fixture(scope="module")
def backends():
    from services.motion.service import SimMotion

    sim = SimMotion(StubBus(), 1, SEED, publish_truth=False)
    seen = sim_grips(sim.world)
    cell = WorldController(StubBus(), tier=1, seed=SEED)
    yumi = YumiMotion(StubBus(), Controller(cell.url, timeout_s=2.0))
    yield sim, seen, cell, yumi
    cell.close()


@pytest.mark.parametrize("name", ["exposure", "cage-pinch", "partial cage-pinch", "reidemeister", "staged reidemeister",
                                  "cage-cage", "shake"])
def test_both_backends_answer_and_grip_alike(backends, name):
    sim, seen, cell, yumi = backends
    sim(m.ResetWorld(id="z", tier=1, seed=SEED))
    cell._lay(1, SEED)
    cmds = commands(sim.world.cable_points())[name]
    n_seen, n_events = len(seen), len(cell.events)
    for cmd in cmds:
        a, b = sim(cmd), yumi(cmd)
        assert type(a) is type(b) is m.PrimitiveResult and a.primitive == b.primitive
        assert a.status == b.status == "ok", (cmd, a.reason, b.reason)
        assert all(a.grasped), (cmd, a.reason)  # the sim's grippers closed on the cable: a real comparison
    sim_seen = seen[n_seen:]
    yumi_seen = [(e["arm"], e["mode"], e["pos"]) for e in cell.events[n_events:] if e["kind"] == "grip"]
    # the sim backend opens only a closed gripper; the yumi backend's programs open both on their way home
    closes = lambda seen: [g for g in seen if g[1] != "open"]  # noqa: E731
    assert [g[:2] for g in closes(sim_seen)] == [g[:2] for g in closes(yumi_seen)], (sim_seen, yumi_seen)
    errs = [float(np.linalg.norm(s[2] - y[2])) for s, y in zip(closes(sim_seen), closes(yumi_seen))]
    opens_s = [g for g in sim_seen if g[1] == "open"]
    for arm, _, pos in opens_s:  # each opening of the sim's at a place the yumi's gripper opened too
        errs.append(min(float(np.linalg.norm(pos - y[2])) for y in yumi_seen if y[1] == "open" and y[0] == arm))
    print(f"{name}: grippers apart at {len(errs)} closings and openings, at most {max(errs) * 1000:.2f} mm; "
          f"the fake cell's closed on cable: {[g[2] for g in cell.grasps[-len(closes(yumi_seen)):]]}")
    assert len(opens_s) == len(closes(sim_seen))  # every gripper that closed opened again
    assert max(errs) < TOL_M
