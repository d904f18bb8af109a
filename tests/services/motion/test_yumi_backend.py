"""The yumi motion backend (services/motion/yumi_backend.py) against the fake controller
(tests/fake_rws.py): units, RAPID golden files, primitives executed on the fake's MuJoCo YuMi,
the refusal contract shared with the mujoco backend, controller faults bounded in time.

Golden files (tests/fixtures/rapid/*.mod): regenerate after an intended change with
    SGTM_UPDATE_GOLDEN=1 python -m pytest tests/services/motion/test_yumi_backend.py -k golden
and review the diff. Real-hardware tests: `-m hardware` with SGTM_RWS_URL (SGTM_RWS_USER,
SGTM_RWS_PASSWORD) set.
"""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from schemas import messages as m
from services.motion import primitives as P
from services.motion.yumi_backend import YumiMotion
from services.robot import ik, rapid, units
from services.robot.rws import Controller
from tests.fake_rws import FakeController, parse_module

GOLDEN = Path(__file__).resolve().parents[2] / "fixtures" / "rapid"
EXPOSURE = m.Exposure(id="e1", grasp=(-0.2, 0.05, 0.01), target=(-0.3, 0.15, 0.01))
CAGE_PINCH = m.CagePinchDilation(id="c1", cage=(-0.1, 0.05, 0.01), pinch=(0.1, 0.05, 0.01), separation_m=0.3)


class StubBus:
    def __init__(self):
        self.published = []

    def publish(self, service, topic, msg):
        self.published.append((service, topic, msg))

    def robot_states(self):
        return [x for s, t, x in self.published if t == "robot"]


@pytest.fixture
def fake():
    f = FakeController()
    yield f
    f.close()


def backend(fake, timeout_s=0.5, retries=1):
    return YumiMotion(StubBus(), Controller(fake.url, timeout_s=timeout_s, retries=retries))


# --- units -------------------------------------------------------------------------------
def test_units_round_trips():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-2.5, 2.5, 7)
        robax, eax = units.chain_to_controller(q)
        assert np.allclose(robax, np.degrees(q[[0, 1, 3, 4, 5, 6]])) and np.isclose(eax, np.degrees(q[2]))
        assert np.allclose(units.controller_to_chain(robax, eax), q)
        w = rng.normal(size=4)
        assert np.allclose(units.quat_xyzw_to_wxyz(units.quat_wxyz_to_xyzw(w)), w)
    assert np.allclose(units.m(units.mm([0.25, -1.0])), [0.25, -1.0])
    assert units.speed_to_rapid(0.4, np.pi) == pytest.approx((400.0, 180.0))
    assert np.isclose(np.linalg.norm(units.quat_to_rapid([2, 0, 0, 0])), 1.0)


def test_jointtarget_text_round_trips_through_the_fakes_parser():
    q = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7])
    text = rapid.module_text([rapid.Move({0: q[None]}, np.array([0.5]))])
    (op,) = [o for o in parse_module(text)["sgtm_L"] if o[0] == "move"]
    assert np.allclose(op[1], q, atol=1e-5) and op[3] == 0.5 and op[4] == "fine"


# --- golden files ---------------------------------------------------------------------------
def _golden(name: str, text: str):
    path = GOLDEN / name
    if os.environ.get("SGTM_UPDATE_GOLDEN"):
        path.write_text(text)
    assert path.exists(), f"{path} missing: run with SGTM_UPDATE_GOLDEN=1"
    assert text == path.read_text(), f"{name} differs from its golden file (SGTM_UPDATE_GOLDEN=1 to accept)"


def test_home_is_the_simulations():
    from services.robot import yumi
    from services.robot.yumi_plan import HOME_TOOL, home_q
    from services.world.model import HAND_HOME

    assert np.array_equal(HOME_TOOL, HAND_HOME)  # the grippers wait where the camera sees them in both
    for a in (0, 1):
        assert np.linalg.norm(yumi.tool_pose(a, home_q(a))[0] - HOME_TOOL[a]) < 1e-3


