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
from services.robot import ARM_Z_MAX, DEFAULT_SPEED, LAYOUT_Y, MAX_SEPARATION, MIN_LIFT_Z, WORKSPACE_CENTRE, in_workspace, \
    reachable, safety
from services.world.world import Halted, Unreachable, World

ARMS = ("left", "right")
LIFT_CLEAR = 0.05  # how high a gripper carries the cable when it drags it (exposure)
LAYOUT_Z = 0.02  # the height at which a gripper lets the cable go on the table


Refusal = safety.Unsafe  # the command is not executed; the reason says why (services/robot/safety.py)


@dataclass
class Outcome:
    robot_time_s: float = 0.0
    grasped: list[bool] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def took(self, g, what: str = "") -> bool:
        """Count a grasp (a World GraspResult): its time, whether it closed on cable, and
        why not, as `what: reason` (or the reason alone)."""
        self.robot_time_s += g.time
        self.grasped.append(g.success)
        if not g.success:
            self.notes.append(f"{what}: {g.reason}" if what else g.reason)
        return g.success


def _one_arm(g: np.ndarray, arm: str | None) -> str:
    """The arm for a one-armed grasp at `g`: as asked, else the left one for a point it reaches
    on its side (or that the right one does not reach), else the right one."""
    return arm or ("left" if reachable("left", g) and (g[0] <= 0 or not reachable("right", g)) else "right")


def _p(xyz) -> np.ndarray:
    """A commanded point: finite (x, y, z), over the workspace, no lower than the floor (its
    arm's reach is checked once the arm is chosen)."""
    a = np.asarray(xyz, float)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise Refusal(f"point {xyz!r} is not a finite (x, y, z)")
    r = np.round(a, 3).tolist()
    if not in_workspace(a):
        raise Refusal(f"point {r} is past the workspace (the table plus {safety.WORKSPACE_MARGIN} m)")
    if a[2] < safety.FLOOR_Z - 1e-9:
        raise Refusal(f"point {r} is below the floor (z >= {safety.FLOOR_Z} m: the table top plus the cable's radius)")
    return a


def _need_reach(arm: str, xyz: np.ndarray, what: str) -> None:
    safety.check_point(arm, xyz, what)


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


@dataclass
class CagePinchPlan:
    """A cage-pinch dilation's points, every one checked before anything moves: the arms,
    the grasps, straight up, the pull apart (with the wrist's motion) and the lay-down."""
    arm_c: str
    arm_p: str
    cage: np.ndarray
    pinch: np.ndarray
    up: dict[str, np.ndarray]
    pull: dict[str, np.ndarray]
    lay: dict[str, np.ndarray]
    wrist_amp: float
    wrist_hz: float


def plan_cage_pinch(cage, pinch, separation: float, cage_arm: str | None, lift: float, wrist_amp: float,
                    wrist_hz: float, layout_forward: float) -> CagePinchPlan:
    """The waypoints of a cage-pinch dilation (every motion backend's), or Refusal."""
    c, p = _p(cage), _p(pinch)
    safety.check_separation(separation)
    if not 0.0 <= lift <= 0.2:
        raise Refusal(f"lift {lift} m outside [0, 0.2] m")
    safety.check_wrist(wrist_amp, wrist_hz)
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
    return CagePinchPlan(arm_c, arm_p, c, p, up, {arm_c: tc, arm_p: tp}, {arm_c: lay_c, arm_p: lay_p},
                         wrist_amp, wrist_hz)


def cage_pinch_dilation(world: World, cage, pinch, separation: float, cage_arm: str | None, lift: float,
                        wrist_amp: float, wrist_hz: float, layout_forward: float) -> Outcome:
    pl = plan_cage_pinch(cage, pinch, separation, cage_arm, lift, wrist_amp, wrist_hz, layout_forward)
    out = Outcome()
    out.took(world.pinch(pl.arm_p, pl.pinch), "pinch")  # secure the knot first, then the cage on the free-end side
    out.took(world.cage(pl.arm_c, pl.cage), "cage")
    # the motion goes on whatever the grasps did, as on the robot
    out.robot_time_s += world.move_arms(pl.up, DEFAULT_SPEED)
    out.robot_time_s += world.move_arms(pl.pull, DEFAULT_SPEED, wrist_amp=wrist_amp, wrist_hz=wrist_hz)
    out.robot_time_s += world.move_arms(pl.lay, DEFAULT_SPEED)
    _release_and_home(world, out, (pl.arm_c, pl.arm_p))
    return out


