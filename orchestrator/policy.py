"""The SGTM 2.0 policy (the paper's algorithm figure) and its ablation SGTM 2.0(-U).

One `step` looks at the cable and acts: detect; no endpoint visible, or fewer than two and no
knots: exposure; two endpoints and no knots: incremental Reidemeister move, detecting knots at
its waypoints, DONE only if no view shows one; knots visible: trace from the visible
endpoint(s) to the nearest knot; no certain trace: Reidemeister move (two endpoints) or
exposure (one); a certain trace: cage-pinch points; NETWORK_CERTAIN: cage-pinch dilation, the
arms pulled apart at least the traced cable length from the endpoint to the knot; else a
partial cage-pinch dilation. Only the knot nearest an endpoint is acted on. SGTM 2.0 also
traces the laid-out cable end to end before DONE (orchestrator/traced_topology.py): a knot
the views missed but the traced diagram holds withholds DONE, and the next step acts on it.

The policy sees only what its `Cell` gives it: frames, perception replies and primitive
results. It never reads the world's ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from msgspec.structs import replace

from orchestrator import pixels, traced_topology
from orchestrator.progress import SAME_IOU, LoopGuard
from orchestrator.config import POLICIES, PolicyConfig  # noqa: F401 (POLICIES: the policies by name)
from schemas import messages as m
from services.vision.boxes import iou
from services.robot import LAYOUT_Y, MAX_SEPARATION, MIN_LIFT_Z, WORKSPACE_CENTRE, pairing_reaches, reachable

TAIL_POINTS = 12  # trace points handed to the cage-pinch network (the segment entering the knot)
SNAP_MM = 15.0  # grasp pixels move onto the nearest cable pixel this close (at the table)
PULL_IN_RADIUS_M = 0.12  # an end no arm can lift is pulled in by the cable this close to it
EDGE_TOUCH_M = 0.01  # cable this close to the table's edge, in the image, goes over it
SPREAD_RADIUS_M = 0.40  # a heap is spread outward no farther than this from the workspace centre
HEAP_RADIUS_M = 0.25  # a heap's rim is sought within this of the cable's median point
MIN_SPREAD_PULL_M = 0.15  # a rim is pulled outward at least this far, else another rim point (or in to the centre)
KNOT_EXPOSE_CENTRE = np.array([0.0, -0.05, 0.0])  # where a knot out of reach is dragged: the bimanual middle
# two endpoint grasps nearer than this hold one strand (the ends lie together, and both traces
# down the cable came to one point): spread apart, one gripper slides and the pull drags the
# rest of the cable off the table (a rollout's end went over the far edge to the floor)
GRASP_GAP_M = 0.08
SEPARATE_PULL_M = 0.25  # ends lying together: one is first dragged this far from the other
# cable this near an endpoint seen is not where the one hidden is: pulling it in moves the seen
# end (a rollout pulled at the end it saw, at the image's top, 15 times while the other lay in a heap)
END_CLEAR_M = 0.15
MIN_SPREAD_M = 0.30  # a Reidemeister move narrowed to the camera's view spreads the ends no less than this


class Cell(Protocol):
    """What the policy may do: look, ask perception, move, and say what it decided."""

    def frame(self) -> m.CameraFrame: ...
    def detect(self, frame: m.CameraFrame, threshold: float | None = None) -> m.DetectResult: ...
    def trace(self, frame: m.CameraFrame, start, mode: str, targets: list[m.Box],
              possible_knots: list[m.Box] = ()) -> m.TraceResult: ...
    def cagepinch(self, frame: m.CameraFrame, box, tail, members: int) -> m.CagePinchResult: ...
    def move(self, command: m.Message) -> m.PrimitiveResult: ...
    def decide(self, decision: m.PolicyDecision) -> None: ...


@dataclass
class StepOutcome:
    decision: m.PolicyDecision
    done: bool = False
    primitives: list[str] = field(default_factory=list)  # the command types executed
    refused: str = ""  # why the motion service refused the step's last command, if it did


def refused_for_reach(reason: str) -> bool:
    """A refusal because an arm cannot reach one of the command's points by the motion
    service's exact inverse kinematics, or the arms cannot stand apart as asked: the reach map
    the policy plans with (`reachable`) approximates that test and says yes to a few points
    near the edge of reach that the inverse kinematics refuses."""
    return reason.startswith("refused") and ("joint limits" in reason or "within reach" in reason)


class EndsTogether(Exception):
    """The two endpoint grasps lie too close together to be two arms' grasps."""

    def __init__(self, gap_m: float):
        super().__init__(f"the endpoint grasps lie {100 * gap_m:.0f} cm apart (under {100 * GRASP_GAP_M:.0f} cm)")