def test_golden_two_arm_program():
    """A fixed program (no IK): a one-arm move, grips, a synchronised two-arm move."""
    qa, qb = np.linspace(-0.5, 0.5, 7), np.linspace(0.3, -0.3, 7)
    steps = [rapid.Move({0: np.stack([qa, qa + 0.05])}, np.array([0.25, 0.5])), rapid.Grip(0, "pinch"),
             rapid.Grip(1, "cage"), rapid.Move({0: np.stack([qa, qa - 0.05]), 1: np.stack([qb, qb + 0.05])},
                                               np.array([0.3, 0.4])), rapid.Grip(0, "open"), rapid.Grip(1, "open")]
    _golden("two_arm.mod", rapid.module_text(steps, "golden two-arm program"))


def test_golden_exposure_program_runs_on_the_fake(fake):
    y = backend(fake)
    r = y(EXPOSURE)
    assert r.status == "ok", r.reason
    _golden("exposure.mod", y.last_program)
    # the golden program itself executes on a fresh fake
    f2 = FakeController()
    try:
        y2 = backend(f2)
        y2.ctl.run(rapid.MODULE, (GOLDEN / "exposure.mod").read_text(), dict(zip(rapid.TASKS, rapid.ROUTINES)), 10.0)
        assert [e["mode"] for e in f2.events if e["kind"] == "grip"] == ["pinch", "open"]
    finally:
        f2.close()


# --- primitives on the fake --------------------------------------------------------------------
def test_exposure_on_the_fake_puts_the_tool_where_the_planner_does(fake):
    y = backend(fake)
    t0 = time.monotonic()
    r = y(EXPOSURE)
    took = time.monotonic() - t0
    assert r.status == "ok" and r.epoch == y.epoch and r.grasped == [True] and r.robot_time_s > 0, r
    pl = P.plan_exposure(EXPOSURE.grasp, EXPOSURE.target, EXPOSURE.arm)
    grips = [e for e in fake.events if e["kind"] == "grip"]
    assert [g["mode"] for g in grips] == ["pinch", "open"] and all(g["arm"] == 0 for g in grips)
    err = [np.linalg.norm(grips[0]["pos"] - pl.grasp), np.linalg.norm(grips[1]["pos"] - pl.target)]
    print(f"exposure: tool error at grasp {err[0] * 1e3:.3f} mm, at release {err[1] * 1e3:.3f} mm; {took:.2f} s")
    assert max(err) < 0.005
    (st,) = y.bus.robot_states()
    assert st.gripper_mode == ("open", "open") and len(st.joints) == 14
    assert np.allclose(st.joints[:7], fake.q[0], atol=1e-4)  # read back from the controller
    assert np.linalg.norm(np.array(st.tool_pos[0]) - fake.tool(0)) < 1e-4


def test_cage_pinch_dilation_on_the_fake(fake):
    y = backend(fake)
    r = y(CAGE_PINCH)
    assert r.status == "ok", r.reason
    pl = P.plan_cage_pinch(CAGE_PINCH.cage, CAGE_PINCH.pinch, CAGE_PINCH.separation_m, None, CAGE_PINCH.lift_m,
                           CAGE_PINCH.wrist_amplitude_rad, CAGE_PINCH.wrist_frequency_hz, CAGE_PINCH.layout_forward_m)
    grips = [e for e in fake.events if e["kind"] == "grip"]
    arm = {"left": 0, "right": 1}
    pinch = next(g for g in grips if g["mode"] == "pinch")
    cage = next(g for g in grips if g["mode"] == "cage")
    assert pinch["arm"] == arm[pl.arm_p] and cage["arm"] == arm[pl.arm_c]
    err = [np.linalg.norm(pinch["pos"] - pl.pinch), np.linalg.norm(cage["pos"] - pl.cage)]
    print(f"cage-pinch: tool error at pinch {err[0] * 1e3:.3f} mm, at cage {err[1] * 1e3:.3f} mm")
    assert max(err) < 0.005
    assert "SyncMoveOn" in y.last_program and "g_MoveTo 13.0;" in y.last_program