def _highest_reachable(arm: str, p: np.ndarray, z: float) -> np.ndarray:
    """Straight up from a grasp, as high as `z` or as the arm reaches there."""
    while z > MIN_LIFT_Z and not reachable(arm, np.array([p[0], p[1], z])):
        z -= 0.01
    return np.array([p[0], p[1], z])


def reidemeister_path(left, right, lift: float, spread: float, layout: bool = True) -> list[dict[str, np.ndarray]]:
    """Waypoints of a Reidemeister move after the grasps: up and out into a large U, then
    the wide U-shaped lay-out (`layout`); without it (SGTM 1.0), out low over the table and
    let go there. Every waypoint is checked for reach before anything moves."""
    l, r = _p(left), _p(right)
    if not (0.05 if layout else LAYOUT_Z) <= lift <= ARM_Z_MAX:
        raise Refusal(f"lift {lift} m outside [{0.05 if layout else LAYOUT_Z}, {ARM_Z_MAX}] m")
    if not 0.1 <= spread <= MAX_SEPARATION:
        raise Refusal(f"spread {spread} m outside [0.1, {MAX_SEPARATION}] m")
    z = _clamp_height(lift)
    yc = float(WORKSPACE_CENTRE[1])  # pull toward the middle of the table, in front of the robot
    half = spread / 2
    while half > 0.05 and not (reachable("left", np.array([-half, yc, z])) and reachable("right", np.array([half, yc, z]))):
        half -= 0.01  # as wide as the arms allow
    rise = {"left": _highest_reachable("left", l, z), "right": _highest_reachable("right", r, z)}
    out_ = {"left": np.array([-half, yc, z]), "right": np.array([half, yc, z])}
    yl = LAYOUT_Y
    while yl > yc and not (reachable("left", np.array([-half, yl, LAYOUT_Z])) and reachable("right", np.array([half, yl, LAYOUT_Z]))):
        yl -= 0.02
    lay = {"left": np.array([-half, yl, LAYOUT_Z]), "right": np.array([half, yl, LAYOUT_Z])}
    path = [rise, out_, lay] if layout else [rise, out_]
    for wp in path:
        for arm, xyz in wp.items():
            _need_reach(arm, xyz, "Reidemeister waypoint")
    return path


@dataclass
class ReidemeisterPlan:
    """A Reidemeister move's points, every one checked before anything moves: the two pinch
    grasps and the waypoints after them (reidemeister_path)."""
    left: np.ndarray
    right: np.ndarray
    path: list[dict[str, np.ndarray]]


def plan_reidemeister(left, right, lift: float, spread: float, layout: bool = True) -> ReidemeisterPlan:
    """The points of a Reidemeister move (every motion backend's), or Refusal."""
    l, r = _p(left), _p(right)
    path = reidemeister_path(l, r, lift, spread, layout)
    _need_reach("left", l, "left grasp")
    _need_reach("right", r, "right grasp")
    return ReidemeisterPlan(l, r, path)


def check_stage(stage: int, n_stages: int) -> None:
    if not 2 <= n_stages <= 10 or not 0 <= stage < n_stages:
        raise Refusal(f"stage {stage} of {n_stages}: need 2 <= n_stages <= 10 and 0 <= stage < n_stages")


def stage_waypoint(pl: ReidemeisterPlan, stage: int, n_stages: int) -> dict[str, np.ndarray]:
    """Where a middle stage (1..n-2) of the staged move takes the arms: its share of the way out."""
    f = stage / (n_stages - 1)
    return {a: pl.path[0][a] + f * (pl.path[1][a] - pl.path[0][a]) for a in ARMS}


def _grasp_both(world: World, pl: ReidemeisterPlan, out: Outcome) -> None:
    for arm, xyz in (("left", pl.left), ("right", pl.right)):
        out.took(world.pinch(arm, xyz), arm)


