"""The simulated world (services/world): real physics, each test able to fail.

Fast tests use one knotted reset (tier 1) and a flat unknotted cable; slow ones
(`-m slow`) reset every tier over several seeds.
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from services.world import truth  # noqa: E402
from services.world import knots  # noqa: E402
from services.world import model as world_model  # noqa: E402
from services.world.reach import reachable, table_coverage  # noqa: E402
from services.world.world import GRASP_TOLERANCE, Unreachable, World  # noqa: E402


@pytest.fixture(scope="module")
def world():
    return World()


@pytest.fixture(scope="module")
def tier1(world):
    """Tier 1 seed 2 (a dense overhand near an end), reset twice from scratch."""
    world.reset(1, 2)
    a = world.data.qpos.copy()
    pa = world.cable_points()
    world.reset(0, 5, drop=False)     # something else in between
    world.reset(1, 2)
    b = world.data.qpos.copy()
    return a, b, pa


@pytest.fixture(scope="module")
def flat(world):
    """An unknotted cable laid flat and settled; tests restore it with set_state."""
    lay = knots.layout(0, 3)
    world._clear()
    world.set_cable(lay.points)
    world.settle(max_time=0.5, vel_tol=0.01)
    return world.get_state()


def _straight_vertex(P, arm):
    """A vertex on a straight stretch, reachable by `arm`, far from other strands."""
    best, score = None, -1.0
    for i in range(10, len(P) - 10):
        t1, t2 = P[i] - P[i - 2], P[i + 2] - P[i]
        c = np.dot(t1, t2) / (np.linalg.norm(t1) * np.linalg.norm(t2))
        if not reachable(arm, P[i]) or np.linalg.norm(P[i, :2] - world_model.ARM_BASES[arm, :2]) > 0.45:
            continue
        others = np.r_[0:max(0, i - 8), min(len(P), i + 9):len(P)]
        clear = np.linalg.norm(P[others, :2] - P[i, :2], axis=1).min()
        s = c + min(clear, 0.08) * 10
        if s > score:
            best, score = i, s
    assert best is not None
    return best


def test_reset_is_deterministic(tier1):
    a, b, _ = tier1
    assert np.array_equal(a, b)


def test_tier1_has_one_knot_after_settling(tier1):
    _, _, P = tier1
    kc = truth.count_knots(P)
    assert kc.count == 1 and kc.agreed, kc
    assert truth.strand_gap(P) > -0.001          # no strand sunk 1 mm into another


def test_knot_specs_are_balanced():
    from collections import Counter
    for tier in (1, 2, 3):
        c = Counter()
        for seed in range(48 if tier > 1 else 8):
            for k in knots.knot_specs(tier, seed):
                c[(k.type, k.size, k.placement)] += 1
        assert len(c) == 8 and max(c.values()) == min(c.values()), (tier, c)


def test_layout_is_flat_and_separated():
    lay = knots.layout(2, 1)
    P = lay.points
    assert P.shape == (world_model.N_VERT, 3)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert np.allclose(seg, world_model.SEG_LEN, rtol=0.02)
    assert P[:, 2].min() >= world_model.CABLE_RADIUS - 1e-9 and P[:, 2].max() < 0.04
    from services.world.geometry import min_nonadjacent_distance
    assert min_nonadjacent_distance(P, 3) >= 3 * world_model.CABLE_RADIUS
    assert truth.count_knots(P).count == 2


def test_a_series_too_long_for_the_cable_is_laid_again():
    """Tier 3, seed 1000044: the first two tries ran the last knot off the cable's end (2
    knots, closures disagreeing, before any physics ran); the layout takes the next try
    that holds all three knots."""
    lay = knots.layout(3, 1_000_044)
    kc = truth.count_knots(lay.points)
    assert lay.attempts == 3 and kc.count == 3 and kc.agreed
    assert min(a for a, _ in lay.knot_vertex_ranges) > 0 and max(b for _, b in lay.knot_vertex_ranges) < world_model.N_VERT - 1


def test_decoys_look_like_the_knots_and_are_none():
    """A decoy (training data only) is the knot's curve with every crossing descending: the
    same projection, within the strands' relaxing apart, and no knot."""
    from sgtm.datagen import decoys_of

    plain, decoy = knots.layout(2, 1), knots.layout(2, 1, decoys=(1,))
    assert [k.decoy for k in decoy.knots] == [False, True] and decoy.knot_vertex_ranges == plain.knot_vertex_ranges
    assert np.abs(decoy.points[:, :2] - plain.points[:, :2]).max() < 0.02
    assert truth.count_knots(decoy.points).count == 1 and truth.count_knots(knots.layout(2, 1, decoys=(0, 1)).points).count == 0
    assert decoys_of(3, 5, 0.0) == () and decoys_of(3, 5, 1.0) == (0, 1, 2) and decoys_of(3, 5, 0.5) == decoys_of(3, 5, 0.5)


def test_state_roundtrip_continues_identically(world, flat):
    world.set_state(flat)
    world.advance(0.1)
    s = world.get_state()
    world.advance(0.1)
    a = world.cable_points()
    world.set_state(s)
    world.advance(0.1)
    assert np.array_equal(a, world.cable_points())


