"""`World`: the physics of the cell, its initial states and a low-level gripper API.

Everything here advances simulated time only through `World.step`; every gripper action
returns the simulated seconds it took. The motion primitives (services/motion) build on
`move`, `move_arms`, `pinch`, `cage`, `release` and `rotate_wrist`.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np

import mujoco

from . import knots as knot_shapes
from . import model as world_model
from services.robot import safety

from .reach import DEFAULT_SPEED, arm_index, reachable, reaches

log = logging.getLogger("sgtm.world")
# MuJoCo's warnings (a blow-up's "Nan, Inf or huge value") into the process's log, not into a
# MUJOCO_LOG.TXT in whatever folder the process runs in
mujoco.set_mju_user_warning(lambda msg: log.warning("MuJoCo: %s", msg))

HALT_CHECK_STEPS = 25      # physics steps between looks at an emergency stop (~2-5 ms of wall time)
GRASP_TOLERANCE = 0.006     # a grasp farther than this from the cable centre line misses
APPROACH_HEIGHT = 0.04      # grippers come down the last 4 cm vertically
APPROACH_SPEED = 0.15       # m/s for that last vertical approach
RELEASE_TIME = 0.1          # s the jaws take to open
LIFT_SPEED = 0.5            # m/s, the person raising the endpoints in the initial state
LIFT_MAX = 0.80             # m above the table, as high as a person lifts
MAX_SANE_SPEED = 100.0      # m/s: nothing in the cell moves a cable vertex this fast; faster has blown up
# MuJoCo's warnings that the state went bad (NaN, Inf or huge qpos, qvel, qacc); each comes
# with MuJoCo resetting the data to the model's rest pose, which for the cable is a straight line
BAD_STATE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                      mujoco.mjtWarning.mjWARN_BADQACC)

MODE_OPEN, MODE_PINCH, MODE_CAGE = 0, 1, 2
MODE_NAMES = {MODE_OPEN: "open", MODE_PINCH: "pinch", MODE_CAGE: "cage"}


class Halted(RuntimeError):
    """An emergency stop halted the world's motion (World.halt was set): the arms stay where
    they were."""


class Unreachable(ValueError):
    """A gripper target outside the arm's reach or speed limits."""


class Unstable(RuntimeError):
    """The physics went numerically unstable (a MuJoCo bad-state warning, a non-finite or
    absurd state): the world no longer holds the cable's state, whatever it shows, until a
    reset."""


@dataclass
class GraspResult:
    success: bool
    time: float                 # simulated seconds, approach included
    distance: float             # from the target to the nearest cable centre-line point
    segment: int = -1           # the cable segment (vertices segment, segment + 1) grasped
    reason: str = ""


@dataclass
class ResetInfo:
    tier: int
    seed: int
    knots: list                  # KnotSpec per knot, in order from endpoint 0
    knot_vertex_ranges: list     # (i0, i1) vertices each knot occupies in the flat layout
    lift_heights: tuple          # how high each endpoint was raised before the drop (m)
    sim_time: float
    layout_attempts: int = 1
    extras: dict = field(default_factory=dict)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _quat_yaw(q: np.ndarray) -> float:
    return float(2 * np.arctan2(q[3], q[0]))