class GraspUnusable(Exception):
    """An endpoint's grasp its arm cannot use: out of its reach (`why` "out-of-reach"), or
    reached on the table but not lifted as a move must lift it ("cannot-lift")."""

    def __init__(self, arm: str, point: np.ndarray, why: str):
        super().__init__(f"the {arm} arm {'cannot reach' if why == 'out-of-reach' else 'cannot lift'} its grasp "
                         f"at {np.round(point, 3).tolist()}")
        self.arm, self.point, self.why = arm, np.asarray(point, float), why


def centre(box) -> tuple[float, float]:
    return ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)


def _tag(cmd: m.Message) -> str:
    return cmd.__struct_config__.tag


def _exposure(grasp: np.ndarray, plan: tuple[str, np.ndarray]) -> m.Exposure:
    """An exposure grasping the cable seen at `grasp` (its top surface): at the centre line,
    one radius down, and no lower than that above the table (where the cable bends over the
    table's edge, its top lies below the table top)."""
    arm, target = plan
    g = (float(grasp[0]), float(grasp[1]), max(float(grasp[2]) - pixels.CABLE_RADIUS_M, pixels.CABLE_RADIUS_M))
    return m.Exposure(id="", grasp=g, target=tuple(map(float, target)), arm=arm)


def knot_probability(views: list[float]) -> float:
    """SGTM 2.0's P(knot) of a verification: its views (each the highest calibrated knot score
    of one view) as independent looks at one topology, 1 - prod(1 - p_i)."""
    return 1.0 - float(np.prod([1.0 - v for v in views]))


def _far_from(W: np.ndarray, points, radius_m: float) -> np.ndarray:
    """The world points W (K x 3) farther than `radius_m` from every one of `points`, in the table's plane."""
    for c in points:
        W = W[np.linalg.norm(W[:, :2] - c[:2], axis=1) > radius_m]
    return W


def snap_radius_px(frame: m.CameraFrame) -> float:
    """SNAP_MM in the frame's pixels."""
    return SNAP_MM * pixels.px_per_mm(frame)


