"""The paper's manipulation primitives on the simulated world, each one command of the schemas.

Every grasp point comes in the command: nothing here looks at the cable to choose a target
(the grippers' own physics decides whether a grasp closes on cable or on nothing). A command
outside the arms' reach or the speed limits is refused before anything moves. Each primitive
returns the robot time it took: the simulated seconds of its motion at YuMi-like speeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas import messages as m
from services.robot import ARM_Z_MAX, DEFAULT_SPEED, MAX_SEPARATION, MIN_LIFT_Z, WORKSPACE_CENTRE, reachable
from services.world.world import Unreachable, World

ARMS = ("left", "right")
LIFT_CLEAR = 0.05  # how high a gripper carries the cable when it drags it (exposure)
LAYOUT_Z = 0.02  # the height at which a gripper lets the cable go on the table


class Refusal(ValueError):
    """The command is not executed; the reason says why."""


@dataclass
class Outcome:
    robot_time_s: float = 0.0
    grasped: list[bool] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _p(xyz) -> np.ndarray:
    a = np.asarray(xyz, float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise Refusal(f"point {xyz!r} is not a finite (x, y, z)")
    return a


def _need_reach(arm: str, xyz: np.ndarray, what: str) -> None:
    if not reachable(arm, xyz):
        raise Refusal(f"{what} {np.round(xyz, 3).tolist()} is out of the {arm} arm's reach")


def _pick_arms(a: np.ndarray, b: np.ndarray, first_arm: str | None) -> tuple[str, str]:
    """Which arm takes point `a` and which `b`: as asked, else the pairing both arms reach,
    preferring the left arm for the point further left."""
    if first_arm:
        other = ARMS[1 - ARMS.index(first_arm)]
        return first_arm, other
    options = [("left", "right"), ("right", "left")]
    if a[0] > b[0]:
        options.reverse()
    for arm_a, arm_b in options:
        if reachable(arm_a, a) and reachable(arm_b, b):
            return arm_a, arm_b
    return options[0]


def _clamp_height(z: float) -> float:
    return float(min(max(z, LAYOUT_Z), ARM_Z_MAX - 0.01))


def _release_and_home(world: World, out: Outcome, arms=ARMS) -> None:
    for arm in arms:
        out.robot_time_s += world.home(arm)


def _pull_targets(pa: np.ndarray, pb: np.ndarray, separation: float, lift: float, arm_a: str, arm_b: str
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Where the grippers go to stand `separation` apart along their own axis, lifted by
    `lift`, sharing the pull between them as far as each arm reaches."""
    axis = pa[:2] - pb[:2]
    n = np.linalg.norm(axis)
    axis = axis / n if n > 1e-6 else np.array([1.0, 0.0])
    mid = 0.5 * (pa[:2] + pb[:2])
    z = _clamp_height(max(pa[2], pb[2]) + lift)
    # try symmetric, then shift the midpoint toward the arm that has room
    for shift in np.linspace(0.0, 0.5, 11):
        for sgn in (1.0, -1.0):
            c = mid + sgn * shift * separation * axis
            ta = np.array([*(c + 0.5 * separation * axis), z])
            tb = np.array([*(c - 0.5 * separation * axis), z])
            if reachable(arm_a, ta) and reachable(arm_b, tb):
                return ta, tb
    raise Refusal(f"the grippers cannot stand {separation:.2f} m apart along this axis within reach")