def reidemeister_move(world: World, left, right, lift: float, spread: float, layout: bool = True) -> Outcome:
    pl = plan_reidemeister(left, right, lift, spread, layout)
    out = Outcome()
    _grasp_both(world, pl, out)
    for wp in pl.path:
        out.robot_time_s += world.move_arms(wp, DEFAULT_SPEED)
    _release_and_home(world, out)
    return out


def incremental_reidemeister_stage(world: World, left, right, stage: int, n_stages: int, lift: float, spread: float) -> Outcome:
    """Stage 0 grasps and rises; stages 1..n-2 go a share of the way out; the last lays the
    cable out and lets go. The policy looks at the cable between stages."""
    check_stage(stage, n_stages)
    pl = plan_reidemeister(left, right, lift, spread)
    out = Outcome()
    if stage == 0:
        _grasp_both(world, pl, out)
        out.robot_time_s += world.move_arms(pl.path[0], DEFAULT_SPEED)
        return out
    held = [world.grip_state(a)["mode"] for a in ARMS]
    if stage < n_stages - 1:
        out.robot_time_s += world.move_arms(stage_waypoint(pl, stage, n_stages), DEFAULT_SPEED)
        out.notes.append(f"holding: {held}")
        return out
    out.robot_time_s += world.move_arms(pl.path[1], DEFAULT_SPEED)
    out.robot_time_s += world.move_arms(pl.path[2], DEFAULT_SPEED)
    _release_and_home(world, out)
    return out


@dataclass
class ExposurePlan:
    """An exposure's points, every one checked before anything moves: the grasp, straight up,
    carried over the target, down onto it."""
    arm: str
    grasp: np.ndarray
    lift: np.ndarray
    carry: np.ndarray
    target: np.ndarray


def plan_exposure(grasp, target, arm: str | None) -> ExposurePlan:
    """The waypoints of an exposure (every motion backend's), or Refusal."""
    g, t = _p(grasp), _p(target)
    arm = _one_arm(g, arm)
    _need_reach(arm, g, "exposure grasp")
    t = np.array([t[0], t[1], max(t[2], LAYOUT_Z)])
    lifted = [np.array([*g[:2], g[2] + LIFT_CLEAR]), np.array([*t[:2], t[2] + LIFT_CLEAR])]
    for xyz, what in ((t, "exposure target"), (lifted[0], "exposure lift"), (lifted[1], "exposure carry")):
        _need_reach(arm, xyz, what)
    return ExposurePlan(arm, g, lifted[0], lifted[1], t)


def exposure(world: World, grasp, target, arm: str | None) -> Outcome:
    pl = plan_exposure(grasp, target, arm)
    out = Outcome()
    out.took(world.pinch(pl.arm, pl.grasp))
    out.robot_time_s += world.move(pl.arm, pl.lift, DEFAULT_SPEED)
    out.robot_time_s += world.move(pl.arm, pl.carry, DEFAULT_SPEED)
    out.robot_time_s += world.move(pl.arm, pl.target, DEFAULT_SPEED)
    _release_and_home(world, out, (pl.arm,))
    return out


@dataclass
class CageCagePlan:
    """A cage-cage dilation's points, every one checked before anything moves."""
    arm_a: str
    arm_b: str
    a: np.ndarray
    b: np.ndarray
    up: dict[str, np.ndarray]
    pull: dict[str, np.ndarray]
    lay: dict[str, np.ndarray]


def plan_cage_cage(a, b, separation: float, lift: float) -> CageCagePlan:
    """The points of a cage-cage dilation (every motion backend's), or Refusal."""
    pa, pb = _p(a), _p(b)
    safety.check_separation(separation)
    if not 0.0 <= lift <= 0.2:
        raise Refusal(f"lift {lift} m outside [0, 0.2] m")
    arm_a, arm_b = _pick_arms(pa, pb, None)
    _need_reach(arm_a, pa, "cage point")
    _need_reach(arm_b, pb, "second cage point")
    ta, tb = _pull_targets(pa, pb, separation, lift, arm_a, arm_b)
    up = {arm_a: np.array([*pa[:2], ta[2]]), arm_b: np.array([*pb[:2], tb[2]])}
    lay = {arm_a: np.array([*ta[:2], LAYOUT_Z]), arm_b: np.array([*tb[:2], LAYOUT_Z])}
    for arm, xyz in (*up.items(), *lay.items()):
        _need_reach(arm, xyz, "cage-cage waypoint")
    return CageCagePlan(arm_a, arm_b, pa, pb, up, {arm_a: ta, arm_b: tb}, lay)