def test_pinch_holds(world, flat):
    world.set_state(flat)
    P = world.cable_points()
    arm = 0 if P[70, 0] < 0 else 1
    i = _straight_vertex(P, arm)
    g = world.pinch(arm, P[i, :2])
    assert g.success, g
    hand, _ = world.hand_pose(arm)
    world.move(arm, hand + [0, 0, 0.10], speed=0.4)
    world.advance(0.3)
    Q = world.cable_points()
    k = g.segment
    grasped = 0.5 * (Q[k] + Q[k + 1])
    hand, _ = world.hand_pose(arm)
    assert np.linalg.norm(grasped - hand) < 0.012          # still in the jaws
    assert grasped[2] > 0.09                                # lifted with the hand
    assert Q[max(0, k - 3), 2] > 0.03 and Q[min(world_model.N_SEG, k + 4), 2] > 0.03
    world.release(arm)
    world.advance(0.4)
    assert world.cable_points()[k, 2] < 0.03                # and falls when released


def test_cage_lets_the_cable_slide(world, flat):
    world.set_state(flat)
    P = world.cable_points()
    arm = 0 if P[70, 0] < 0 else 1
    i = _straight_vertex(P, arm)
    g = world.cage(arm, P[i, :2])
    assert g.success, g
    hand, yaw = world.hand_pose(arm)
    world.move(arm, hand + [0, 0, 0.03], speed=0.2)
    Q = world.cable_points()
    assert Q[g.segment, 2] > 0.015                          # the cage lifts the cable
    s0 = _arc_at(world)
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    hand, _ = world.hand_pose(arm)
    target = hand + 0.10 * axis
    if not reachable(arm, target):
        target = hand - 0.10 * axis
    world.move(arm, target, speed=0.1)
    s1 = _arc_at(world)
    d, _, _, _ = world.nearest_cable_point(world.hand_pose(arm)[0])
    assert d < world_model.CAGE_INNER + 0.002                          # the cable is still in the cage
    assert abs(s1 - s0) > 0.03, (s0, s1)                     # ... but slid through it


def _cage_straight(world, flat):
    world.set_state(flat)
    P = world.cable_points()
    arm = 0 if P[70, 0] < 0 else 1
    i = _straight_vertex(P, arm)
    g = world.cage(arm, P[i, :2])
    assert g.success, g
    return arm, g


def test_caged_cable_lifted_and_pulled_fast_with_the_wrist_motion_stays_and_slides(world, flat):
    # the ring cage at YuMi speed (0.4 m/s) with the paper's wrist motion (0.35 rad, 3 Hz):
    # the thin-walled tube lost the cable here within 5 cm
    arm, g = _cage_straight(world, flat)
    hand, yaw = world.hand_pose(arm)
    world.move(arm, hand + [0, 0, 0.036], speed=0.4)
    assert world.cable_points()[g.segment, 2] > 0.02                  # lifted
    s0 = _arc_at(world)
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    hand, _ = world.hand_pose(arm)
    target = hand + 0.25 * axis
    if not reachable(arm, target):
        target = hand - 0.25 * axis
    world.move(arm, target, speed=0.4, wrist_amp=0.35, wrist_hz=3.0)
    d, k, _, c = world.nearest_cable_point(world.hand_pose(arm)[0])
    assert world.cage_holds(arm) and (world.ring_seg[arm] >= 0).all()
    assert d < world_model.CAGE_INNER + 0.002                                   # still in the cage
    assert c[2] > 0.02                                                # still lifted
    assert abs(_arc_at(world) - s0) > 0.05                            # and slid through it
    world.release(arm)
    assert not world.cage_holds(arm)
    assert np.abs(world.data.xfrc_applied).max() == 0.0


def test_the_free_end_slides_out_of_the_cage(world, flat):
    # the other arm pinches the cable 20 cm from the end; the cage, closed 8 cm from the
    # end, moves past the end: the cable slides through and the end comes out
    world.set_state(flat)
    P = world.cable_points()
    cage_arm = 0 if P[4, 0] < 0 else 1
    assert world.pinch(1 - cage_arm, P[11, :2], check=False).success
    g = world.cage(cage_arm, P[4, :2], check=False)
    assert g.success, g
    out = (P[0] - P[4]) / np.linalg.norm(P[0] - P[4])
    hand, _ = world.hand_pose(cage_arm)
    world.move(cage_arm, hand + 0.2 * out + [0, 0, 0.01], speed=0.4, check=False)
    assert not world.cage_holds(cage_arm)                  # the end has passed the rings
    world.release(cage_arm)
    world.release(1 - cage_arm)


def test_state_roundtrip_while_caged(world, flat):
    arm, g = _cage_straight(world, flat)
    hand, _ = world.hand_pose(arm)
    world.move(arm, hand + [0, 0, 0.03], speed=0.4)
    s = world.get_state()
    world.move(arm, hand + [0, 0.05, 0.03], speed=0.4, check=False)
    a = world.cable_points()
    world.set_state(s)
    world.move(arm, hand + [0, 0.05, 0.03], speed=0.4, check=False)
    assert np.array_equal(a, world.cable_points())
    world.release(arm)