class Policy:
    def __init__(self, cell: Cell, config: PolicyConfig, seed: int):
        self.cell, self.cfg, self.seed = cell, config, seed
        self.doubt = False  # the last verification saw a knot below the operating threshold, or proved nothing
        self.traced_boxes: list = []  # knots the last verification's traced topology found
        self.unproven = 0  # verifications in a row whose traced topology did not prove the cable unknotted
        self.edge_pulls = 0  # exposures in a row, before verifying, of cable over the table's edge
        self.loop = LoopGuard(config.loop_window, config.loop_repeats)  # no loop without progress
        self.ignored: list = []  # sub-threshold knot boxes given up on while nothing changes
        self._acted_on = None  # the knot box this step acts on (for the loop guard)

    # --- one step ---------------------------------------------------------------------------

    def step(self, k: int, robot_time_s: float = 0.0) -> StepOutcome:
        self._k, self._t, self._acted_on, self._seen = k, robot_time_s, None, 0
        out = self._step()
        if out.primitives or self._acted_on is not None:
            self.loop.record(self._acted_on, self._seen)
        return out

    def _step(self) -> StepOutcome:
        frame = self.cell.frame()
        det = self.cell.detect(frame)
        ends = sorted((b for b in det.boxes if b.cls == "endpoint"), key=lambda b: -b.score)[:2]
        knots = [b for b in det.boxes if b.cls == "knot"]
        possible = det.possible_knots  # not acted on, but a knot trace through one is uncertain
        self._seen = len(knots)  # at the operating threshold: what the loop rule compares
        seen = f"{len(ends)} endpoint(s), {len(knots)} knot(s)"
        if not knots and self.doubt and len(ends) == 2 and self.cfg.view_floor is not None:
            # the last verification doubted or proved nothing: act on the knots seen at a lower score
            low = self.cell.detect(frame, self.cfg.doubt_floor)
            knots, possible = [b for b in low.boxes if b.cls == "knot"], low.possible_knots
            seen += f", {len(knots)} at score {self.cfg.doubt_floor} after a doubtful verification"
        if not knots and self.traced_boxes and len(ends) == 2:
            # nothing has moved since the verification traced a knot the detector misses
            knots = [m.Box(cls="knot", box=b, score=0.0) for b in self.traced_boxes]
            seen += f", {len(knots)} from the traced topology"
        self.doubt, self.traced_boxes = False, []
        if self.ignored:  # sub-threshold knots given up on stay ignored while nothing changes
            kept = [b for b in knots if b.score >= det.threshold or not any(iou(b.box, x) >= SAME_IOU for x in self.ignored)]
            if len(kept) < len(knots):
                seen += f", {len(knots) - len(kept)} given up on"
            knots = kept
        if not ends:
            return self._expose(frame, "no-endpoint:exposure", seen)
        if len(ends) < 2 and not knots:
            return self._expose(frame, "one-endpoint-no-knot:exposure", seen, ends)
        if not knots:
            return self._verify(frame, ends, seen)
        return self._untangle(frame, ends, knots, possible, seen)

    # --- branches ---------------------------------------------------------------------------

    def _decide(self, branch: str, primitive: str, detail: str = "", **unc) -> m.PolicyDecision:
        d = m.PolicyDecision(step=self._k, branch=branch, primitive=primitive, uncertainty=m.Uncertainty(**unc),
                             detail=detail, robot_time_s=round(self._t, 3),
                             knot_box=tuple(map(float, self._acted_on)) if self._acted_on is not None else None,
                             knots_seen=self._seen)
        self.cell.decide(d)
        return d

    def _act(self, branch: str, cmd: m.Message | None, detail: str, **unc) -> StepOutcome:
        if cmd is None:
            return StepOutcome(self._decide(branch.split(":")[0] + ":none", "", detail + "; nothing to act on", **unc))
        d = self._decide(branch, _tag(cmd), detail, **unc)
        return self._outcome(d, [self.cell.move(cmd)])

    @staticmethod
    def _outcome(d: m.PolicyDecision, results: list[m.PrimitiveResult]) -> StepOutcome:
        """The step's outcome: the primitives that ran (a refused command did not), and why
        the last one was refused, if it was."""
        out = StepOutcome(d, primitives=[r.primitive for r in results if r.status == "ok"])
        if results and results[-1].status != "ok":
            out.decision = replace(d, detail=f"{d.detail}; motion: {results[-1].reason}")
            out.refused = results[-1].reason
        return out

    def _unless_out_of_reach(self, frame, knot: m.Box, out: StepOutcome, detail: str, unc: dict) -> StepOutcome:
        """An untangling the motion service refused as out of an arm's reach: the knot is out
        of reach, so it is dragged toward the middle now, as one the reach map places out of
        reach is (the next step, seeing the same view, would ask for the same grasps: a
        rollout stopped after three such steps with nothing done)."""
        if out.primitives or not refused_for_reach(out.refused):
            return out
        cmd = self._knot_exposure(frame, knot) or self._boundary_exposure(frame)
        return self._act("knot-out-of-reach:exposure", cmd, f"{detail}; motion: {out.refused}", **unc)

    def _untangle(self, frame, ends, knots, possible, seen) -> StepOutcome:
        traces = [(e, self.cell.trace(frame, centre(e.box), "knot", knots, possible)) for e in ends]
        reaching = [(e, t) for e, t in traces if t.target >= 0 and t.paths]
        certain = [(e, t) for e, t in reaching if t.status == "TRACE_CERTAIN"]
        statuses = ", ".join(t.status for _, t in traces)
        if certain:
            e, t = min(certain, key=lambda et: et[1].length_m)
        elif reaching and not self.cfg.reidemeister_on_trace_uncertainty:
            e, t = min(reaching, key=lambda et: et[1].length_m)  # -U: act on the uncertain trace
        elif len(ends) == 2:
            return self._reidemeister(frame, ends, "trace-uncertain:reidemeister", f"{seen}; traces {statuses}",
                                      trace="TRACE_UNCERTAIN")
        else:
            return self._expose(frame, "trace-uncertain:exposure", f"{seen}; traces {statuses}", ends,
                                trace="TRACE_UNCERTAIN")
        knot = knots[t.target]
        tail = t.paths[t.best][-TAIL_POINTS:]
        cp = self.cell.cagepinch(frame, knot.box, tail, self.cfg.cagepinch_members)
        cage, pinch = (np.array(pixels.grasp_point(frame, uv, snap_radius_px(frame))) for uv in (cp.cage, cp.pinch))
        unc = {"trace": t.status, "network": cp.status}
        detail = (f"{seen}; trace {t.length_m:.2f} m to knot {t.target}; cage-pinch score "
                  f"{cp.cage_score * cp.pinch_score:.2f} (kappa {cp.kappa:.2f})")
        self._acted_on = knot.box
        if self.loop.looping(knot.box, self._seen):
            partial = cp.status != "NETWORK_CERTAIN" and self.cfg.partial_dilation
            return self._break_loop(frame, ends, knot, self._seen, partial, cage, pinch, t.length_m, detail, unc)
        if not pairing_reaches(cage, pinch):
            return self._act("knot-out-of-reach:exposure", self._knot_exposure(frame, knot), detail, **unc)
        if cp.status == "NETWORK_CERTAIN" or not self.cfg.partial_dilation:
            # the ablation dilates on uncertain traces and networks too
            branch = "certain:cage-pinch" if t.status == "TRACE_CERTAIN" and cp.status == "NETWORK_CERTAIN" \
                else "uncertain-ignored:cage-pinch"
            out = self._dilate(branch, cage, pinch, t.length_m, detail, unc)
        else:
            cmd = m.PartialCagePinchDilation(id="", cage=tuple(cage), pinch=tuple(pinch))
            out = self._act("network-uncertain:partial-cage-pinch", cmd, detail, **unc)
        return self._unless_out_of_reach(frame, knot, out, detail, unc)

    def _break_loop(self, frame, ends, knot, n_knots: int, partial: bool, cage, pinch, traced_m: float,
                    detail: str, unc: dict) -> StepOutcome:
        """The same knot acted on again and again with nothing changed: do something else, more
        each time the loop comes back while the window remembers it. A partial dilation becomes
        a full one (commit on the points the network doubted), once; then the cable is laid out
        again by a Reidemeister move where both endpoints show; a knot the detector scores below
        its threshold is given up on while nothing changes; else the cable around is exposed
        (spread) rather than the knot acted on again."""
        n = self.loop.times_broken(knot.box, n_knots)
        self.loop.broke(knot.box, n_knots)
        detail = f"{detail}; acted on {self.loop.repeats(knot.box, n_knots)} times with nothing changed (loop {n + 1})"
        if n == 0 and partial and pairing_reaches(cage, pinch):
            return self._unless_out_of_reach(frame, knot, self._dilate("loop:cage-pinch", cage, pinch, traced_m, detail, unc),
                                             detail, unc)
        self._acted_on = None  # what follows does not act on the knot
        if knot.score < 0.99:  # a sub-threshold box (a doubt, a traced knot): let it go while nothing changes
            self.ignored.append(knot.box)
            return StepOutcome(self._decide("loop:give-up-on-knot", "", detail, **unc))
        if len(ends) == 2 and n % 2 == (1 if partial else 0):
            return self._reidemeister(frame, ends, "loop:reidemeister", detail, **unc)
        return self._act("loop:exposure", self._spread_exposure(frame, self._rng()) or self._boundary_exposure(frame),
                         detail, **unc)

    def _dilate(self, branch: str, cage, pinch, traced_m: float, detail: str, unc: dict) -> StepOutcome:
        """Pull the arms at least the traced length apart (so the free end passes through the
        knot), as far as reach allows: shorter separations are tried when the arms cannot
        stand so far apart along this axis."""
        start = float(np.linalg.norm(cage[:2] - pinch[:2]))
        sep = min(MAX_SEPARATION, max(traced_m + self.cfg.separation_margin_m, start + 0.05))
        d = self._decide(branch, "CagePinchDilation/1", f"{detail}; separation {sep:.2f} m", **unc)
        while True:
            r = self.cell.move(m.CagePinchDilation(id="", cage=tuple(cage), pinch=tuple(pinch), separation_m=round(sep, 3)))
            if r.status == "ok" or "stand" not in r.reason or sep - 0.05 < self.cfg.min_separation_m:
                break
            sep -= 0.05
        return self._outcome(d, [r])

    def _endpoint_grasps(self, frame, ends, lift_z: float = MIN_LIFT_Z) -> tuple[np.ndarray, np.ndarray]:
        """Grasp points slightly down the cable from each endpoint (endpoint-mode traces),
        left arm for the left one. Raises EndsTogether when the two lie within GRASP_GAP_M (one
        strand), GraspUnusable when an arm cannot reach its point, or cannot lift it as a
        Reidemeister move must (the motion service would refuse the move)."""
        pts = []
        for e in ends:
            t = self.cell.trace(frame, centre(e.box), "endpoint", [])
            uv = t.paths[t.best][-1] if t.paths and t.best >= 0 else centre(e.box)
            pts.append(np.array(pixels.grasp_point(frame, uv, snap_radius_px(frame))))
        gap = float(np.linalg.norm(pts[0][:2] - pts[1][:2]))
        if gap < GRASP_GAP_M:
            raise EndsTogether(gap)
        left, right = sorted(pts, key=lambda p: p[0])
        for arm, p in (("left", left), ("right", right)):
            if not reachable(arm, p):
                raise GraspUnusable(arm, p, "out-of-reach")
        for arm, p in (("left", left), ("right", right)):
            if not reachable(arm, np.array([p[0], p[1], lift_z])):
                raise GraspUnusable(arm, p, "cannot-lift")
        return left, right

    def _reidemeister(self, frame, ends, branch, detail, **unc) -> StepOutcome:
        try:  # lifted at least MIN_LIFT_Z, or as little as the move lifts (SGTM 1.0's low move)
            g = self._endpoint_grasps(frame, ends, lift_z=min(MIN_LIFT_Z, self.cfg.reidemeister_lift_m))
        except GraspUnusable as e:
            return self._pull_in(frame, f"{branch.split(':')[0]}:endpoint-{e.why}:exposure", e, detail, **unc)
        except EndsTogether as e:
            return self._act(f"{branch.split(':')[0]}:ends-together:exposure", self._separate_ends(frame, ends),
                             f"{detail}; {e}", **unc)
        cmd = m.ReidemeisterMove(id="", left_grasp=tuple(g[0]), right_grasp=tuple(g[1]),
                                 lift_m=self.cfg.reidemeister_lift_m, spread_m=self._spread(frame),
                                 layout=self.cfg.reidemeister_layout)
        return self._act(branch, cmd, detail, **unc)

    def _spread(self, frame) -> float:
        """The Reidemeister move's spread: the setting's, narrowed so that the laid-out ends (at
        x = -spread/2 and +spread/2, between the workspace centre's line and LAYOUT_Y) stay
        `layout_view_margin_m` inside the camera's view, where the views after it see them."""
        s = self.cfg.reidemeister_spread_m
        if self.cfg.layout_view_margin_m <= 0:
            return s
        lo, hi = pixels.view_x_range(frame, float(WORKSPACE_CENTRE[1]), LAYOUT_Y)
        half = min(s / 2, -lo - self.cfg.layout_view_margin_m, hi - self.cfg.layout_view_margin_m)
        return round(min(s, max(2 * half, MIN_SPREAD_M)), 3)

    def _pull_in(self, frame, branch, e: GraspUnusable, detail, **unc) -> StepOutcome:
        """An endpoint's grasp beyond or at the edge of its arm's reach: pull the cable there
        (the nearest point an arm can carry, within PULL_IN_RADIUS_M) in toward the middle,
        where both arms can take it up. A pull of some other stretch of cable leaving the
        workspace (the boundary exposure, the fallback) can leave the end where it was: a
        rollout repeated it 49 times."""
        _, W = pixels.cable_world_points(frame)
        near = W[np.linalg.norm(W[:, :2] - e.point[:2], axis=1) <= PULL_IN_RADIUS_M] if len(W) else W
        cmd = None
        for g in near[np.argsort(np.linalg.norm(near[:, :2] - e.point[:2], axis=1))][:60]:
            plan = pixels.pull_toward_centre(g, WORKSPACE_CENTRE, self.cfg.exposure_pull_m)
            if plan:
                cmd = _exposure(g, plan)
                break
        return self._act(branch, cmd or self._boundary_exposure(frame), f"{detail}; {e}", **unc)

    def _verify(self, frame, ends, seen) -> StepOutcome:
        """The incremental Reidemeister move: the cable is looked at between stages (SGTM 2.0)
        and after the lay-out; DONE only if no view shows a knot (and, for SGTM 2.0, the
        traced topology proves there is none, or has failed to twice in a row), or, for SGTM
        2.0, if the traced topology proves there is none whatever the views
        (`proof_overrides_views`)."""
        if self.edge_pulls < self.cfg.edge_pulls_before_verifying and len(pixels.edge_points(frame, EDGE_TOUCH_M)[1]):
            self.edge_pulls += 1
            return self._expose(frame, "no-knot:cable-over-edge:exposure", seen)
        self.edge_pulls = 0
        try:
            g = self._endpoint_grasps(frame, ends)
        except GraspUnusable as e:
            return self._pull_in(frame, f"no-knot:endpoint-{e.why}:exposure", e, seen)
        except EndsTogether as e:
            return self._act("no-knot:ends-together:exposure", self._separate_ends(frame, ends), f"{seen}; {e}")
        n, spread = self.cfg.n_stages, self._spread(frame)
        d = self._decide("no-knot:incremental-reidemeister", "IncrementalReidemeisterStage/1", seen)
        out = StepOutcome(d)
        views, last = [], None
        for s in range(n):
            r = self.cell.move(m.IncrementalReidemeisterStage(
                id="", left_grasp=tuple(g[0]), right_grasp=tuple(g[1]), stage=s, n_stages=n,
                lift_m=self.cfg.reidemeister_lift_m, spread_m=spread))
            if r.status != "ok":
                out.decision = replace(d, detail=f"{seen}; stage {s}: {r.reason}")
                return out
            out.primitives.append(r.primitive)
            if s == n - 1 or self.cfg.intermediate_views:
                view = self.cell.frame()
                det = self.cell.detect(view, self.cfg.view_floor)
                views.append(max((b.score for b in det.boxes if b.cls == "knot"), default=0.0))
                last = (view, det)
        if self.cfg.view_floor is None:  # the ablation: a knot at the operating threshold
            p_knot = float(any(views))
        else:
            p_knot = knot_probability(views)
        scores = ", ".join(f"{v:.2f}" for v in views)
        # the traced topology, where its reading can decide: the views said DONE, or a proof overrides them
        read = self.cfg.traced_topology and (p_knot < self.cfg.done_below or self.cfg.proof_overrides_views)
        topo = self._traced_topology(*last) if read else None
        traced = (f"; {topo.summary}" if topo else "; no whole-cable trace") if self.cfg.traced_topology else ""
        if p_knot >= self.cfg.done_below and not (self.cfg.proof_overrides_views and topo and topo.proves_unknotted):
            self.doubt, self.unproven = True, 0
            obs = f"P(knot) {p_knot:.2f} from {len(views)} view(s) (max knot scores {scores})"
            out.decision = self._decide("no-knot:incremental-reidemeister:knot-seen", "", obs, observation=obs)
            return out
        rel = "<" if p_knot < self.cfg.done_below else ">="
        obs = f"P(knot) {p_knot:.2f} {rel} {self.cfg.done_below} over {len(views)} view(s) (max knot scores {scores}){traced}"
        if self.cfg.traced_topology:
            if topo and topo.knots:
                self.traced_boxes, self.unproven = topo.knot_boxes, 0
                out.decision = self._decide("no-knot:incremental-reidemeister:knot-traced", "", obs, observation=obs)
                return out
            if not (topo and topo.proves_unknotted) and self.unproven < self.cfg.unproven_reverifications:
                # unproven: act first on any knot the views saw below the threshold (a loose knot
                # the views alone score under `done_below` on every verification), then verify again
                self.unproven, self.doubt = self.unproven + 1, True
                obs += f"; verifying again ({self.unproven} of {self.cfg.unproven_reverifications})"
                out.decision = self._decide("no-knot:incremental-reidemeister:unproven", "", obs, observation=obs)
                return out
        self.unproven = 0
        out.decision = self._decide("no-knot:done", "", obs, observation=obs)
        out.done = True
        return out

    def _traced_topology(self, frame, det) -> traced_topology.TracedTopology | None:
        """The knots of the cable traced between the two most likely endpoints; None without
        two, or without a trace of the cable's whole length between them."""
        def trace(start, target_box):
            return self.cell.trace(frame, start, "cable", [m.Box(cls="endpoint", box=target_box, score=1.0)]).paths

        return traced_topology.of_detection(frame, det, trace, self.cfg.cable_length_m, self.cfg.shallow_crossing_deg)

    # --- exposure -----------------------------------------------------------------------------

    def _rng(self) -> np.random.Generator:
        return np.random.default_rng([self.seed, self._k, 7])

    def _expose(self, frame, branch, detail, ends=(), **unc) -> StepOutcome:
        """An exposure to find the endpoints not seen: the cable leaving the workspace is
        pulled in, but not by the stretches within END_CLEAR_M of the endpoints `ends` seen."""
        seen = [pixels.deproject(frame, centre(e.box)) for e in ends]
        return self._act(branch, self._boundary_exposure(frame, seen), detail, **unc)

    def _boundary_exposure(self, frame, clear=()) -> m.Exposure | None:
        """Pull a segment of cable that leaves the reachable workspace in the image, sampled
        at random (seeded), toward the centre. Cable that went over the table's edge is
        pulled first, and far (`edge_pull_m`, through the centre): the weight of what hangs
        drags a shorter pull back over the edge once the gripper lets go. Cable within
        END_CLEAR_M of the world points `clear` (endpoints seen) is left alone. With nothing
        leaving (or none an arm can pull), the heap is spread instead."""
        rng = self._rng()
        leaving = lambda f: pixels.boundary_points(f, clear=clear, clear_m=END_CLEAR_M)  # noqa: E731
        for points, pull, beyond in ((pixels.edge_points, self.cfg.edge_pull_m, True),
                                     (leaving, self.cfg.exposure_pull_m, False)):
            W = _far_from(points(frame)[1], clear, END_CLEAR_M)
            if len(W) == 0:
                continue
            for g in W[rng.permutation(len(W))[:20]]:
                towards = WORKSPACE_CENTRE
                if beyond:  # a point `pull` away through the centre, so the pull is not cut short there
                    d = WORKSPACE_CENTRE[:2] - g[:2]
                    towards = np.array([*(g[:2] + pull * d / max(float(np.linalg.norm(d)), 1e-6)), 0.0])
                plan = pixels.pull_toward_centre(g, towards, pull)
                if plan:
                    return _exposure(g, plan)
        return self._spread_exposure(frame, rng, clear)

    def _spread_exposure(self, frame, rng: np.random.Generator, clear=()) -> m.Exposure | None:
        """All the cable on the table, its ends hidden in it: pull a strand on the rim of the
        heap (within HEAP_RADIUS_M of the cable's median point) outward, away from its middle,
        staying well on the table; a rim out at the side (nowhere farther to go) is pulled in
        instead. Not within END_CLEAR_M of `clear`."""
        _, W = pixels.cable_world_points(frame)
        W = W[pixels.within_reach(W)] if len(W) else W
        if len(W) == 0:
            return None
        middle = np.median(W[:, :2], axis=0)
        W = _far_from(W, clear, END_CLEAR_M)
        if len(W) == 0:
            return None
        dist = np.linalg.norm(W[:, :2] - middle, axis=1)
        heap = dist <= HEAP_RADIUS_M  # the heap, not a strand that leads away from it
        if heap.any():
            W, dist = W[heap], dist[heap]
        rim = W[dist >= np.quantile(dist, 0.9)]
        for g in rim[rng.permutation(len(rim))[:20]]:
            out = (g[:2] - middle) / max(float(np.linalg.norm(g[:2] - middle)), 1e-6)
            for f in np.linspace(self.cfg.exposure_pull_m, MIN_SPREAD_PULL_M, 4):  # a shorter pull spreads nothing
                t = g[:2] + f * out
                if np.linalg.norm(t - WORKSPACE_CENTRE[:2]) <= SPREAD_RADIUS_M:
                    plan = pixels.pull_toward_centre(g, np.array([*t, 0.0]), f)
                    if plan:
                        return _exposure(g, plan)
        for g in rim[rng.permutation(len(rim))[:20]]:
            plan = pixels.pull_toward_centre(g, WORKSPACE_CENTRE, self.cfg.exposure_pull_m)
            if plan:
                return _exposure(g, plan)
        return None

    def _separate_ends(self, frame, ends) -> m.Exposure | None:
        """Two endpoints lying together: drag one by its end SEPARATE_PULL_M away from the
        other (from the cable's middle, when they lie on each other), else toward the
        workspace centre, staying well on the table; the spread exposure when no arm can."""
        tips = [np.array(pixels.grasp_point(frame, centre(e.box), snap_radius_px(frame))) for e in ends]

        def middle():  # of the cable seen: found only for ends lying on each other
            _, W = pixels.cable_world_points(frame)
            return np.median(W[:, :2], axis=0) if len(W) else WORKSPACE_CENTRE[:2]

        for i in np.argsort([np.linalg.norm(t[:2] - WORKSPACE_CENTRE[:2]) for t in tips]):
            tip, other = tips[i], tips[1 - i]
            away = tip[:2] - (other[:2] if np.linalg.norm(tip[:2] - other[:2]) >= 0.02 else middle())
            for d in (away, WORKSPACE_CENTRE[:2] - tip[:2]):
                if np.linalg.norm(d) < 1e-6:
                    continue
                t = tip[:2] + SEPARATE_PULL_M * d / np.linalg.norm(d)
                if np.linalg.norm(t - WORKSPACE_CENTRE[:2]) > SPREAD_RADIUS_M:
                    continue
                plan = pixels.pull_toward_centre(tip, np.array([*t, 0.0]), SEPARATE_PULL_M)
                if plan:
                    return _exposure(tip, plan)
        return self._spread_exposure(frame, self._rng())

    def _knot_exposure(self, frame, knot: m.Box) -> m.Exposure | None:
        """A knot out of reach: grasp the reachable cable nearest the knot, outside its box,
        and drag it so that the knot lands in the middle of the bimanual region."""
        px, W = pixels.cable_world_points(frame)
        if len(W) == 0:
            return None
        b = knot.box
        outside = ~((px[:, 0] >= b[0]) & (px[:, 0] <= b[2]) & (px[:, 1] >= b[1]) & (px[:, 1] <= b[3]))
        kc = pixels.deproject(frame, centre(b))
        cand = list(np.nonzero(outside & pixels.within_reach(W))[0])
        if not cand:
            return None
        cand.sort(key=lambda i: float(np.linalg.norm(W[i, :2] - kc[:2])))
        shift = float(np.linalg.norm(KNOT_EXPOSE_CENTRE[:2] - kc[:2]))
        for i in cand[:10]:
            g = W[i]
            plan = pixels.pull_toward_centre(g, g + (KNOT_EXPOSE_CENTRE - kc), shift)
            if plan:
                return _exposure(g, plan)
        return None