REIDEMEISTER = m.ReidemeisterMove(id="r1", left_grasp=(-0.15, 0.05, 0.01), right_grasp=(0.15, 0.05, 0.01))
CAGE_CAGE = m.CageCageDilation(id="cc1", a=(-0.1, 0.05, 0.01), b=(0.1, 0.05, 0.01), separation_m=0.3)
SHAKE = m.Shake(id="s1", grasp=(-0.2, 0.05, 0.01), place=(-0.15, 0.1, 0.01), cycles=2, seed=7)


def _grips(fake):
    return [e for e in fake.events if e["kind"] == "grip"]


def _near(grip, xyz) -> float:
    return float(np.linalg.norm(grip["pos"] - np.asarray(xyz)))


def test_reidemeister_move_on_the_fake(fake):
    y = backend(fake)
    r = y(REIDEMEISTER)
    assert r.status == "ok" and r.grasped == [True, True], r.reason
    pl = P.plan_reidemeister(REIDEMEISTER.left_grasp, REIDEMEISTER.right_grasp, REIDEMEISTER.lift_m, REIDEMEISTER.spread_m)
    grips = _grips(fake)
    assert [(g["arm"], g["mode"]) for g in grips] == [(0, "pinch"), (1, "pinch"), (0, "open"), (1, "open")]
    err = [_near(grips[0], pl.left), _near(grips[1], pl.right), _near(grips[2], pl.path[-1]["left"]),
           _near(grips[3], pl.path[-1]["right"])]
    print("reidemeister: tool error at grasps and lay-out (mm):", [round(e * 1e3, 3) for e in err])
    assert max(err) < 0.005


def test_staged_reidemeister_on_the_fake_holds_between_stages(fake):
    y = backend(fake)
    kw = dict(left_grasp=REIDEMEISTER.left_grasp, right_grasp=REIDEMEISTER.right_grasp, n_stages=3)
    pl = P.plan_reidemeister(kw["left_grasp"], kw["right_grasp"], REIDEMEISTER.lift_m, REIDEMEISTER.spread_m)
    r0 = y(m.IncrementalReidemeisterStage(id="i0", stage=0, **kw))
    assert r0.status == "ok" and r0.grasped == [True, True] and y.mode == ["pinch", "pinch"], r0.reason
    assert np.linalg.norm(fake.tool(0) - pl.path[0]["left"]) < 0.005  # risen, still holding
    r1 = y(m.IncrementalReidemeisterStage(id="i1", stage=1, **kw))
    assert r1.status == "ok" and y.mode == ["pinch", "pinch"], r1.reason
    mid = P.stage_waypoint(pl, 1, 3)
    assert max(np.linalg.norm(fake.tool(a) - mid[k]) for a, k in ((0, "left"), (1, "right"))) < 0.005
    r2 = y(m.IncrementalReidemeisterStage(id="i2", stage=2, **kw))
    assert r2.status == "ok" and y.mode == ["open", "open"], r2.reason
    grips = _grips(fake)
    assert [g["mode"] for g in grips] == ["pinch", "pinch", "open", "open"]
    assert max(_near(grips[2], pl.path[2]["left"]), _near(grips[3], pl.path[2]["right"])) < 0.005
    bad = y(m.IncrementalReidemeisterStage(id="i9", stage=3, **kw))
    assert bad.reason == "refused: stage 3 of 3: need 2 <= n_stages <= 10 and 0 <= stage < n_stages"


def test_cage_cage_dilation_on_the_fake(fake):
    y = backend(fake)
    r = y(CAGE_CAGE)
    assert r.status == "ok", r.reason
    pl = P.plan_cage_cage(CAGE_CAGE.a, CAGE_CAGE.b, CAGE_CAGE.separation_m, CAGE_CAGE.lift_m)
    grips = _grips(fake)
    arm = {"left": 0, "right": 1}
    assert [(g["arm"], g["mode"]) for g in grips[:2]] == [(arm[pl.arm_a], "cage"), (arm[pl.arm_b], "cage")]
    err = [_near(grips[0], pl.a), _near(grips[1], pl.b)]
    err += [_near(g, pl.lay[pl.arm_a if g["arm"] == arm[pl.arm_a] else pl.arm_b]) for g in grips[2:]]
    print("cage-cage: tool error at cages and lay-down (mm):", [round(e * 1e3, 3) for e in err])
    assert max(err) < 0.005