def _arc_at(world):
    """Arc length along the cable of the point nearest the gripper's centre."""
    d, k, t, _ = world.nearest_cable_point(world.hand_pose(0 if world.mode[0] else 1)[0])
    return (k + t) * world_model.SEG_LEN


def test_grasp_far_from_the_cable_closes_on_nothing(world, flat):
    world.set_state(flat)
    P = world.cable_points()
    arm = 0 if P[70, 0] < 0 else 1
    i = _straight_vertex(P, arm)
    t = P[i + 1] - P[i - 1]
    n = np.array([-t[1], t[0]]) / np.linalg.norm(t[:2])
    target = P[i, :2] + 0.03 * n
    assert world.nearest_cable_point(target)[0] > GRASP_TOLERANCE
    g = world.pinch(arm, target)
    assert not g.success
    hand, _ = world.hand_pose(arm)
    world.move(arm, hand + [0, 0, 0.10])
    assert world.cable_points()[:, 2].max() < 0.02
    g = world.cage(arm, target)
    assert not g.success


def test_reach_and_refusal(world, flat):
    world.set_state(flat)
    assert 0.8 < table_coverage() < 0.9  # the YuMi reach map: 84% (the reach spheres said 94%)
    assert reachable("left", [-0.3, 0.0, 0.05]) and not reachable("left", [0.55, 0.35, 0.05])
    with pytest.raises(Unreachable):
        world.move("left", [0.55, 0.35, 0.05])
    with pytest.raises(Unreachable):
        world.move("right", [0.2, 0.0, 0.05], speed=5.0)


def test_ground_truth_outside_workspace():
    P = np.zeros((5, 3))
    P[:, 2] = world_model.CABLE_RADIUS
    P[1, 0] = 0.7                    # beyond the table's end
    P[2, 2] = -0.3                   # hanging below the table top
    P[3, :2] = [0.55, 0.36]          # on the table, far corner: out of reach
    off, far = truth.off_table(P), truth.out_of_reach(P)
    assert off.tolist() == [False, True, True, False, False]
    assert far[3] and not far[0] and far[2]


def test_render_shows_the_cable(world, flat):
    """The PhoXi's frame: the cable bright where its centre line projects (through the camera's
    true pose), the foam dark, depth where there is some agreeing with the geometry, holes as
    the real camera's; the same seeds render the same frame."""
    from services.world import phoxi
    from services.world.camera import Camera
    world.set_state(flat)
    cam = Camera(world)
    try:
        f = cam.render(seed=3)
        assert f.rgb.shape == (phoxi.HEIGHT, phoxi.WIDTH, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (phoxi.HEIGHT, phoxi.WIDTH) and f.depth.dtype == np.float32
        grey = f.rgb.mean(axis=2)
        H, W = grey.shape

        def seen(points, cls):  # which points project inside the frame onto a pixel of this class, and where
            uv = np.round(cam.project(points)).astype(int)
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
            ok[ok] = f.classes[uv[ok, 1], uv[ok, 0]] == cls
            return ok, uv[ok]

        P = world.cable_points()
        _, uv = seen(P, phoxi.CABLE)
        assert len(uv) > 50
        assert np.median(grey[uv[:, 1], uv[:, 0]]) > 140, np.median(grey[uv[:, 1], uv[:, 0]])
        # table points at least 4 cm from any strand are dark
        rng = np.random.default_rng(0)
        q = np.column_stack([rng.uniform(-0.45, 0.45, 400), rng.uniform(-0.33, 0.33, 400),
                             np.zeros(400)])
        far = q[np.linalg.norm(q[:, None, :2] - P[None, :, :2], axis=2).min(1) > 0.04]
        ok, uvq = seen(far, phoxi.FOAM)
        assert len(uvq) > 100 and np.median(grey[uvq[:, 1], uvq[:, 0]]) < 80
        # depth agrees with the geometry on the table where there is depth (a few mm of scatter)
        d, back = f.depth[uvq[:, 1], uvq[:, 0]], cam.depth_of(far[ok])
        assert 0.2 < (d == 0).mean() < 0.7  # holes in the foam, as the real camera's
        assert np.median(np.abs(d[d > 0] - back[d > 0])) < 0.005
        assert (f.depth[f.classes == phoxi.ROBOT] == 0).all()  # the robot's shiny shapes return no depth
        # the same seed renders the same frame; another seed looks different
        assert np.array_equal(cam.render(seed=3).rgb, f.rgb)
        assert not np.array_equal(cam.render(seed=4).rgb, f.rgb)
    finally:
        cam.close()


@pytest.mark.slow
@pytest.mark.parametrize("tier", [1, 2, 3])
def test_initial_states_keep_their_knots(tier):
    w = World()
    for seed in range(4):
        info = w.reset(tier, seed)
        P = w.cable_points()
        kc = truth.count_knots(P)
        assert kc.count == tier and kc.agreed, (tier, seed, kc, info.knots)
        assert truth.strand_gap(P) > -0.001
