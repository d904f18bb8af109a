"""SGTM 1.0, the paper's baseline, as SGTM 2.0's paper describes it (docs/policy.md, "SGTM 1.0").

One `step` looks at the cable and acts, with none of SGTM 2.0's uncertainty gating: the
detector's boxes at the operating threshold, traces and cage-pinch points are used whatever
their status and scores (no Reidemeister move on an uncertain trace, no partial dilation).
- no endpoint visible, or one and no knot: exposure (SGTM 2.0's exposure, which both share);
- a knot: the one a trace from an endpoint reaches soonest (or the nearest to an endpoint when
  no trace reaches one) is untangled by a cage-cage dilation at the network's cage and pinch
  points, both caged (SGTM 2.0 pinches one), pulled apart at least the traced length;
- two endpoints and no knot: a Reidemeister move low over the table (no lift, no U lay-out),
  then a physical trace: one arm holds an endpoint, the other cages the cable a little further
  along it, and the cable is pulled through the cage toward its other end. A knot caught at
  the cage stops it and the next untangling acts there; the far end passing through is DONE;
- shaking, a randomized reset, when progress is difficult: after `shake_after` untangling
  actions in a row that leave as many knots seen as before (or more).

Like SGTM 2.0 it sees only frames, perception replies and primitive results.
"""

from __future__ import annotations

from msgspec.structs import replace

import numpy as np

from orchestrator import pixels
from orchestrator.config import Sgtm1Config
from orchestrator.policy import (TAIL_POINTS, WORKSPACE_CENTRE, EndsTogether, GraspUnusable, Policy, StepOutcome, centre,
                                 snap_radius_px)
from schemas import messages as m
from services.robot import MAX_SEPARATION, pairing_reaches, reachable_any


TRACE_LIFT_Z = 0.04  # a physical trace lifts the cable this high (services/motion/primitives.py, SLIDE_Z), no more