def test_shake_on_the_fake_strokes_at_its_speed(fake):
    y = backend(fake)
    r = y(SHAKE)
    assert r.status == "ok" and r.grasped == [True], r.reason
    pl = P.plan_shake(SHAKE.grasp, SHAKE.place, SHAKE.lift_m, SHAKE.amplitude_m, SHAKE.frequency_hz, SHAKE.cycles,
                      SHAKE.seed, SHAKE.arm)
    grips = _grips(fake)
    assert [g["mode"] for g in grips] == ["pinch", "open"]
    err = [_near(grips[0], pl.grasp), _near(grips[1], pl.path[-1])]
    print("shake: tool error at grasp and release (mm):", [round(e * 1e3, 3) for e in err])
    assert max(err) < 0.005
    assert y.last_program.count("MoveAbsJ") > 3 * SHAKE.cycles  # each stroke its own moves


def test_physical_trace_is_refused_with_its_reason(fake):
    y = backend(fake)
    r = y(m.PhysicalTrace(id="t", hold=(-0.2, 0.05, 0.01), cage=(0.0, 0.05, 0.01)))
    assert r.status == "error" and r.reason.startswith("refused: PhysicalTrace is not planned for the YuMi backend: ")
    assert "sensor" in r.reason and not any("execution" in q for q in fake.requests)


def test_reset_homes_and_waits_for_the_operator(fake):
    asked = []
    y = backend(fake)
    y.confirm_reset = lambda cmd: asked.append(cmd.id) or False
    r = y(m.ResetWorld(id="z", tier=1, seed=3))
    assert r.status == "error" and "no operator confirmed" in r.reason and asked == ["z"]
    y.confirm_reset = lambda cmd: True
    assert y(m.ResetWorld(id="z2", tier=1, seed=3)).status == "ok"
    assert y(m.ResetWorld(id="z3", tier=7, seed=3)).reason.startswith("refused: no initial state for tier 7")


# --- the refusal contract, both backends --------------------------------------------------------
BAD = {
    "out of reach": m.Exposure(id="b1", grasp=(0.6, 0.4, 0.01), target=(0.0, 0.0, 0.01), arm="left"),
    "nan": m.Exposure(id="b2", grasp=(float("nan"), 0.0, 0.01), target=(0.0, 0.0, 0.01)),
    "below the floor": m.CagePinchDilation(id="b3", cage=(-0.1, 0.05, -0.02), pinch=(0.1, 0.05, 0.01), separation_m=0.3),
    "separation": m.CagePinchDilation(id="b4", cage=(-0.1, 0.05, 0.01), pinch=(0.1, 0.05, 0.01), separation_m=3.0),
}


class _NoWorld:
    """What the mujoco backend's execute reads before anything moves: a refused command never
    touches the world (it would raise here if it did)."""
    sim_time = 0.0


@pytest.fixture(scope="module")
def yumi_backend():
    f = FakeController()
    yield backend(f)
    f.close()


@pytest.mark.parametrize("bad", sorted(BAD))
def test_refusals_are_the_mujoco_backends(bad, yumi_backend):
    """The mujoco backend's primitives.execute (the SimMotion's call, without its World: a
    refusal comes before any motion) and the yumi backend refuse alike, word for word."""
    from services.motion.primitives import execute
    sim = execute(_NoWorld(), BAD[bad])
    yu = yumi_backend(BAD[bad])
    assert sim.status == yu.status == "error" and sim.reason.startswith("refused: ") and yu.reason == sim.reason, \
        (sim.reason, yu.reason)


@pytest.mark.slow
@pytest.mark.parametrize("bad", sorted(BAD))
def test_refusals_are_the_same_on_both_services(bad, yumi_backend):
    """The same through the whole SimMotion (a World built and reset: ~30 s on a busy machine)."""
    from services.motion.service import SimMotion
    sim = SimMotion(StubBus(), 1, 1_000_001, publish_truth=False)
    a, b = sim(BAD[bad]), yumi_backend(BAD[bad])
    assert isinstance(a, m.PrimitiveResult) and isinstance(b, m.PrimitiveResult)
    assert a.status == b.status == "error" and a.reason == b.reason and a.reason.startswith("refused: ")