def cage_cage_dilation(world: World, a, b, separation: float, lift: float) -> Outcome:
    """SGTM 1.0's untangling: cage at both points (the cable slides through both), lift, pull
    apart along their axis to `separation`, lay the cable down where the grippers stand."""
    pl = plan_cage_cage(a, b, separation, lift)
    out = Outcome()
    for arm, xyz in ((pl.arm_a, pl.a), (pl.arm_b, pl.b)):
        out.took(world.cage(arm, xyz), f"cage {arm}")
    for wp in (pl.up, pl.pull, pl.lay):
        out.robot_time_s += world.move_arms(wp, DEFAULT_SPEED)
    _release_and_home(world, out, (pl.arm_a, pl.arm_b))
    return out


def shake_path(grasp: np.ndarray, place: np.ndarray, lift: float, amplitude: float, frequency: float, cycles: int,
               seed: int) -> tuple[list[np.ndarray], float]:
    """The shake's waypoints after the grasp (up, over the place, `cycles` strokes out and back
    along directions drawn from `seed`, down) and the strokes' speed."""
    z = _clamp_height(lift)
    c = np.array([place[0], place[1], z])
    rng = np.random.default_rng([int(seed), 5])
    path = [np.array([grasp[0], grasp[1], z]), c]
    for ang in rng.uniform(0, 2 * np.pi, cycles):
        d = amplitude * np.array([np.cos(ang), np.sin(ang), 0.0])
        path += [c + d, c - d, c]
    path.append(np.array([place[0], place[1], LAYOUT_Z]))
    return path, 4 * amplitude * frequency


@dataclass
class ShakePlan:
    """A shake's points, every one checked before anything moves: the grasp, then
    shake_path's waypoints (the strokes, path[2:-1], at `speed`)."""
    arm: str
    grasp: np.ndarray
    path: list[np.ndarray]
    speed: float


def plan_shake(grasp, place, lift: float, amplitude: float, frequency: float, cycles: int, seed: int,
               arm: str | None) -> ShakePlan:
    """The points of a shake (every motion backend's), or Refusal."""
    g, pl = _p(grasp), _p(place)
    if not 0.05 <= lift <= ARM_Z_MAX:
        raise Refusal(f"lift {lift} m outside [0.05, {ARM_Z_MAX}] m")
    if not 0.0 < amplitude <= 0.15 or not 0.0 < frequency <= 4.0 or not 1 <= cycles <= 10:
        raise Refusal("shake outside its limits (amplitude (0, 0.15] m, frequency (0, 4] Hz, 1-10 cycles)")
    arm = _one_arm(g, arm)
    _need_reach(arm, g, "shake grasp")
    path, speed = shake_path(g, pl, lift, amplitude, frequency, cycles, seed)
    safety.check_speed(speed, "the strokes' speed")
    for xyz in path:
        _need_reach(arm, xyz, "shake waypoint")
    return ShakePlan(arm, g, path, speed)


def shake(world: World, grasp, place, lift: float, amplitude: float, frequency: float, cycles: int, seed: int,
          arm: str | None) -> Outcome:
    """SGTM 1.0's randomized reset: pinch, lift, shake in strokes, lay down at `place`, let go."""
    pl = plan_shake(grasp, place, lift, amplitude, frequency, cycles, seed, arm)
    out = Outcome()
    out.took(world.pinch(pl.arm, pl.grasp))
    out.robot_time_s += world.move(pl.arm, pl.path[0], DEFAULT_SPEED)
    out.robot_time_s += world.move(pl.arm, pl.path[1], DEFAULT_SPEED)
    for xyz in pl.path[2:-1]:
        out.robot_time_s += world.move(pl.arm, xyz, pl.speed)
    out.robot_time_s += world.move(pl.arm, pl.path[-1], DEFAULT_SPEED)
    _release_and_home(world, out, (pl.arm,))
    return out


