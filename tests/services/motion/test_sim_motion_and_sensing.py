"""The sim motion and sensing services as real processes on a real bus, with real physics."""

from __future__ import annotations

import numpy as np
import pytest

import schemas as s
from services.bus import Bus
from tests.conftest import PY, spawn, stop, wait_services, wait_until


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from tests.conftest import free_port, wait_router

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = [spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint])]
    wait_router(endpoint)
    procs.append(spawn([PY, "-m", "services.motion", "--cell", "sim", "--tier", "1", "--seed", "1000000"], endpoint=endpoint))
    procs.append(spawn([PY, "-m", "services.sensing", "--cell", "sim"], endpoint=endpoint))
    bus = Bus(endpoint, cell="sim", name="test")
    states, truths, robots = [], [], []
    bus.subscribe_typed("motion", "state", states.append)
    bus.subscribe_typed("motion", "truth", truths.append)
    bus.subscribe_typed("motion", "robot", robots.append)
    try:
        wait_services(bus, ["motion", "sensing"], procs)
        yield bus, states, truths, robots
    finally:
        bus.close()
        outs = [stop(p) for p in reversed(procs)]
        for p, out in zip(reversed(procs), outs):
            assert p.returncode == 0, out


def test_reset_publishes_state_and_truth_then_sensing_renders_it(cell):
    bus, states, truths, robots = cell
    r = bus.call("motion", s.ResetWorld(id="", tier=2, seed=1_000_001), timeout=180)
    assert r.status == "ok" and r.state_seq >= 1
    # the robot's state of the same step: the grippers home, both arms solved within limits
    robot = wait_until(lambda: next((x for x in robots if x.seq == r.state_seq), None), 10, what="robot state")
    assert robot.joints_valid == (True, True) and robot.gripper_mode == ("open", "open") and len(robot.joints) == 14
    truth = wait_until(lambda: next((t for t in truths if t.seq == r.state_seq), None), 10, what="truth")
    state = wait_until(lambda: next((x for x in states if x.seq == r.state_seq), None), 10, what="state")
    assert truth.knots == 2 and state.tier == 2 and state.seed == 1_000_001
    f = bus.call("sensing", s.FrameRequest(id="", min_state_seq=r.state_seq), timeout=60)
    rgb, depth = f.image(), f.depth_m()
    from services.world import phoxi

    assert rgb.shape == (phoxi.HEIGHT, phoxi.WIDTH, 3) and depth.shape == (phoxi.HEIGHT, phoxi.WIDTH) and f.source == "mujoco"
    # the cable is where the state says: bright pixels at its projected centre line
    K = f.intrinsics
    T = np.linalg.inv(np.asarray(f.camera_pose))
    P = state.cable.numpy()
    c = P @ T[:3, :3].T + T[:3, 3]
    uv = np.stack([K.fx * c[:, 0] / c[:, 2] + K.cx, K.fy * c[:, 1] / c[:, 2] + K.cy], 1).round().astype(int)
    grey = rgb.mean(2)
    # the frame's pose is the calibrated one, off the true one by up to ~9 mm at the table (~10 px)
    w = 12
    on = [grey[v - w:v + w + 1, u - w:u + w + 1].max() for u, v in uv if w <= u < K.width - w and w <= v < K.height - w]
    assert np.median(on) > np.median(grey) + 60
    # the same state renders the same frame
    f2 = bus.call("sensing", s.FrameRequest(id="", min_state_seq=r.state_seq), timeout=60)
    assert f2.rgb.data == f.rgb.data and f2.depth.data == f.depth.data


def test_out_of_reach_is_refused_and_nothing_moves(cell):
    bus, states, _, _ = cell
    before = states[-1]
    r = bus.call("motion", s.Exposure(id="", grasp=(0.0, 0.9, 0.01), target=(0.0, 0.0, 0.02)), timeout=60)
    assert r.status == "error" and "past the workspace" in r.reason and r.robot_time_s == 0.0
    r = bus.call("motion", s.Exposure(id="", grasp=(0.0, 0.42, 0.01), target=(0.0, 0.0, 0.02)), timeout=60)
    assert r.status == "error" and "out of the" in r.reason and r.robot_time_s == 0.0
    after = wait_until(lambda: states[-1] if states[-1].seq == r.state_seq else None, 10, what="state")
    np.testing.assert_array_equal(after.cable.numpy(), before.cable.numpy())


