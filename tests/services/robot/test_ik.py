"""IK of the YuMi model with mink: round trips FK(IK(p)) over the table points the policy uses,
joint limits kept, unreachable points and joint jumps refused with a reason."""
import numpy as np
import pytest

from services.robot import ik, yumi

# grasps on the cable (z = its centre line) and lifts (MIN_LIFT_Z and a little over), over each
# arm's side of the foam and some way across the centre line
GRID = [(x, y, z) for x in np.arange(-0.45, 0.151, 0.1) for y in (-0.3, -0.15, 0.0, 0.15) for z in (0.0035, 0.07)]


@pytest.mark.parametrize("arm", [0, 1])
def test_round_trip_over_the_table(arm):
    for x, y, z in GRID:
        p = np.array([x if arm == 0 else -x, y, z])
        sol = ik.solve(arm, p)
        q = sol.q
        lim = yumi.arm_limits(arm)
        assert ((q >= lim[:, 0] - 1e-9) & (q <= lim[:, 1] + 1e-9)).all(), (p, q)
        got, R = yumi.tool_pose(arm, q)  # FK independent of the solver's own bookkeeping
        assert np.linalg.norm(got - p) < 1e-3, (p, got)
        assert np.degrees(np.arccos(min(1.0, -R[2, 2]))) < 1.0, p


@pytest.mark.parametrize("p", [(-0.3, 0.7, 0.05), (-1.0, 0.0, 0.05), (-0.3, -0.1, 0.9), (0.55, 0.3, 0.01)])
def test_far_points_refused_with_reason(p):
    with pytest.raises(ik.Unreachable, match=r"out of the left arm.s joint limits \(its wrist would be .* from the shoulder"):
        ik.solve(0, p)


def test_folded_point_refused_by_the_solver():
    """Within the arm's length but too close under the shoulder to point down: every seed stalls."""
    with pytest.raises(ik.Unreachable, match=r"out of the left arm.s joint limits \(nearest tool pose .* mm off"):
        ik.solve(0, (-0.1, -0.15, 0.12))


def test_non_finite_refused():
    with pytest.raises(ik.Unreachable, match="not a finite"):
        ik.solve(1, (0.2, float("nan"), 0.05))


def test_path_and_joint_jump():
    line = np.linspace((-0.3, -0.2, 0.07), (-0.1, 0.1, 0.07), 15)
    qs = ik.solve_path(0, line)
    assert qs.shape == (15, 7) and np.abs(np.diff(qs, axis=0)).max() < ik.MAX_JUMP
    with pytest.raises(ik.Unreachable, match="would jump"):
        ik.solve_path(0, [(-0.45, -0.3, 0.05), (0.1, 0.2, 0.05)])