class World:
    """The simulated cell. One MuJoCo model and data; not thread-safe."""

    def __init__(self, timestep: float = world_model.TIMESTEP):
        self.model = world_model.build_model()
        self.model.opt.timestep = timestep
        self.data = mujoco.MjData(self.model)
        self.ids = world_model.Ids(self.model)
        m = self.model
        self._bend_idx = 4 + 4 * np.arange(int(m.flex_bending[0]))
        self._bend0 = m.flex_bending[self._bend_idx].copy()
        self._eq_data0 = m.eq_data.copy()
        self._eq_obj2id0 = m.eq_obj2id.copy()
        self.bend_scale = 1.0
        self.mode = np.zeros(2, int)                 # per arm: open / pinch / cage
        self.grip_segment = np.full(2, -1)
        self.yaw = np.zeros(2)
        self.home_pos = world_model.HAND_HOME.copy()  # where the grippers wait (per world seed, `reset`)
        # cage rings: per arm and ring (world_model.CAGE_SLICES) the caged segment (-1: empty) and the
        # ring centre at the previous step (for its velocity)
        self.ring_seg = np.full((2, len(world_model.CAGE_SLICES)), -1)
        self.ring_prev = np.zeros((2, len(world_model.CAGE_SLICES), 3))
        self.ring_stats = {"max_excess": 0.0, "max_force": 0.0}
        # the cage's jaws as walls for other strands (a physical trace's slide, `cage_walls`):
        # per arm, on or off, and whether they pushed a strand at the last step
        self.walls_on = np.zeros(2, bool)
        self.walls_pushed = np.zeros(2, bool)
        self.info: ResetInfo | None = None
        self.halt = threading.Event()  # set by an emergency stop (services/motion): step() raises Halted
        self.kick = 0.0  # fault injection (tests): m/s added to every cable velocity at the next step
        self._park_all()
        mujoco.mj_forward(m, self.data)

    # --- basic state ------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return float(self.data.time)

    def cable_points(self) -> np.ndarray:
        """(N_VERT, 3) positions of the cable's vertices, endpoint 0 first."""
        return self.data.xpos[self.ids.vert_body].copy()

    def endpoints(self) -> np.ndarray:
        """(2, 3): positions of endpoint 0 and endpoint 1 (the plugs)."""
        return self.data.xpos[self.ids.vert_body[[0, -1]]].copy()

    def hand_pose(self, arm) -> tuple[np.ndarray, float]:
        a = arm_index(arm)
        return self.data.mocap_pos[self.ids.hand[a]].copy(), float(self.yaw[a])

    def set_bending(self, scale: float):
        self.bend_scale = float(scale)
        self.model.flex_bending[self._bend_idx] = self._bend0 * self.bend_scale

    def step(self, n: int = 1):
        """Advance n physics steps; raises Halted, before any step, once `halt` is set (an
        emergency stop is looked at every HALT_CHECK_STEPS steps), and Unstable as soon as
        the physics blows up (looked at after every call of mj_step)."""
        bad0 = self._bad_warnings()
        if self.kick:
            self.data.qvel[:] += self.kick
            self.kick = 0.0
        if not (self.ring_seg >= 0).any():
            for k in range(0, int(n), HALT_CHECK_STEPS):
                if self.halt.is_set():
                    raise Halted("emergency stop")
                mujoco.mj_step(self.model, self.data, nstep=min(HALT_CHECK_STEPS, int(n) - k))
                self.check_stable(bad0)
            return
        for k in range(int(n)):
            if k % HALT_CHECK_STEPS == 0 and self.halt.is_set():
                raise Halted("emergency stop")
            self._ring_forces()
            mujoco.mj_step(self.model, self.data)
            self.check_stable(bad0)
        if not (self.ring_seg >= 0).any():
            self._clear_ring_forces()

    def _bad_warnings(self) -> list[int]:
        return [self.data.warning[w].number for w in BAD_STATE_WARNINGS]

    def check_stable(self, bad0: list[int] | None = None) -> None:
        """Raise Unstable when MuJoCo warned of a bad state since `bad0` (its counts before),
        or a cable velocity is not finite or over MAX_SANE_SPEED."""
        if bad0 is not None and (bad := self._bad_warnings()) != bad0:
            what = ", ".join(w.name for w, a, b in zip(BAD_STATE_WARNINGS, bad0, bad) if a != b)
            raise Unstable(f"the physics went unstable ({what}: NaN, Inf or a huge value; MuJoCo reset its data) "
                           f"at t = {self.sim_time:.3f} s")
        v = float(np.abs(self.data.qvel).max(initial=0.0))
        if not v <= MAX_SANE_SPEED:  # NaN too
            raise Unstable(f"the physics went unstable: a cable vertex moves at {v:.3g} m/s (over "
                           f"{MAX_SANE_SPEED:g}) at t = {self.sim_time:.3f} s")

    # --- the cage's rings ---------------------------------------------------------------
    def _ring_centres(self, a: int) -> np.ndarray:
        d, ids = self.data, self.ids
        y = float(self.yaw[a])
        u = np.array([np.cos(y), np.sin(y), 0.0])
        return d.mocap_pos[ids.hand[a]] + np.outer(world_model.CAGE_SLICES, u)

    def _clear_ring_forces(self):
        self.data.xfrc_applied[self.ids.vert_body, :] = 0.0

    def _start_ring(self, a: int, k: int):
        """Close the rings of arm a's cage around the strand of segment k."""
        P = self.cable_points()
        G = self._ring_centres(a)
        for i, g in enumerate(G):
            self.ring_seg[a, i] = self._ring_nearest(P, g, k)[0]
        self.ring_prev[a] = G

    @staticmethod
    def _ring_nearest(P: np.ndarray, g: np.ndarray, k: int):
        """(segment, fraction, point) of the cable nearest g among the segments within
        CAGE_RING_WINDOW of k (the ring follows its own strand, never jumps to another)."""
        lo = max(0, k - world_model.CAGE_RING_WINDOW)
        hi = min(world_model.N_SEG - 1, k + world_model.CAGE_RING_WINDOW)
        a, b = P[lo:hi + 1], P[lo + 1:hi + 2]
        ab = b - a
        t = np.clip(((g - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
        c = a + t[:, None] * ab
        j = int(np.argmin(((c - g) ** 2).sum(1)))
        return lo + j, float(t[j]), c[j]

    def _ring_forces(self):
        """Normal-only spring-damper forces of the active rings on the caged strands (see
        model.CAGE_SLICES). A ring whose centre lies beyond the cable's free end is empty
        from then on: the end has slid out through it."""
        d, ids, dt = self.data, self.ids, self.model.opt.timestep
        q0 = ids.vert_qadr[0]
        P = ids.vert_body0 + d.qpos[q0:q0 + 3 * world_model.N_VERT].reshape(-1, 3)
        V = d.qvel[ids.vert_dadr[0]:ids.vert_dadr[0] + 3 * world_model.N_VERT].reshape(-1, 3)
        F = np.zeros((world_model.N_VERT, 3))
        for a in range(2):
            if not (self.ring_seg[a] >= 0).any():
                continue
            G = self._ring_centres(a)
            for i, g in enumerate(G):
                k = int(self.ring_seg[a, i])
                if k < 0:
                    continue
                k, t, c = self._ring_nearest(P, g, k)
                tau = P[k + 1] - P[k]
                tau /= max(np.linalg.norm(tau), 1e-12)
                dv = g - c
                along = float(dv @ tau)
                if (k == 0 and t == 0.0 and along < 0) or (k == world_model.N_SEG - 1 and t == 1.0 and along > 0):
                    self.ring_seg[a, i] = -1          # the free end has left this ring
                    continue
                self.ring_seg[a, i] = k
                dn = dv - along * tau
                r = float(np.linalg.norm(dn))
                e = r - world_model.CAGE_CLEARANCE
                if e <= 0.0:
                    continue
                n = dn / r
                vg = (g - self.ring_prev[a, i]) / dt
                vc = (1 - t) * V[k] + t * V[k + 1]
                f = world_model.CAGE_RING_K * e + world_model.CAGE_RING_C * float((vg - vc) @ n)
                f = max(f, 0.0)
                F[k] += (1 - t) * f * n
                F[k + 1] += t * f * n
                st = self.ring_stats
                st["max_excess"] = max(st["max_excess"], e)
                st["max_force"] = max(st["max_force"], f)
            vcage = (G.mean(axis=0) - self.ring_prev[a].mean(axis=0)) / dt
            self.ring_prev[a] = G
            if self.walls_on[a]:
                self.walls_pushed[a] = self._wall_forces(a, P, V, F, vcage)
        d.xfrc_applied[ids.vert_body, 0:3] = F

    def _wall_forces(self, a: int, P: np.ndarray, V: np.ndarray, F: np.ndarray, vg: np.ndarray) -> bool:
        """The closed jaws keep other strands out: a vertex of another strand inside the jaws'
        volume is pushed out through the nearer end face (a spring-damper along the cage's
        axis, added to F). A strand lying across the caged one is pushed ahead and slides off
        or is pulled out of its loop; a knot's strands cannot leave and are pushed along.
        Returns whether any vertex was pushed."""
        g = self.data.mocap_pos[self.ids.hand[a]]
        y = float(self.yaw[a])
        ax = np.array([np.cos(y), np.sin(y), 0.0])
        side = np.array([-np.sin(y), np.cos(y), 0.0])
        rel = P - g
        x, s, z = rel @ ax, rel @ side, rel[:, 2]
        half = world_model.CAGE_LENGTH / 2 + world_model.CABLE_RADIUS
        reach = world_model.CAGE_INNER + world_model.CABLE_RADIUS
        inside = (np.abs(x) < half) & (np.abs(s) < reach) & (np.abs(z) < reach)
        caged = self.ring_seg[a][self.ring_seg[a] >= 0]
        if not inside.any() or not len(caged):
            return False
        idx = np.flatnonzero(inside)
        idx = idx[np.min(np.abs(idx[:, None] - (caged[None, :] + 0.5)), axis=1) > 4]
        if not len(idx):
            return False
        for i in idx:
            out = np.sign(x[i]) if x[i] != 0 else 1.0
            depth = half - abs(x[i])
            f = world_model.CAGE_RING_K * depth + world_model.CAGE_RING_C * float((vg - V[i]) @ ax) * out
            F[i] += max(f, 0.0) * out * ax
        return True

    def cage_walls(self, arm, on: bool) -> None:
        """Make arm's closed cage jaws walls for the other strands (`_wall_forces`), or not."""
        a = arm_index(arm)
        self.walls_on[a], self.walls_pushed[a] = on, False

    def cage_holds(self, arm) -> bool:
        """Whether arm's cage still has the cable in at least one of its rings."""
        a = arm_index(arm)
        return bool(self.mode[a] == MODE_CAGE and (self.ring_seg[a] >= 0).any())

    def advance(self, seconds: float) -> float:
        n = int(round(seconds / self.model.opt.timestep))
        if n > 0:
            self.step(n)
        return n * self.model.opt.timestep

    def settle(self, max_time: float = 2.0, vel_tol: float = 0.01, min_time: float = 0.1) -> float:
        """Advance until every vertex moves slower than vel_tol (m/s), at most max_time."""
        t0 = self.data.time
        chunk = 25
        while self.data.time - t0 < max_time:
            self.step(chunk)
            if self.data.time - t0 >= min_time and self.max_speed() < vel_tol:
                break
        return float(self.data.time - t0)

    def max_speed(self) -> float:
        v = self.data.qvel[: 3 * world_model.N_VERT].reshape(-1, 3)
        return float(np.linalg.norm(v, axis=1).max())

    # --- state save / restore -------------------------------------------------------------
    def get_state(self) -> dict:
        """A small dict of numpy arrays from which `set_state` restores the world exactly."""
        d, m = self.data, self.model
        return {
            "time": np.array([d.time]),
            "qpos": d.qpos.copy(),
            "qvel": d.qvel.copy(),
            "qacc_warmstart": d.qacc_warmstart.copy(),
            "mocap_pos": d.mocap_pos.copy(),
            "mocap_quat": d.mocap_quat.copy(),
            "eq_active": d.eq_active.astype(np.uint8).copy(),
            "eq_data": m.eq_data.copy(),
            "eq_obj2id": m.eq_obj2id.copy(),
            "bend_scale": np.array([self.bend_scale]),
            "grip_mode": self.mode.copy(),
            "grip_segment": self.grip_segment.copy(),
            "yaw": self.yaw.copy(),
            "home": self.home_pos.copy(),
            "ring_seg": self.ring_seg.copy(),
            "ring_prev": self.ring_prev.copy(),
            "xfrc_applied": d.xfrc_applied.copy(),
        }

    def set_state(self, s: dict):
        d, m = self.data, self.model
        mujoco.mj_resetData(m, d)
        d.time = float(np.asarray(s["time"]).ravel()[0])
        d.qpos[:] = s["qpos"]
        d.qvel[:] = s["qvel"]
        if "qacc_warmstart" in s:
            d.qacc_warmstart[:] = s["qacc_warmstart"]
        d.mocap_pos[:] = s["mocap_pos"]
        d.mocap_quat[:] = s["mocap_quat"]
        d.eq_active[:] = np.asarray(s["eq_active"]).astype(bool)
        m.eq_data[:] = s["eq_data"]
        m.eq_obj2id[:] = s["eq_obj2id"]
        self.set_bending(float(np.asarray(s["bend_scale"]).ravel()[0]))
        self.mode[:] = s["grip_mode"]
        for a in range(2):
            self._fingers(a, self.mode[a] == MODE_PINCH)
        self.grip_segment[:] = s["grip_segment"]
        self.yaw[:] = s["yaw"]
        self.home_pos[:] = s.get("home", world_model.HAND_HOME)
        self.ring_seg[:] = s.get("ring_seg", -1)
        self.ring_prev[:] = s.get("ring_prev", 0.0)
        if "xfrc_applied" in s:
            d.xfrc_applied[:] = s["xfrc_applied"]
        mujoco.mj_forward(m, d)

    # --- initial states -----------------------------------------------------------------
    def _park_all(self, hands=None):
        d, ids = self.data, self.ids
        for a in range(2):
            d.mocap_pos[ids.hand[a]] = self.home_pos[a] if hands is None else hands[a]
            d.mocap_quat[ids.hand[a]] = _yaw_quat(0.0)
            self._fingers(a, False)
            self._park_cage(a)
        for e in range(2):
            d.mocap_pos[ids.lift[e]] = world_model.LIFT_PARK[e]
        self.yaw[:] = 0.0
        self.mode[:] = MODE_OPEN
        self.grip_segment[:] = -1
        self.ring_seg[:] = -1
        self._clear_ring_forces()

    def _fingers(self, a: int, closed: bool):
        w = world_model.FINGER_CLOSED if closed else world_model.FINGER_OPEN
        for k, g in enumerate(self.ids.fingers[a]):
            self.model.geom_pos[g, 1] = w if k == 0 else -w

    def _park_cage(self, a: int):
        d, ids = self.data, self.ids
        d.mocap_pos[ids.cage[a]] = world_model.PARK[a]
        d.mocap_pos[ids.cagefloor[a]] = world_model.PARK_FLOOR[a]
        d.mocap_quat[ids.cage[a]] = [1, 0, 0, 0]
        d.mocap_quat[ids.cagefloor[a]] = [1, 0, 0, 0]

    def set_cable(self, points: np.ndarray):
        """Put the cable's vertices at `points` (N_VERT, 3), at rest."""
        q = (np.asarray(points, float) - self.ids.vert_body0).ravel()
        self.data.qpos[self.ids.vert_qadr[0]: self.ids.vert_qadr[0] + 3 * world_model.N_VERT] = q
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _clear(self):
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.eq_data[:] = self._eq_data0
        m.eq_obj2id[:] = self._eq_obj2id0
        d.eq_active[:] = m.eq_active0        # the flex's edge equality stays on
        self._park_all()
        self.set_bending(1.0)

    def reset(self, tier: int, seed: int, drop: bool = True, decoys: tuple[int, ...] = ()) -> ResetInfo:
        """The paper's initial state for (tier, seed): lay the knots flat, ramp the bending
        stiffness in while it settles, raise both endpoints as high as possible without
        lifting the knots (at most LIFT_MAX), drop them, settle. A pure function of
        (tier, seed): the same arguments give bit-identical qpos. `decoys` (training data
        only) lays those knots as look-alike unknots (`knots.layout`)."""
        lay = knot_shapes.layout(tier, seed, decoys=tuple(decoys))
        self.home_pos[:] = world_model.hand_home(seed)
        self._clear()
        self._park_all(hands=world_model.HAND_CLEAR)  # the arms out of the way while the cable is laid
        self.set_cable(lay.points)
        # bending ramp: 2% for 0.3 s, up to 100% over 0.7 s (SIM-NOTES)
        self.set_bending(0.02)
        self.advance(0.3)
        nr = int(round(0.7 / self.model.opt.timestep))
        for k in range(0, nr, 10):
            self.set_bending(0.02 + 0.98 * (k + 10) / nr)
            self.step(10)
        self.set_bending(1.0)
        self.settle(max_time=0.6, vel_tol=0.01)
        heights = (0.0, 0.0)
        if drop:
            heights = self._lift_and_drop(lay.knot_vertex_ranges)
        for a in range(2):  # then home, above the laid cable
            self.data.mocap_pos[self.ids.hand[a]] = self.home_pos[a]
        self.data.time = 0.0
        self.info = ResetInfo(tier, seed, lay.knots, lay.knot_vertex_ranges, heights, 0.0,
                              lay.attempts)
        mujoco.mj_forward(self.model, self.data)
        return self.info

    def _lift_and_drop(self, ranges) -> tuple[float, float]:
        """Raise both endpoints vertically until the knot nearest each starts to lift (its
        nearest vertices rise 4 mm) or to be dragged (2.5 cm), or LIFT_MAX; hold 0.2 s,
        release both, settle. Returns the two heights reached."""
        m, d, ids = self.model, self.data, self.ids
        pts0 = self.cable_points()
        ranges = [r for r in ranges if r[0] >= 0] or [(world_model.N_SEG // 2 - 3, world_model.N_SEG // 2 + 3)]
        first = min(r[0] for r in ranges)
        last = max(r[1] for r in ranges)
        start = pts0[[0, -1]].copy()
        for e, v in enumerate((0, world_model.N_SEG)):
            d.mocap_pos[ids.lift[e]] = start[e]
            m.eq_data[ids.lift_eq[e], 0:6] = 0.0
            d.eq_active[ids.lift_eq[e]] = True
        dz = LIFT_SPEED * m.opt.timestep
        moving = [True, True]
        height = [0.0, 0.0]
        knot_idx = np.arange(first, last + 1)
        ref = pts0[knot_idx]
        while any(moving):
            for e in range(2):
                if moving[e]:
                    height[e] += dz
                    d.mocap_pos[ids.lift[e], 2] = start[e, 2] + height[e]
                    if height[e] >= LIFT_MAX:
                        moving[e] = False
            self.step(1)
            if int(round(d.time / m.opt.timestep)) % 5 == 0:
                p = d.xpos[ids.vert_body[knot_idx]]
                disp = np.linalg.norm(p - ref, axis=1)
                for e in range(2):
                    if not moving[e]:
                        continue
                    # the knot vertices nearest this end (within 5 vertices of the guard)
                    sel = slice(0, 6) if e == 0 else slice(len(knot_idx) - 6, len(knot_idx))
                    # stop when the knot starts to lift (4 mm) or to be dragged (2.5 cm)
                    if disp[sel].max() > 0.025 or (p[sel, 2] - ref[sel, 2]).max() > 0.004:
                        moving[e] = False
        self.advance(0.2)
        d.eq_active[ids.lift_eq] = False
        for e in range(2):
            d.mocap_pos[ids.lift[e]] = world_model.LIFT_PARK[e]
        self.advance(0.3)
        self.settle(max_time=3.0, vel_tol=0.01)
        return float(height[0]), float(height[1])

    # --- grippers -----------------------------------------------------------------------
    def _sync_cage(self, a: int):
        d, ids = self.data, self.ids
        if self.mode[a] == MODE_CAGE:
            p, q = d.mocap_pos[ids.hand[a]], d.mocap_quat[ids.hand[a]]
            d.mocap_pos[ids.cage[a]] = p
            d.mocap_quat[ids.cage[a]] = q
            d.mocap_pos[ids.cagefloor[a]] = p
            d.mocap_quat[ids.cagefloor[a]] = q

    def move_arms(self, targets: dict, speed: float = DEFAULT_SPEED, yaw: dict | None = None,
                  wrist_amp: float = 0.0, wrist_hz: float = 0.0, check: bool = True) -> float:
        """Move the grippers in `targets` ({arm: xyz}) along straight lines, simultaneously,
        the longest at `speed` (m/s), the others in the same time; optional final wrist yaw
        per arm ({arm: radians}, interpolated) plus a sinusoidal wrist motion of amplitude
        `wrist_amp` (rad) at `wrist_hz`. Physics advances while they move. Returns the
        simulated seconds taken. Raises Unreachable for a target out of reach, a speed over
        MAX_SPEED or a wrist motion over MAX_WRIST_RATE (when check; services/robot/safety.py)."""
        d, ids, dt = self.data, self.ids, self.model.opt.timestep
        if check:
            try:
                safety.check_speed(speed)
                safety.check_wrist(wrist_amp, wrist_hz)
            except safety.Unsafe as e:
                raise Unreachable(str(e)) from None
        arms = [arm_index(a) for a in targets]
        goal = {arm_index(a): np.asarray(p, float) for a, p in targets.items()}
        yaw = {arm_index(a): float(v) for a, v in (yaw or {}).items()}
        if check:
            for a in arms:
                if not (reachable(a, goal[a]) or reaches(a, goal[a])):  # the map, else IK where it is conservative
                    raise Unreachable(f"arm {world_model.ARM_NAMES[a]}: {np.round(goal[a], 3).tolist()} out of reach")
        start = {a: d.mocap_pos[ids.hand[a]].copy() for a in arms}
        yaw0 = {a: float(self.yaw[a]) for a in arms}
        dist = max([np.linalg.norm(goal[a] - start[a]) for a in arms] + [0.0])
        dur = dist / speed
        n = max(1, int(np.ceil(dur / dt)))
        for k in range(1, n + 1):
            f = k / n
            for a in arms:
                d.mocap_pos[ids.hand[a]] = start[a] + f * (goal[a] - start[a])
                y = yaw0[a] + f * (yaw.get(a, yaw0[a]) - yaw0[a])
                if wrist_amp:
                    y += wrist_amp * np.sin(2 * np.pi * wrist_hz * k * dt)
                self.yaw[a] = y
                d.mocap_quat[ids.hand[a]] = _yaw_quat(y)
                self._sync_cage(a)
            self.step(1)
        return n * dt

    def move(self, arm, xyz, speed: float = DEFAULT_SPEED, yaw: float | None = None,
             wrist_amp: float = 0.0, wrist_hz: float = 0.0, check: bool = True) -> float:
        """Move one gripper in a straight line to `xyz` at `speed`; see `move_arms`."""
        return self.move_arms({arm: xyz}, speed, None if yaw is None else {arm: yaw},
                              wrist_amp, wrist_hz, check)

    def rotate_wrist(self, arm, angle: float, rate: float = 3.0) -> float:
        """Turn the wrist of `arm` by `angle` radians (relative) at `rate` rad/s in place."""
        try:
            safety.check_wrist_rate(rate)
        except safety.Unsafe as e:
            raise Unreachable(str(e)) from None
        a = arm_index(arm)
        p = self.data.mocap_pos[self.ids.hand[a]].copy()
        dist_equiv = abs(angle) / max(rate, 1e-6)
        n = max(1, int(np.ceil(dist_equiv / self.model.opt.timestep)))
        y0 = float(self.yaw[a])
        for k in range(1, n + 1):
            self.yaw[a] = y0 + angle * k / n
            self.data.mocap_quat[self.ids.hand[a]] = _yaw_quat(self.yaw[a])
            self.data.mocap_pos[self.ids.hand[a]] = p
            self._sync_cage(a)
            self.step(1)
        return n * self.model.opt.timestep

    def home(self, arm, speed: float = DEFAULT_SPEED) -> float:
        a = arm_index(arm)
        t = self.release(a) if self.mode[a] != MODE_OPEN else 0.0
        return t + self.move(a, self.home_pos[a], speed, yaw=0.0, check=False)

    def nearest_cable_point(self, point) -> tuple[float, int, float, np.ndarray]:
        """(distance, segment, fraction, closest point) from `point` to the cable centre line.
        A point given as (x, y) is taken from above: the nearest in the plane, the topmost
        strand among those within the grasp tolerance."""
        P = self.cable_points()
        p = np.asarray(point, float)
        a, b = P[:-1], P[1:]
        if p.shape[0] == 2:
            a2, b2 = a[:, :2], b[:, :2]
            ab = b2 - a2
            t = np.clip(((p - a2) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
            c = a + t[:, None] * (b - a)
            dist = np.linalg.norm(c[:, :2] - p, axis=1)
            near = dist <= GRASP_TOLERANCE
            k = int(np.argmax(np.where(near, c[:, 2], -np.inf))) if near.any() else int(np.argmin(dist))
        else:
            ab = b - a
            t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
            c = a + t[:, None] * ab
            dist = np.linalg.norm(c - p, axis=1)
            k = int(np.argmin(dist))
        return float(dist[k]), k, float(t[k]), c[k]

    def _approach(self, a: int, target: np.ndarray, yaw: float, speed: float) -> float:
        above = target + np.array([0, 0, APPROACH_HEIGHT])
        t = self.move(a, above, speed, yaw=yaw, check=False)
        return t + self.move(a, target, min(speed, APPROACH_SPEED), yaw=yaw, check=False)

    def _aim(self, point) -> tuple[np.ndarray, np.ndarray, float]:
        """The target as an array, the nearest cable point and the jaws' yaw along the cable there."""
        p = np.asarray(point, float)
        _, k, _, c = self.nearest_cable_point(p)
        P = self.cable_points()
        tang = P[k + 1] - P[k]
        return p, c, float(np.arctan2(tang[1], tang[0]))

    def pinch(self, arm, point, speed: float = DEFAULT_SPEED, approach: bool = True,
              check: bool = True, tolerance: float = GRASP_TOLERANCE) -> GraspResult:
        """Go to `point` ((x, y) from above, or (x, y, z)) and close the jaws tight. Grasps the
        cable segment nearest the point when it lies within `tolerance` (the cable is drawn
        into the jaws' centre), else closes on nothing. Returns a GraspResult."""
        a = arm_index(arm)
        if self.mode[a] != MODE_OPEN:
            return GraspResult(False, 0.0, np.inf, -1, "gripper not open")
        p, c, yaw = self._aim(point)
        target = np.array([p[0], p[1], c[2]]) if p.shape[0] == 2 else p.copy()
        if check and not (reachable(a, target) or reaches(a, target)):
            raise Unreachable(f"arm {world_model.ARM_NAMES[a]}: pinch at {np.round(target, 3).tolist()} out of reach")
        t = self._approach(a, target, yaw, speed) if approach else 0.0
        # the cable may have moved under the approach: measure again
        dist, k, _, c = self.nearest_cable_point(target)
        if dist > tolerance:
            return GraspResult(False, t, dist, -1, "missed: no cable within the jaws")
        m, d, ids = self.model, self.data, self.ids
        if not approach:            # the gripper is placed there directly
            d.mocap_pos[ids.hand[a]] = target
            d.mocap_quat[ids.hand[a]] = _yaw_quat(yaw)
            self.yaw[a] = yaw
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, d.mocap_quat[ids.hand[a]])
        R = R.reshape(3, 3)
        P = self.cable_points()
        for j, v in enumerate((k, k + 1)):
            e = ids.pinch_eq[a][j]
            m.eq_obj2id[e] = ids.vert_body[v]
            # the jaws centre the grasped point: vertex offsets from the closest point
            m.eq_data[e, 0:3] = R.T @ (P[v] - c)
            m.eq_data[e, 3:6] = 0.0
            d.eq_active[e] = True
        self.mode[a] = MODE_PINCH
        self.grip_segment[a] = k
        t += self.advance(0.03)        # the jaws draw the cable to their centre ...
        self._fingers(a, True)         # ... and close on it
        t += self.advance(0.03)
        return GraspResult(True, t, dist, k)

    def cage(self, arm, point, speed: float = DEFAULT_SPEED, approach: bool = True,
             check: bool = True) -> GraspResult:
        """Close the cage (a loose ring, 3 mm clearance, 2 cm long, along the cable) around the
        cable at `point`. The floor slides in flush with the table under the cable and the
        walls come down from above. Misses when no cable lies within GRASP_TOLERANCE, or
        when another strand lies inside the tube (the jaws would jam on it)."""
        a = arm_index(arm)
        if self.mode[a] != MODE_OPEN:
            return GraspResult(False, 0.0, np.inf, -1, "gripper not open")
        p, c, yaw = self._aim(point)
        P = self.cable_points()  # before the approach: the cable the jaws came down on
        target = np.array([p[0], p[1], max(c[2], world_model.TABLE_TOP_Z + world_model.CABLE_RADIUS)]) \
            if p.shape[0] == 2 else p.copy()
        if check and not (reachable(a, target) or reaches(a, target)):
            raise Unreachable(f"arm {world_model.ARM_NAMES[a]}: cage at {np.round(target, 3).tolist()} out of reach")
        t = 0.0
        if approach:
            t += self.move(a, target + np.array([0, 0, APPROACH_HEIGHT]), speed, yaw=yaw, check=False)
        dist, k, _, c = self.nearest_cable_point(target)
        if dist > GRASP_TOLERANCE:
            t += self.move(a, target, APPROACH_SPEED, yaw=yaw, check=False) if approach else 0.0
            return GraspResult(False, t, dist, -1, "missed: no cable within the jaws")
        # another strand inside the tube volume?
        Rz = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        loc = (P[:, :2] - target[:2]) @ Rz.T
        # (what lies between the open jaws, along their width, when they close)
        inside = (np.abs(loc[:, 0]) < world_model.CAGE_LENGTH / 2 + world_model.CABLE_RADIUS) & \
                 (np.abs(loc[:, 1]) < world_model.FINGER_OPEN - world_model.FINGER_HALF) & \
                 (np.abs(P[:, 2] - target[2]) < world_model.CAGE_INNER + world_model.CAGE_WALL)
        idx = np.flatnonzero(inside)
        foreign = idx[np.abs(idx - (k + 0.5)) > 4]
        if len(foreign):
            t += self.move(a, target, APPROACH_SPEED, yaw=yaw, check=False) if approach else 0.0
            return GraspResult(False, t, dist, -1, "blocked: another strand inside the cage")
        d, ids = self.data, self.ids
        q = _yaw_quat(yaw)
        # floor in first (flush with or below the cable), then walls down from above
        d.mocap_pos[ids.cagefloor[a]] = target
        d.mocap_quat[ids.cagefloor[a]] = q
        top = d.mocap_pos[ids.hand[a]].copy() if approach else target + np.array([0, 0, APPROACH_HEIGHT])
        d.mocap_pos[ids.cage[a]] = top
        d.mocap_quat[ids.cage[a]] = q
        n = max(1, int(np.ceil(np.linalg.norm(top - target) / APPROACH_SPEED / self.model.opt.timestep)))
        for j in range(1, n + 1):
            pj = top + (target - top) * j / n
            d.mocap_pos[ids.cage[a]] = pj
            d.mocap_pos[ids.hand[a]] = pj
            self.step(1)
        t += n * self.model.opt.timestep
        self.yaw[a] = yaw
        self.mode[a] = MODE_CAGE
        self.grip_segment[a] = k
        self._start_ring(a, k)
        return GraspResult(True, t, dist, k)

    def release(self, arm) -> float:
        """Open the gripper of `arm` (pinch or cage); the cable falls free. Returns seconds."""
        a = arm_index(arm)
        d, ids = self.data, self.ids
        for e in ids.pinch_eq[a]:
            d.eq_active[e] = False
        if self.mode[a] == MODE_CAGE:
            self._park_cage(a)
            self.ring_seg[a] = -1
            if not (self.ring_seg >= 0).any():
                self._clear_ring_forces()
        self._fingers(a, False)
        self.walls_on[a] = self.walls_pushed[a] = False
        self.mode[a] = MODE_OPEN
        self.grip_segment[a] = -1
        return self.advance(RELEASE_TIME)

    def grip_state(self, arm) -> dict:
        a = arm_index(arm)
        return {"mode": MODE_NAMES[int(self.mode[a])], "segment": int(self.grip_segment[a]),
                "pos": self.data.mocap_pos[self.ids.hand[a]].copy(), "yaw": float(self.yaw[a])}