def cage_pinch_dilation(world: World, cage, pinch, separation: float, cage_arm: str | None, lift: float,
                        wrist_amp: float, wrist_hz: float, layout_forward: float) -> Outcome:
    c, p = _p(cage), _p(pinch)
    if not 0.0 < separation <= MAX_SEPARATION:
        raise Refusal(f"separation {separation:.3f} m outside (0, {MAX_SEPARATION}] m")
    if not 0.0 <= lift <= 0.2:
        raise Refusal(f"lift {lift} m outside [0, 0.2] m")
    if abs(wrist_amp) > 1.0 or not 0.0 <= wrist_hz <= 6.0:
        raise Refusal("wrist motion beyond the wrist's limits (|amplitude| <= 1 rad, 0..6 Hz)")
    arm_c, arm_p = _pick_arms(c, p, cage_arm)
    _need_reach(arm_c, c, "cage point")
    _need_reach(arm_p, p, "pinch point")
    tc, tp = _pull_targets(c, p, separation, lift, arm_c, arm_p)
    fwd = np.array([0.0, layout_forward, 0.0])
    lay_c, lay_p = tc + fwd, tp + fwd
    lay_c[2] = lay_p[2] = LAYOUT_Z
    if not (reachable(arm_c, lay_c) and reachable(arm_p, lay_p)):
        # lay down where they stand if forward is out of reach
        lay_c, lay_p = np.array([*tc[:2], LAYOUT_Z]), np.array([*tp[:2], LAYOUT_Z])

    up = {arm_c: np.array([*c[:2], tc[2]]), arm_p: np.array([*p[:2], tp[2]])}
    for arm, xyz in up.items():
        _need_reach(arm, xyz, "lift")
    out = Outcome()
    g = world.pinch(arm_p, p)  # secure the knot first, then the cage on the free-end side
    out.robot_time_s += g.time
    out.grasped.append(g.success)
    g2 = world.cage(arm_c, c)
    out.robot_time_s += g2.time
    out.grasped.append(g2.success)
    if not g.success:
        out.notes.append(f"pinch: {g.reason}")
    if not g2.success:
        out.notes.append(f"cage: {g2.reason}")
    # the motion goes on whatever the grasps did, as on the robot
    out.robot_time_s += world.move_arms(up, DEFAULT_SPEED)
    out.robot_time_s += world.move_arms({arm_c: tc, arm_p: tp}, DEFAULT_SPEED, wrist_amp=wrist_amp, wrist_hz=wrist_hz)
    out.robot_time_s += world.move_arms({arm_c: lay_c, arm_p: lay_p}, DEFAULT_SPEED)
    _release_and_home(world, out, (arm_c, arm_p))
    return out


def _highest_reachable(arm: str, p: np.ndarray, z: float) -> np.ndarray:
    """Straight up from a grasp, as high as `z` or as the arm reaches there."""
    while z > MIN_LIFT_Z and not reachable(arm, np.array([p[0], p[1], z])):
        z -= 0.01
    return np.array([p[0], p[1], z])


def reidemeister_path(left, right, lift: float, spread: float) -> list[dict[str, np.ndarray]]:
    """Waypoints of a Reidemeister move after the grasps: up and out into a large U, then
    the wide U-shaped lay-out. Every waypoint is checked for reach before anything moves."""
    l, r = _p(left), _p(right)
    if not 0.05 <= lift <= ARM_Z_MAX:
        raise Refusal(f"lift {lift} m outside [0.05, {ARM_Z_MAX}] m")
    if not 0.1 <= spread <= MAX_SEPARATION:
        raise Refusal(f"spread {spread} m outside [0.1, {MAX_SEPARATION}] m")
    z = _clamp_height(lift)
    yc = float(WORKSPACE_CENTRE[1])  # pull toward the middle of the table, in front of the robot
    half = spread / 2
    while half > 0.05 and not (reachable("left", np.array([-half, yc, z])) and reachable("right", np.array([half, yc, z]))):
        half -= 0.01  # as wide as the arms allow
    rise = {"left": _highest_reachable("left", l, z), "right": _highest_reachable("right", r, z)}
    out_ = {"left": np.array([-half, yc, z]), "right": np.array([half, yc, z])}
    yl = 0.2
    while yl > yc and not (reachable("left", np.array([-half, yl, LAYOUT_Z])) and reachable("right", np.array([half, yl, LAYOUT_Z]))):
        yl -= 0.02
    lay = {"left": np.array([-half, yl, LAYOUT_Z]), "right": np.array([half, yl, LAYOUT_Z])}
    path = [rise, out_, lay]
    for wp in path:
        for arm, xyz in wp.items():
            _need_reach(arm, xyz, "Reidemeister waypoint")
    return path


def _grasp_both(world: World, left: np.ndarray, right: np.ndarray, out: Outcome) -> None:
    _need_reach("left", left, "left grasp")
    _need_reach("right", right, "right grasp")
    for arm, xyz in (("left", left), ("right", right)):
        g = world.pinch(arm, xyz)
        out.robot_time_s += g.time
        out.grasped.append(g.success)
        if not g.success:
            out.notes.append(f"{arm}: {g.reason}")


def reidemeister_move(world: World, left, right, lift: float, spread: float) -> Outcome:
    path = reidemeister_path(left, right, lift, spread)
    out = Outcome()
    _grasp_both(world, _p(left), _p(right), out)
    for wp in path:
        out.robot_time_s += world.move_arms(wp, DEFAULT_SPEED)
    _release_and_home(world, out)
    return out


