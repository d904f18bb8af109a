"""The reach map (services/robot/reachmap.py) is the YuMi's IK, tabulated: sampled grid points
agree with a fresh solve; the full rebuild equals the stored map (slow)."""
import numpy as np
import pytest

from services.robot import ik, reachable, reachmap


def test_sampled_grid_points_agree_with_ik():
    ok = reachmap.load()
    rng = np.random.default_rng(3)
    for _ in range(12):
        a, i, j, k = (int(rng.integers(n)) for n in ok.shape)
        p = (reachmap.XS[i], reachmap.YS[j], reachmap.ZS[k])
        assert (ik.check(a, p) is None) == ok[a, i, j, k], (a, p)


def test_lookup_is_conservative_and_vectorised():
    ok = reachmap.load()
    # a cell counts only when all 8 corners are reachable: knock one corner out, the cell goes
    i, j, k = 10, 6, 1  # x -0.15, y -0.125, z 0.03: well inside the left arm's reach
    p = np.array([reachmap.XS[i] + 0.02, reachmap.YS[j] + 0.02, reachmap.ZS[k] + 0.01])
    assert ok[0, i:i + 2, j:j + 2, k:k + 2].all() and reachmap.reachable(0, p)
    saved = ok[0, i + 1, j + 1, k + 1]
    try:
        ok[0, i + 1, j + 1, k + 1] = False
        assert not reachmap.reachable(0, p)
    finally:
        ok[0, i + 1, j + 1, k + 1] = saved
    P = np.array([p, (-0.58, 0.40, 0.0035), (0.0, 0.0, 2.0)])
    assert reachable("left", P).tolist() == [True, False, False]
    assert reachable(0, p) is True


def test_table_coverage():
    """Share of the table (1.2 m x 0.75 m, 1 cm above the top) at least one arm reaches."""
    from services.world.reach import table_coverage
    assert 0.8 < table_coverage() < 0.9  # measured 0.84


@pytest.mark.slow
def test_rebuild_equals_the_stored_map():
    assert np.array_equal(reachmap.build(log=lambda m: None), reachmap.load())


def test_one_point_agrees_with_the_array_path():
    rng = np.random.default_rng(5)
    P = rng.uniform([-0.7, -0.45, -0.01], [0.7, 0.45, 0.5], (3000, 3))
    # points on the grid's planes too, where the lookup reads one plane only
    P[:1000, 0] = rng.choice(reachmap.XS, 1000)
    P[500:1500, 2] = rng.choice(reachmap.ZS, 1000)
    for arm in (0, 1):
        many = reachable(arm, P)
        assert many.dtype == bool and 0.2 < many.mean() < 0.8
        assert [reachable(arm, p) for p in P] == many.tolist()
    assert reachable(0, (float("nan"), 0.0, 0.05)) is False