def test_malformed_command_gets_error_reply(cell):
    bus, _, _, _ = cell
    import msgpack

    got = []
    bus.subscribe(bus.key("motion", "rep"), lambda k, p: got.append(s.decode(p, s.ErrorReply | s.PrimitiveResult | s.Pong)))
    bus.put(bus.key("motion", "req"), msgpack.packb({"type": "ResetWorld/1", "id": "bad:1", "tier": "x", "seed": 1}))
    err = wait_until(lambda: next((g for g in got if g.id == "bad:1"), None), 10, what="error reply")
    assert isinstance(err, s.ErrorReply) and err.kind == "malformed" and "tier" in err.reason
    assert isinstance(bus.call("motion", s.Ping(id=""), timeout=10), s.Pong)


def test_reidemeister_move_over_the_bus_reports_robot_time(cell):
    bus, states, truths, _ = cell
    r0 = bus.call("motion", s.ResetWorld(id="", tier=1, seed=1_000_002), timeout=180)
    P = wait_until(lambda: next((x for x in states if x.seq == r0.state_seq), None), 10, what="state").cable.numpy()
    a, b = grasp(P[4]), grasp(P[-5])  # a test may aim with the true state; the policy never does
    left, right = (a, b) if a[0] <= b[0] else (b, a)
    r = bus.call("motion", s.ReidemeisterMove(id="", left_grasp=tuple(left), right_grasp=tuple(right)), timeout=300)
    assert r.status == "ok", r.reason
    assert r.grasped == [True, True]
    assert 3.0 < r.robot_time_s < 30.0
    after = wait_until(lambda: next((x for x in states if x.seq == r.state_seq), None), 10, what="state")
    Q = after.cable.numpy()
    # laid out in a wide U: the two grasped points end up far apart, the knot kept (it tightens)
    assert np.linalg.norm(Q[4, :2] - Q[-5, :2]) > 0.5
    assert wait_until(lambda: next((t for t in truths if t.seq == r.state_seq), None), 10, what="truth").knots == 1


def grasp(vertex) -> tuple:
    """A grasp at a cable vertex, no lower than the floor of motion safety (a vertex sunk into
    the foam is; the policy's grasp points never are)."""
    from services.robot.safety import FLOOR_Z

    return (float(vertex[0]), float(vertex[1]), max(float(vertex[2]), FLOOR_Z))


def _on_table(p) -> bool:
    from services.world.model import TABLE_HALF_X, TABLE_HALF_Y

    return abs(p[0]) <= TABLE_HALF_X and abs(p[1]) <= TABLE_HALF_Y and p[2] > -0.005


def test_exposure_brings_a_hanging_end_back_onto_the_table(cell):
    bus, states, truths, _ = cell
    r0 = bus.call("motion", s.ResetWorld(id="", tier=1, seed=1_000_004), timeout=180)
    P = wait_until(lambda: next((x for x in states if x.seq == r0.state_seq), None), 10, what="state").cable.numpy()
    end = 0 if P[0][0] > P[-1][0] else len(P) - 1  # the end nearer the right edge
    # drag that end over the right edge of the table (as far as the workspace goes) and let it fall
    r1 = bus.call("motion", s.Exposure(id="", grasp=grasp(P[end]), target=(0.645, -0.15, 0.03), arm="right"), timeout=300)
    assert r1.status == "ok" and r1.grasped == [True], r1.reason
    Q = wait_until(lambda: next((x for x in states if x.seq == r1.state_seq), None), 10, what="state").cable.numpy()
    assert not _on_table(Q[end]), Q[end]
    t1 = wait_until(lambda: next((t for t in truths if t.seq == r1.state_seq), None), 10, what="truth")
    assert t1.outside_workspace > 0
    # pull the segment that leaves the table back toward the centre
    k = next(i for i in (range(len(Q)) if end == 0 else range(len(Q) - 1, -1, -1)) if _on_table(Q[i]) and abs(Q[i][0]) < 0.45)
    r2 = bus.call("motion", s.Exposure(id="", grasp=grasp(Q[k]), target=(0.05, -0.05, 0.02), arm="right"), timeout=300)
    assert r2.status == "ok" and r2.grasped == [True], r2.reason
    R = wait_until(lambda: next((x for x in states if x.seq == r2.state_seq), None), 10, what="state").cable.numpy()
    assert _on_table(R[end]), R[end]
    t2 = wait_until(lambda: next((t for t in truths if t.seq == r2.state_seq), None), 10, what="truth")
    assert t2.outside_workspace < t1.outside_workspace