class Sgtm1Policy(Policy):
    cfg: Sgtm1Config

    def __init__(self, cell, config: Sgtm1Config, seed: int):
        super().__init__(cell, config, seed)
        self.laid_out = False  # a Reidemeister move since the last untangling: the next no-knot step traces
        self.stop_at: np.ndarray | None = None  # where the last physical trace stopped (a knot)
        self.no_progress = 0  # untangling actions in a row that left as many knots seen
        self.knots_before: int | None = None  # knots seen when the last untangling action was chosen

    def _step(self) -> StepOutcome:
        frame = self.cell.frame()
        det = self.cell.detect(frame)
        ends = sorted((b for b in det.boxes if b.cls == "endpoint"), key=lambda b: -b.score)[:2]
        knots = [b for b in det.boxes if b.cls == "knot"]
        seen = f"{len(ends)} endpoint(s), {len(knots)} knot(s)"
        if self.knots_before is not None:  # what the last untangling action achieved
            self.no_progress = self.no_progress + 1 if len(knots) + (self.stop_at is not None) >= self.knots_before else 0
            self.knots_before = None
        if self.stop_at is not None:
            stop = self._stop_box(frame, self.stop_at)
            if not any(_overlaps(b.box, stop) for b in knots):
                knots = [m.Box(cls="knot", box=stop, score=0.0)] + knots
                seen += ", 1 where the physical trace stopped"
            self.stop_at = None
        self._seen = sum(b.cls == "knot" for b in det.boxes)
        if self.no_progress >= self.cfg.shake_after:
            self.no_progress = 0
            return self._shake(frame, ends, f"{seen}; {self.cfg.shake_after} untangling actions without fewer knots")
        if not ends:
            return self._expose(frame, "no-endpoint:exposure", seen)
        if knots:
            self.laid_out = False
            return self._untangle_cage_cage(frame, ends, knots, seen)
        if len(ends) < 2:
            return self._expose(frame, "one-endpoint-no-knot:exposure", seen)
        if not self.laid_out:
            self.laid_out = True
            return self._reidemeister(frame, ends, "no-knot:reidemeister", seen)
        return self._physical_trace(frame, ends, seen)

    # --- untangling -----------------------------------------------------------------------

    def _untangle_cage_cage(self, frame, ends, knots, seen) -> StepOutcome:
        traces = [(e, self.cell.trace(frame, centre(e.box), "knot", knots)) for e in ends]
        reaching = [(e, t) for e, t in traces if t.target >= 0 and t.paths]
        if reaching:  # whatever the trace's status
            e, t = min(reaching, key=lambda et: et[1].length_m)
            knot, tail, length = knots[t.target], t.paths[t.best][-TAIL_POINTS:], t.length_m
            how = f"trace {t.status} {length:.2f} m to knot {t.target}"
        else:  # no trace reaches a knot: the knot nearest an endpoint, approached straight
            e, knot = min(((e, kb) for e in ends for kb in knots),
                          key=lambda ek: float(np.linalg.norm(np.subtract(centre(ek[0].box), centre(ek[1].box)))))
            a, b = np.asarray(centre(e.box)), np.asarray(centre(knot.box))
            tail = [tuple(map(float, a + (b - a) * f)) for f in np.linspace(0.5, 1.0, TAIL_POINTS)]
            length = float(np.linalg.norm(pixels.deproject(frame, a)[:2] - pixels.deproject(frame, b)[:2]))
            how = "no trace reached a knot: the knot nearest an endpoint"
        self._acted_on = knot.box
        cp = self.cell.cagepinch(frame, knot.box, tail, 0)
        a, b = (np.array(pixels.grasp_point(frame, uv, snap_radius_px(frame))) for uv in (cp.cage, cp.pinch))
        detail = f"{seen}; {how}; cage-pinch score {cp.cage_score * cp.pinch_score:.2f} (not gated)"
        if not pairing_reaches(a, b):
            return self._act("knot-out-of-reach:exposure", self._knot_exposure(frame, knot), detail)
        self.knots_before = len(knots)
        start = float(np.linalg.norm(a[:2] - b[:2]))
        sep = min(MAX_SEPARATION, max(length + self.cfg.separation_margin_m, start + 0.05))
        d = self._decide("knot:cage-cage", "CageCageDilation/1", f"{detail}; separation {sep:.2f} m")
        while True:
            r = self.cell.move(m.CageCageDilation(id="", a=tuple(a), b=tuple(b), separation_m=round(sep, 3),
                                                  lift_m=self.cfg.cage_cage_lift_m))
            if r.status == "ok" or "stand" not in r.reason or sep - 0.05 < self.cfg.min_separation_m:
                break
            sep -= 0.05
        return self._unless_out_of_reach(frame, knot, self._outcome(d, [r]), detail, {})

    # --- termination: the physical trace ------------------------------------------------------

    def _physical_trace(self, frame, ends, seen) -> StepOutcome:
        """Hold an endpoint, cage the cable `cage_offset_m` further along it (on the tracer's
        cable-mode path toward the other end, whatever its status) and pull the cable through
        the cage: PhysicalTrace. Either end may be held; an end whose pairing no arm reaches,
        or where the holder has no room to pull, gives way to the other; with neither, the
        cable is pulled in toward the middle."""
        try:
            grasps = self._endpoint_grasps(frame, ends, lift_z=TRACE_LIFT_Z)
        except GraspUnusable as e:
            return self._pull_in(frame, f"no-knot:endpoint-{e.why}:exposure", e, seen)
        except EndsTogether as e:
            return self._act("no-knot:ends-together:exposure", self._separate_ends(frame, ends), f"{seen}; {e}")
        tried = []
        for end, other in ((ends[0], ends[1]), (ends[1], ends[0])):
            hold = min(grasps, key=lambda g: float(np.linalg.norm(g[:2] - pixels.deproject(frame, centre(end.box))[:2])))
            t = self.cell.trace(frame, centre(end.box), "cable", [m.Box(cls="endpoint", box=other.box, score=1.0)])
            cage = self._along(frame, t.paths[t.best], hold, self.cfg.cage_offset_m) if t.paths and t.best >= 0 else None
            if cage is None:
                tried.append("no path to cage on")
                continue
            if not pairing_reaches(cage, hold, lift=TRACE_LIFT_Z):
                tried.append("the arms reach no pairing of hold and cage")
                continue
            d = self._decide("no-knot:physical-trace", "PhysicalTrace/1",
                             f"{seen}; hold at {np.round(hold, 3).tolist()}, cage {self.cfg.cage_offset_m:.2f} m along")
            r = self.cell.move(m.PhysicalTrace(id="", hold=tuple(map(float, hold)), cage=tuple(map(float, cage)),
                                               stroke_m=self.cfg.trace_stroke_m, max_strokes=self.cfg.trace_max_strokes,
                                               speed_m_s=self.cfg.slide_speed_m_s))
            if r.status != "ok" and r.reason.startswith("refused"):
                tried.append(r.reason)
                continue
            return self._slid(self._outcome(d, [r]), r)
        e = GraspUnusable("left" if grasps[0][0] <= 0 else "right", grasps[0], "no-room-to-trace")
        return self._pull_in(frame, "no-knot:no-physical-trace:exposure", e, f"{seen}; {'; '.join(tried)}")

    def _slid(self, out: StepOutcome, r: m.PrimitiveResult) -> StepOutcome:
        """What a physical trace found: a knot at the cage (the next untangling acts there),
        the far end through the cage (DONE), or neither (lay the cable out and trace again)."""
        self.laid_out = False
        s = r.slide
        if r.status != "ok" or s is None:
            return out
        if s.stopped:
            self.stop_at = np.asarray(s.point, float)
            out.decision = replace(out.decision, branch="no-knot:physical-trace:knot",
                                   detail=f"{out.decision.detail}; a knot stopped it after {s.length_m:.2f} m")
        elif s.reached_end:
            out.decision = replace(out.decision, branch="no-knot:physical-trace:done",
                                   detail=f"{out.decision.detail}; the far end passed the cage after {s.length_m:.2f} m")
            out.done = True
        else:
            out.decision = replace(out.decision, detail=f"{out.decision.detail}; inconclusive after {s.length_m:.2f} m")
        return out

    @staticmethod
    def _along(frame, path_px, hold: np.ndarray, offset_m: float) -> np.ndarray | None:
        """The world point `offset_m` along the traced path past its point nearest `hold`,
        none when the path is shorter."""
        W = np.array([pixels.grasp_point(frame, uv) for uv in path_px])
        if len(W) < 2:
            return None
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(W[:, :2], axis=0), axis=1))])
        q = float(s[int(np.argmin(np.linalg.norm(W[:, :2] - hold[:2], axis=1)))]) + offset_m
        if q > s[-1]:
            return None
        return np.array([np.interp(q, s, W[:, i]) for i in range(3)])

    def _stop_box(self, frame, point) -> tuple[float, float, float, float]:
        u, v = pixels.to_pixel(frame, point)
        half = self.cfg.stop_box_mm / 2 / (1000.0 * pixels.table_depth(frame) / frame.intrinsics.fx)
        return (u - half, v - half, u + half, v + half)

    # --- shaking ------------------------------------------------------------------------------

    def _shake(self, frame, ends, detail) -> StepOutcome:
        """Pinch the cable (by an endpoint when one shows, else the cable nearest the middle),
        shake it over the middle and lay it down there."""
        rng = self._rng()
        grasp = None
        for e in ends:
            t = self.cell.trace(frame, centre(e.box), "endpoint", [])
            uv = t.paths[t.best][-1] if t.paths and t.best >= 0 else centre(e.box)
            g = np.array(pixels.grasp_point(frame, uv, snap_radius_px(frame)))
            if reachable_any(g):
                grasp = g
                break
        if grasp is None:
            _, W = pixels.cable_world_points(frame)
            W = W[pixels.within_reach(W)] if len(W) else W
            if len(W) == 0:
                return self._expose(frame, "no-progress:exposure", detail)
            grasp = W[int(np.argmin(np.linalg.norm(W[:, :2] - WORKSPACE_CENTRE[:2], axis=1)))]
        place = np.array([*(WORKSPACE_CENTRE[:2] + rng.uniform(-0.08, 0.08, 2)), 0.02])
        cmd = m.Shake(id="", grasp=tuple(map(float, grasp)), place=tuple(map(float, place)), lift_m=self.cfg.shake_lift_m,
                      amplitude_m=self.cfg.shake_amplitude_m, frequency_hz=self.cfg.shake_frequency_hz,
                      cycles=self.cfg.shake_cycles, seed=int(rng.integers(1 << 31)))
        self.laid_out = False
        return self._act("no-progress:shake", cmd, detail)


def _overlaps(a, b) -> bool:
    return not (a[2] < b[0] or b[2] < a[0] or a[3] < b[1] or b[3] < a[1])