SLIDE_Z = 0.04  # the cage holds the cable this high: off the strands that merely lie on the table
PULL_STEP_M = 0.01  # the pull advances this far between checks
CAUGHT_M = 0.05  # a knot is caught when the jaws have held another strand back over this much pull: a strand
                 # lying across the caged one slides off or is pulled out of its loop sooner
NEW_HOLD_M = 0.03  # between strokes, the new hold is taken this far behind the cage ...
WIDE_GRASP_M = 0.012  # ... with the jaws open to their full 25 mm stroke (REAL-CELL-NOTES): the one strand
                      # that runs out of the cage is caught within 12 mm of the pull's line


def physical_trace(world: World, hold, cage, stroke: float, max_strokes: int, speed: float) -> tuple[Outcome, m.SlideOutcome]:
    """SGTM 1.0's termination check: run the cable through a cage from one end to the other.
    One arm pinches the cable at `hold`, the other cages it at `cage`, lifts it to SLIDE_Z
    and stays there, its jaws walls for the other strands (World.cage_walls). The pinching
    arm pulls the cable through the cage, away from it, in strokes of up to `stroke`
    (as far as it reaches), taking a new hold NEW_HOLD_M behind the cage between strokes. A
    knot is caught when the jaws have held another strand back over CAUGHT_M of pull; the end,
    when the cable's far end has left the cage."""
    h, c = _p(hold), _p(cage)
    if not 0.05 <= stroke <= 0.6 or not 1 <= max_strokes <= 30:
        raise Refusal("a physical trace's strokes are 0.05-0.6 m, 1-30 of them")
    safety.check_speed(speed, "pull speed")
    if not 0.01 <= speed <= 0.3:
        raise Refusal(f"pull speed {speed} m/s outside [0.01, 0.3] m/s")
    d = h[:2] - c[:2]
    if np.linalg.norm(d) < 1e-3:
        raise Refusal("hold and cage are the same point: no direction to pull in")
    d = np.array([*(d / np.linalg.norm(d)), 0.0])
    cage_arm, holder = _pick_arms(c, h, None)
    _need_reach(cage_arm, c, "cage point")
    _need_reach(holder, h, "hold")
    up = np.array([c[0], c[1], SLIDE_Z])
    _need_reach(cage_arm, up, "cage lift")

    def stroke_end(start: np.ndarray) -> np.ndarray | None:
        for f in np.linspace(stroke, 0.05, 12):  # as far as the holder reaches
            t = np.array([*(start[:2] + f * d[:2]), SLIDE_Z])
            if reachable(holder, t):
                return t
        return None

    first = stroke_end(h)
    if first is None:
        raise Refusal(f"the {holder} arm has no room to pull the cable away from the cage")
    out = Outcome()
    gh, gc = world.pinch(holder, h), world.cage(cage_arm, c)
    out.robot_time_s += gh.time + gc.time
    out.grasped += [gh.success, gc.success]
    pulled, caught, ended = 0.0, False, False
    if gh.success and gc.success:
        # the cage turned to the pull's direction, so the cable runs straight through it to the holder
        turn = (np.arctan2(d[1], d[0]) - world.grip_state(cage_arm)["yaw"] + np.pi / 2) % np.pi - np.pi / 2
        out.robot_time_s += world.rotate_wrist(cage_arm, turn)
        world.cage_walls(cage_arm, True)
        out.robot_time_s += world.move_arms({cage_arm: up, holder: np.array([h[0], h[1], SLIDE_Z])}, DEFAULT_SPEED)
        start = np.array([h[0], h[1], SLIDE_Z])
        for n in range(max_strokes):
            end = stroke_end(start) if n else first
            if end is None:
                out.notes.append("no room for another stroke")
                break
            held_back, k = 0.0, max(1, int(np.ceil(np.linalg.norm(end - start) / PULL_STEP_M)))
            for j in range(1, k + 1):
                p = start + (end - start) * (j / k)
                out.robot_time_s += world.move(holder, p, speed)
                step = float(np.linalg.norm(end - start)) / k
                pulled += step
                held_back = held_back + step if world.walls_pushed[ARMS.index(cage_arm)] else 0.0
                if held_back >= CAUGHT_M:
                    caught = True
                    break
                if not world.cage_holds(cage_arm):
                    ended = True
                    break
            if caught or ended or n == max_strokes - 1:
                break
            # a new hold just behind the cage: the cage lowers the cable onto the table, the
            # holder lets go and takes it again there, on the pull's line, and the cage rises
            out.robot_time_s += world.move_arms({cage_arm: c, holder: np.array([end[0], end[1], c[2]])}, DEFAULT_SPEED)
            out.robot_time_s += world.release(holder)
            back = c[:2] + NEW_HOLD_M * d[:2]  # the cable leaves the cage along its axis, turned to the pull
            if not out.took(world.pinch(holder, back, tolerance=WIDE_GRASP_M), "new hold missed"):
                break
            start = np.array([back[0], back[1], SLIDE_Z])
            out.robot_time_s += world.move_arms({cage_arm: up, holder: start}, DEFAULT_SPEED)
    else:
        out.notes.append("hold: " + (gh.reason or "ok") + "; cage: " + (gc.reason or "ok"))
    if caught or ended:
        out.notes.append(("a knot caught at the cage" if caught else "the far end passed through the cage")
                         + f" after {pulled:.2f} m")
    _release_and_home(world, out)
    return out, m.SlideOutcome(length_m=round(pulled, 4), stopped=caught, reached_end=ended,
                               point=tuple(round(float(x), 4) for x in up))