def incremental_reidemeister_stage(world: World, left, right, stage: int, n_stages: int, lift: float, spread: float) -> Outcome:
    """Stage 0 grasps and rises; stages 1..n-2 go a share of the way out; the last lays the
    cable out and lets go. The policy looks at the cable between stages."""
    if not 2 <= n_stages <= 10 or not 0 <= stage < n_stages:
        raise Refusal(f"stage {stage} of {n_stages}: need 2 <= n_stages <= 10 and 0 <= stage < n_stages")
    path = reidemeister_path(left, right, lift, spread)
    out = Outcome()
    if stage == 0:
        _grasp_both(world, _p(left), _p(right), out)
        out.robot_time_s += world.move_arms(path[0], DEFAULT_SPEED)
        return out
    held = [world.grip_state(a)["mode"] for a in ARMS]
    if stage < n_stages - 1:
        f = stage / (n_stages - 1)
        wp = {a: path[0][a] + f * (path[1][a] - path[0][a]) for a in ARMS}
        out.robot_time_s += world.move_arms(wp, DEFAULT_SPEED)
        out.notes.append(f"holding: {held}")
        return out
    out.robot_time_s += world.move_arms(path[1], DEFAULT_SPEED)
    out.robot_time_s += world.move_arms(path[2], DEFAULT_SPEED)
    _release_and_home(world, out)
    return out


def exposure(world: World, grasp, target, arm: str | None) -> Outcome:
    g, t = _p(grasp), _p(target)
    arm = arm or ("left" if reachable("left", g) and (g[0] <= 0 or not reachable("right", g)) else "right")
    _need_reach(arm, g, "exposure grasp")
    t = np.array([t[0], t[1], max(t[2], LAYOUT_Z)])
    lifted = [np.array([*g[:2], g[2] + LIFT_CLEAR]), np.array([*t[:2], t[2] + LIFT_CLEAR])]
    for xyz, what in ((t, "exposure target"), (lifted[0], "exposure lift"), (lifted[1], "exposure carry")):
        _need_reach(arm, xyz, what)
    out = Outcome()
    res = world.pinch(arm, g)
    out.robot_time_s += res.time
    out.grasped.append(res.success)
    if not res.success:
        out.notes.append(res.reason)
    out.robot_time_s += world.move(arm, lifted[0], DEFAULT_SPEED)
    out.robot_time_s += world.move(arm, lifted[1], DEFAULT_SPEED)
    out.robot_time_s += world.move(arm, t, DEFAULT_SPEED)
    _release_and_home(world, out, (arm,))
    return out


def execute(world: World, cmd: m.Message) -> m.PrimitiveResult:
    """Run one primitive command; refusals and grasp misses come back in the result."""
    tag = cmd.__struct_config__.tag
    try:
        if isinstance(cmd, m.CagePinchDilation):
            o = cage_pinch_dilation(world, cmd.cage, cmd.pinch, cmd.separation_m, cmd.cage_arm, cmd.lift_m,
                                    cmd.wrist_amplitude_rad, cmd.wrist_frequency_hz, cmd.layout_forward_m)
        elif isinstance(cmd, m.PartialCagePinchDilation):
            if not 0.0 < cmd.extra_m <= 0.2:
                raise Refusal(f"extra {cmd.extra_m} m outside (0, 0.2] m")
            sep = float(np.linalg.norm(np.asarray(cmd.cage)[:2] - np.asarray(cmd.pinch)[:2])) + cmd.extra_m
            o = cage_pinch_dilation(world, cmd.cage, cmd.pinch, sep, cmd.cage_arm, cmd.lift_m, 0.0, 0.0, 0.0)
        elif isinstance(cmd, m.ReidemeisterMove):
            o = reidemeister_move(world, cmd.left_grasp, cmd.right_grasp, cmd.lift_m, cmd.spread_m)
        elif isinstance(cmd, m.IncrementalReidemeisterStage):
            o = incremental_reidemeister_stage(world, cmd.left_grasp, cmd.right_grasp, cmd.stage, cmd.n_stages,
                                               cmd.lift_m, cmd.spread_m)
        elif isinstance(cmd, m.Exposure):
            o = exposure(world, cmd.grasp, cmd.target, cmd.arm)
        elif isinstance(cmd, m.ResetWorld):
            if cmd.tier not in (1, 2, 3) or cmd.seed < 0:
                raise Refusal(f"no initial state for tier {cmd.tier}, seed {cmd.seed} (tiers 1-3, seeds >= 0)")
            world.reset(cmd.tier, cmd.seed)
            o = Outcome()
        else:
            raise Refusal(f"{tag} is not a primitive")
    except (Refusal, Unreachable) as e:
        return m.PrimitiveResult(id=cmd.id, primitive=tag, status="error", reason=f"refused: {e}")
    return m.PrimitiveResult(id=cmd.id, primitive=tag, status="ok", reason="; ".join(o.notes),
                             robot_time_s=round(o.robot_time_s, 6), grasped=o.grasped)