# --- controller faults: answered with the reason, in bounded time --------------------------------
FAULTS = {
    "500 on execution": (lambda f: f.fail.update({"rw/rapid/execution": 500}), "failed: controller", "HTTP error 500"),
    "503 everywhere": (lambda f: f.fail.update({"rw": 503}), "refused: controller", "503"),
    "no answer": (lambda f: f.delay.update({"rw/panel": 2.0}), "refused: controller", "no answer within"),
    "motors off": (lambda f: setattr(f, "ctrlstate", "motoroff"), "refused: controller", "motors are off"),
    "emergency stop": (lambda f: setattr(f, "ctrlstate", "emergencystop"), "refused: controller", "emergency stop"),
    "motors off mid-motion": (lambda f: setattr(f, "cut_after_moves", 3), "failed: controller", "motors are off"),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_controller_faults_are_answered_not_hung(fake, fault):
    inject, prefix, why = FAULTS[fault]
    y = backend(fake, timeout_s=0.3, retries=1)
    inject(fake)
    t0 = time.monotonic()
    r = y(EXPOSURE)
    took = time.monotonic() - t0
    print(f"{fault}: {took:.2f} s: {r.reason}")
    assert r.status == "error" and r.reason.startswith(prefix) and why in r.reason, r.reason
    assert took < 5.0


def test_emergency_stop_halts_a_running_program(fake):
    fake.time_scale = 1.0  # the fake's moves take their \T in wall time
    y = backend(fake)
    threading.Timer(0.8, lambda: y.on_stop(m.EmergencyStop(reason="test", stamp_ns=time.time_ns()))).start()
    t0 = time.monotonic()
    r = y(EXPOSURE)
    took = time.monotonic() - t0
    assert r.status == "error" and r.reason.startswith("halted:"), r
    assert took < 2.5 and fake.execstate == "stopped"
    halted = [x for s, t, x in y.bus.published if t == "stopped"]
    assert halted and halted[0].halted and halted[0].during_motion and halted[0].backend == "yumi"
    assert y(EXPOSURE).reason.startswith("halted: emergency stop in force")


# --- the real cell (opt-in) -------------------------------------------------------------------------
@pytest.mark.hardware
def test_real_controller_answers():
    url = os.environ.get("SGTM_RWS_URL")
    if not url:
        pytest.skip("SGTM_RWS_URL not set")
    ctl = Controller(url, os.environ.get("SGTM_RWS_USER"), os.environ.get("SGTM_RWS_PASSWORD"))
    assert ctl.controller_state() in ("motoron", "motoroff", "guardstop", "emergencystop", "emergencystopreset", "init")
    for a in (0, 1):
        q = ctl.joints(a)
        assert q.shape == (7,) and np.isfinite(q).all()
        assert ik.home(a).shape == (7,)


# --- the service process on the bus, the fake as its controller -------------------------------------
class _Lines:
    """A terminal's standard input: the lines given, one per readline."""

    def __init__(self, *lines: str):
        self.lines = list(lines)

    def readline(self) -> str:
        return self.lines.pop(0) if self.lines else ""


def test_the_yumi_motion_service_on_the_bus_asks_its_operator_and_obeys_sgtm_stop(router):
    """`python -m services.motion --backend yumi --confirm-reset bus` (as `sgtm up --profile
    real` runs it) as its own process on a real bus: a reset waits for the operator's answer to
    `sgtm run`'s prompt (declined: the reset fails; Enter: it is done), a primitive runs on the
    fake, and `sgtm stop` mid-motion reaches the controller as an RWS stop (the time from the
    stop's publish to that request is what bench/estop.py --backend yumi measures)."""
    import io

    from services.bus import Bus
    from sgtm.run import ResetPrompt
    from sgtm.stop import stop as sgtm_stop
    from tests.conftest import PY, spawn, wait_services
    from tests.conftest import stop as stop_process

    fake = FakeController(time_scale=1.0)  # moves take their \\T in wall time: there is a motion to stop
    p = spawn([PY, "-m", "services.motion", "--backend", "yumi", "--controller", fake.url, "--confirm-reset", "bus",
               "--bus", router, "--cell", "yumi-bus"])
    try:
        with Bus(router, cell="yumi-bus", name="test") as bus, Bus(router, cell="yumi-bus", name="client") as client:
            wait_services(bus, ["motion"], [p], timeout=120)
            robots = []
            bus.subscribe_typed("motion", "robot", robots.append)
            said = io.StringIO()
            ResetPrompt(client, stdin=_Lines("n\n", "\n"), out=said)  # `sgtm run`'s, on its own bus
            r = bus.call("motion", m.ResetWorld(id="", tier=2, seed=1_000_007), timeout=60)
            assert r.status == "error" and r.reason == "failed: no operator confirmed the cable is laid out", r.reason
            r = bus.call("motion", m.ResetWorld(id="", tier=1, seed=1_000_000), timeout=60)
            assert r.status == "ok" and r.epoch, r.reason
            assert said.getvalue().count("Lay the cable out") == 2 and "tier 2, seed 1000007" in said.getvalue()
            done = []
            t = threading.Thread(target=lambda: done.append(bus.call("motion", m.Exposure(
                id="", grasp=EXPOSURE.grasp, target=EXPOSURE.target, epoch=r.epoch), timeout=60)))
            t.start()
            time.sleep(1.0)
            h = sgtm_stop(bus, reason="test", wait_s=5.0)
            t.join(30)
            assert h is not None and h.halted and h.backend == "yumi", h
            assert done and done[0].status == "error" and done[0].reason.startswith("halted:"), done
            assert fake.stop_ns, fake.requests
            print(f"stop publish -> RWS stop request: {(fake.stop_ns[0] - h.stop_stamp_ns) / 1e6:.1f} ms")
            assert 0 < fake.stop_ns[0] - h.stop_stamp_ns < 1e9
            assert robots and robots[-1].joints_valid == (True, True)
            held = bus.call("motion", m.Exposure(id="", grasp=EXPOSURE.grasp, target=EXPOSURE.target, epoch=r.epoch),
                            timeout=30)
            assert held.reason.startswith("halted: emergency stop in force")
            sgtm_stop(bus, release=True)
    finally:
        stop_process(p)
        fake.close()


# --- the fake cell: the fake controller's programs on the simulated cable -----------------------------
def test_the_fake_cells_world_follows_the_programs():
    """tests/fake_cell.py's WorldController (what closes the loop in tests/sgtm/test_closed_loop_yumi.py):
    an exposure planned by the yumi backend and executed on the fake moves the simulation's
    gripper there, closes it on the cable, drags the cable, and publishes the world after it."""
    from tests.fake_cell import WorldController

    bus = StubBus()
    bus.subscribe_typed = lambda *a: None
    cell = WorldController(bus, tier=1, seed=1_000_002)
    try:
        P0 = cell.world.cable_points().copy()
        end = P0[0] if P0[0][1] > P0[-1][1] else P0[-1]  # an endpoint (the test may read the world: it is evaluation)
        grasp = (float(end[0]), float(end[1]), 0.01)
        target = (float(np.clip(end[0] * 0.8, -0.4, 0.4)), float(np.clip(end[1] - 0.1, -0.25, 0.25)), 0.01)
        y = YumiMotion(bus, Controller(cell.url, timeout_s=2.0))
        r = y(m.Exposure(id="fx", grasp=grasp, target=target))
        assert r.status == "ok", r.reason
        assert [(g[1], g[2]) for g in cell.grasps] == [("pinch", True)], cell.grasps
        states = [x for s, t, x in bus.published if t == "state"]
        assert len(states) == 2 and states[-1].seq == 2 and states[-1].seed == 1_000_002  # laid out, then moved
        P1 = states[-1].cable.numpy()
        moved = np.linalg.norm(P1 - P0, axis=1)
        print(f"fake cell: cable moved up to {moved.max() * 1000:.0f} mm; grippers at home "
              f"{np.round(cell.world.hand_pose(0)[0], 3).tolist()}")
        assert moved.max() > 0.05
    finally:
        cell.close()