def partial_separation(cmd: m.PartialCagePinchDilation) -> float:
    """A partial dilation's final separation: the grasps' distance plus `extra_m`, or Refusal."""
    if not 0.0 < cmd.extra_m <= 0.2:
        raise Refusal(f"extra {cmd.extra_m} m outside (0, 0.2] m")
    return float(np.linalg.norm(np.asarray(cmd.cage)[:2] - np.asarray(cmd.pinch)[:2])) + cmd.extra_m


def execute(world: World, cmd: m.Message) -> m.PrimitiveResult:
    """Run one primitive command; refusals and grasp misses come back in the result."""
    tag = cmd.__struct_config__.tag
    t0 = world.sim_time
    try:
        safety.check_finite(cmd)
    except Refusal as e:
        return m.PrimitiveResult(id=cmd.id, primitive=tag, status="error", reason=f"refused: {e}")
    try:
        if isinstance(cmd, m.CagePinchDilation):
            o = cage_pinch_dilation(world, cmd.cage, cmd.pinch, cmd.separation_m, cmd.cage_arm, cmd.lift_m,
                                    cmd.wrist_amplitude_rad, cmd.wrist_frequency_hz, cmd.layout_forward_m)
        elif isinstance(cmd, m.PartialCagePinchDilation):
            o = cage_pinch_dilation(world, cmd.cage, cmd.pinch, partial_separation(cmd), cmd.cage_arm, cmd.lift_m,
                                    0.0, 0.0, 0.0)
        elif isinstance(cmd, m.ReidemeisterMove):
            o = reidemeister_move(world, cmd.left_grasp, cmd.right_grasp, cmd.lift_m, cmd.spread_m, cmd.layout)
        elif isinstance(cmd, m.CageCageDilation):
            o = cage_cage_dilation(world, cmd.a, cmd.b, cmd.separation_m, cmd.lift_m)
        elif isinstance(cmd, m.Shake):
            o = shake(world, cmd.grasp, cmd.place, cmd.lift_m, cmd.amplitude_m, cmd.frequency_hz, cmd.cycles, cmd.seed,
                      cmd.arm)
        elif isinstance(cmd, m.PhysicalTrace):
            o, slide = physical_trace(world, cmd.hold, cmd.cage, cmd.stroke_m, cmd.max_strokes, cmd.speed_m_s)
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
    except Halted as e:  # the arms stopped where they were, mid-motion
        return m.PrimitiveResult(id=cmd.id, primitive=tag, status="error", reason=f"halted: {e}",
                                 robot_time_s=round(world.sim_time - t0, 6))
    return m.PrimitiveResult(id=cmd.id, primitive=tag, status="ok", reason="; ".join(o.notes),
                             robot_time_s=round(o.robot_time_s, 6), grasped=o.grasped,
                             slide=slide if isinstance(cmd, m.PhysicalTrace) else None)
