"""The analytic multi-hypothesis cable tracer of SGTM 2.0.

From a start pixel it keeps a beam of candidate paths over the cable's pixels and expands each
by successor points that do not turn sharply from its direction. A path ends on entering a
target box (knot mode), after a fixed length along the cable (endpoint mode), or where the
cable ends (a dead end). A box is fitted to the end points of all final paths: wider than
`knot_box_mm` (knot mode) or `endpoint_box_mm` (endpoint mode) gives TRACE_UNCERTAIN;
otherwise TRACE_CERTAIN with the best path. The paper's 24 px and 12 px were pixels of its
camera; every size here is in millimetres at the table, turned into pixels by the frame's own
scale (from its depth), so that any camera at any distance traces alike. In knot
mode, a best path that passes through a possible knot (a knot box the detector scored below its
operating threshold) before its target is TRACE_UNCERTAIN too: the knot first from the start
may be the one the detector was unsure of, and the target the one after it.

Cable mode is knot mode for a whole-cable trace, from one endpoint into the other's box (the
policy's check on DONE, orchestrator/traced_topology.py): each path branches more, a path that
enters the end's box also goes on (the cable may pass by its end before it gets there), and
final paths that end together are all kept, since only their lengths tell a path that went
round every loop from one that cut across.

The cable is segmented by brightness (the paper's assumption: it can be told from the
background by colour thresholding). Work is bounded: at most `max_steps` expansions of at most
`beam` paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.vision.cable import cable_mask

@dataclass
class TracerConfig:
    # sizes in millimetres at the table: the pixel sizes the tracer was tuned with (6, 8, 3, 24
    # and 12 px of a 1032 px wide frame, scaled to the 640 px frames of 2.55 mm per pixel it
    # ran on), kept at their meaning
    step_mm: float = 9.5  # successor distance
    max_turn_deg: float = 40.0  # successors turning more than this are not candidates
    n_turns: int = 9  # candidate directions spread over [-max_turn, +max_turn]
    beam: int = 12  # paths kept per step
    children: int = 3  # successors of one path that compete for the beam
    cable_children: int = 4  # ... in cable mode, which must get through loosened knots
    merge_mm: float = 4.7  # paths whose heads meet with the same heading are one hypothesis
    knot_box_mm: float = 38.0  # end-box size above which a knot trace is uncertain
    endpoint_box_mm: float = 19.0  # ... an endpoint-grasp trace
    endpoint_length_m: float = 0.05  # endpoint mode stops this far along the cable
    max_length_m: float = 3.0  # no trace is longer than the cable
    max_steps: int = 600
    snap_mm: float = 12.6  # the start may lie this far from the cable
    # cable mode: a path may run along its own earlier trail this far, no further. Where a loop
    # crosses itself at a shallow angle, its steps land on the first pass while the two are
    # less than ~6 mm apart: over 2 x 6 mm / tan(angle), 56 mm at 12 degrees, 33 mm at 20; a
    # path going round a loop a second time stays on its trail. 0 refuses every step along it
    # (knot and endpoint modes; cable mode before the PhoXi's laid-out loops, docs/policy.md)
    trail_run_mm: float = 60.0
    min_dead_end_mm: float = 50.0  # shorter dead ends (a plug's own tip: the PhoXi's show ~45 mm long) are not final paths
    turn_weight: float = 1.0
    center_weight: float = 0.6


@dataclass
class Path:
    pts: np.ndarray  # n x 2 (u, v)
    heading: float  # radians, image frame (u right, v down)
    score: float = 0.0
    length_px: float = 0.0
    length_m: float = 0.0
    target: int = -1
    done: str = ""  # "", "target", "length", "dead-end", "steps"
    trail_run_px: float = 0.0  # how far its last steps ran along its own earlier trail

    @property
    def points(self) -> list[tuple[float, float]]:
        return [(float(u), float(v)) for u, v in self.pts]


@dataclass
class TraceOutput:
    status: str
    paths: list[Path]
    best: int
    end_box: tuple[float, float, float, float]
    target: int = -1
    reason: str = ""
    steps: int = 0
    mask: np.ndarray | None = field(default=None, repr=False)


def _box_of(points: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    a = np.asarray(points, float)
    return float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 0].max()), float(a[:, 1].max())


def _in_box(p: tuple[float, float], box) -> bool:
    return box[0] <= p[0] <= box[2] and box[1] <= p[1] <= box[3]


def boxes_passed(points, boxes) -> list[int]:
    """Indices of the `boxes` that one of `points` (u, v) lies in."""
    return [i for i, b in enumerate(boxes) if any(_in_box(tuple(p), b) for p in points)]


class Tracer:
    def __init__(self, config: TracerConfig | None = None):
        self.cfg = config or TracerConfig()

    def trace(
        self,
        rgb: np.ndarray,
        start: tuple[float, float],
        mode: str,
        targets: list[tuple[float, float, float, float]] = (),
        metres_per_px: float | np.ndarray = 0.002,
        possible_knots: list[tuple[float, float, float, float]] = (),
        mask: np.ndarray | None = None,
    ) -> TraceOutput:
        """Trace from `start` (u, v). `metres_per_px` is a scalar or an H x W map (from depth).
        `possible_knots` (knot mode): boxes the best path must not pass through to be certain.
        `mask`: the cable's pixels (default: by brightness alone, `cable_mask`)."""
        cfg = self.cfg
        h, w = rgb.shape[:2]
        mask = cable_mask(rgb) if mask is None else mask
        # pixels per millimetre on the cable, from the frame's own depth
        if np.ndim(metres_per_px) == 0:
            mpp_cable = float(metres_per_px)
        else:
            mpp_all = np.asarray(metres_per_px)
            mpp_cable = float(np.median(mpp_all[mask > 0] if mask.any() else mpp_all))
        scale = 1.0 / (1000.0 * mpp_cable)
        step = max(2.0, cfg.step_mm * scale)
        # centre-line strength: distance to the background, so paths keep to the middle
        dist = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
        near = cv2.dilate(mask, np.ones((3, 3), np.uint8))

        mpp = metres_per_px if np.ndim(metres_per_px) == 0 else None
        mpp_map = None if mpp is not None else np.asarray(metres_per_px, np.float32)

        def on_cable(u: float, v: float) -> bool:
            return bool(self._on_cable(near, np.array([[u, v]]))[0])

        def m_per_px(u: float, v: float) -> float:
            if mpp is not None:
                return float(mpp)
            return float(mpp_map[min(h - 1, max(0, int(v))), min(w - 1, max(0, int(u)))])

        s = self._snap(mask, start, cfg.snap_mm * scale)
        if s is None:
            return TraceOutput("TRACE_OFF_CABLE", [], -1, (start[0], start[1], start[0], start[1]),
                               reason=f"no cable pixel within {cfg.snap_mm * scale:.1f} px of the start {start}", mask=mask)

        limit_m = cfg.endpoint_length_m if mode == "endpoint" else cfg.max_length_m
        targeted = mode in ("knot", "cable")
        children = cfg.cable_children if mode == "cable" else cfg.children
        trail_run = cfg.trail_run_mm * scale if mode == "cable" else 0.0
        turns = np.radians(np.linspace(-cfg.max_turn_deg, cfg.max_turn_deg, cfg.n_turns))

        # first step: any direction with cable one step out
        beam: list[Path] = []
        for ang in np.radians(np.arange(0, 360, 15)):
            p = (s[0] + step * math.cos(ang), s[1] + step * math.sin(ang))
            if on_cable(*p) and on_cable(s[0] + 0.5 * step * math.cos(ang), s[1] + 0.5 * step * math.sin(ang)):
                beam.append(Path(np.array([s, p], float), float(ang), score=float(dist[int(p[1]), int(p[0])]) * cfg.center_weight,
                                 length_px=step, length_m=step * m_per_px(*p)))
        beam = self._merge(beam, cfg.merge_mm * scale * 2)
        finals: list[Path] = []
        steps = 0
        while beam and steps < cfg.max_steps:
            steps += 1
            nxt: list[Path] = []
            for path in beam:
                head = path.pts[-1]
                angs = path.heading + turns
                dirs = np.stack([np.cos(angs), np.sin(angs)], 1)
                cand = head + step * dirs
                mids = head + 0.5 * step * dirs
                ok = self._on_cable(near, cand) & self._on_cable(near, mids)
                on_trail = np.zeros(len(cand), bool)
                if ok.any():
                    back, on_trail = self._revisits(path, cand, dirs, step)
                    ok &= ~back & ~(on_trail & (path.trail_run_px + step > trail_run))
                if not ok.any():
                    if (len(path.pts) - 1) * step >= cfg.min_dead_end_mm * scale:
                        path.done = "dead-end"
                        finals.append(path)
                    continue
                centre = dist[np.round(cand[:, 1]).astype(int).clip(0, h - 1), np.round(cand[:, 0]).astype(int).clip(0, w - 1)]
                gain = -cfg.turn_weight * turns**2 + cfg.center_weight * np.minimum(centre, 2.0)
                # the best few children of each path go on to the beam selection
                for k in sorted(np.nonzero(ok)[0], key=lambda k: -gain[k])[:children]:
                    p = (float(cand[k, 0]), float(cand[k, 1]))
                    np_ = Path(np.vstack([path.pts, cand[k]]), float(angs[k]), score=path.score + float(gain[k]),
                               length_px=path.length_px + step, length_m=path.length_m + step * m_per_px(*p),
                               trail_run_px=path.trail_run_px + step if on_trail[k] else 0.0)
                    hit = next((i for i, b in enumerate(targets) if _in_box(p, b)), -1) if targeted else -1
                    if hit >= 0 and mode == "cable":
                        # the cable may pass by its other end before it gets there: a path that
                        # enters the end's box ends there, and a copy of it goes on
                        if not _in_box(tuple(head), targets[hit]):
                            finals.append(Path(np_.pts, np_.heading, np_.score, np_.length_px, np_.length_m, hit, "target"))
                        if np_.length_m < limit_m:
                            nxt.append(np_)
                    elif hit >= 0:
                        np_.done, np_.target = "target", hit
                        finals.append(np_)
                    elif np_.length_m >= limit_m:
                        np_.done = "length"
                        finals.append(np_)
                    else:
                        nxt.append(np_)
            nxt.sort(key=lambda p: -p.score)
            beam = self._merge(nxt, cfg.merge_mm * scale)[: cfg.beam]
        for p in beam:  # out of budget: still an end
            p.done = "steps"
        finals += beam
        finals = self._drop_side_branches(finals, 2.5 * step)
        if not finals:
            return TraceOutput("TRACE_UNCERTAIN", [], -1, (s[0], s[1], s[0], s[1]),
                               reason="the cable ends right at the start", steps=steps, mask=mask)
        # in knot mode a path reaching a target is worth more than one that ran out
        finals.sort(key=lambda p: (p.done != "target" if targeted else False, -p.score / max(1, len(p.pts))))
        if mode != "cable":  # cable mode keeps every route to the end: their lengths tell them apart
            finals = self._merge(finals, cfg.merge_mm * scale)
        end_box = _box_of([tuple(p.pts[-1]) for p in finals])
        limit_px = (cfg.endpoint_box_mm if mode == "endpoint" else cfg.knot_box_mm) * scale
        wide = max(end_box[2] - end_box[0], end_box[3] - end_box[1]) > limit_px
        best = finals[0]
        passed = boxes_passed(best.pts[:-1], possible_knots) if mode == "knot" else []
        status = "TRACE_UNCERTAIN" if wide or (targeted and best.done != "target") or passed else "TRACE_CERTAIN"
        reason = ""
        if targeted and best.done != "target":
            reason = "no path reached a target box"
        elif wide:
            reason = f"final paths end {end_box[2] - end_box[0]:.0f} x {end_box[3] - end_box[1]:.0f} px apart (limit {limit_px:.0f})"
        elif passed:
            reason = f"the best path passes through possible knot {passed[0]} before its target"
        return TraceOutput(status, finals, 0, end_box, target=best.target, reason=reason, steps=steps, mask=mask)

    @staticmethod
    def _snap(mask: np.ndarray, p: tuple[float, float], radius: float) -> tuple[float, float] | None:
        h, w = mask.shape
        r = int(math.ceil(radius))
        u0, v0 = int(round(p[0])), int(round(p[1]))
        ys, xs = np.nonzero(mask[max(0, v0 - r): v0 + r + 1, max(0, u0 - r): u0 + r + 1])
        if len(xs) == 0:
            return None
        xs = xs + max(0, u0 - r)
        ys = ys + max(0, v0 - r)
        d = (xs - p[0]) ** 2 + (ys - p[1]) ** 2
        i = int(np.argmin(d))
        if d[i] > radius**2:
            return None
        return float(xs[i]), float(ys[i])

    @staticmethod
    def _on_cable(near: np.ndarray, pts: np.ndarray) -> np.ndarray:
        h, w = near.shape
        iu, iv = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
        inside = (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        out = np.zeros(len(pts), bool)
        out[inside] = near[iv[inside], iu[inside]] > 0
        return out

    @staticmethod
    def _revisits(path: Path, cand: np.ndarray, dirs: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
        """A path may cross itself (knots do) but not turn back onto its last few points (the
        first array: refused), and each step onto an earlier point while moving (anti)parallel
        to the trail there runs along its own trail (the second: refused unless a shallow
        self-crossing may last that long, TracerConfig.trail_run_mm)."""
        pts = path.pts
        d2 = ((cand[:, None, :] - pts[None, :, :]) ** 2).sum(2)  # candidates x points
        near = d2 < (0.8 * step) ** 2
        back = near[:, -6:].any(1)
        along = np.zeros(len(cand), bool)
        if near[:, :-6].any():
            trail = np.gradient(pts, axis=0) if len(pts) > 1 else np.zeros_like(pts)
            trail /= np.linalg.norm(trail, axis=1, keepdims=True) + 1e-9
            parallel = np.abs(dirs @ trail.T) > math.cos(math.radians(35))
            along = (near & parallel)[:, :-6].any(1)
        return back, along

    @staticmethod
    def _drop_side_branches(finals: list[Path], radius: float) -> list[Path]:
        """A dead end next to another, longer final path is a hypothesis that slid off the
        side of the same strand, not a place the cable ends: drop it."""
        keep = []
        for p in finals:
            if p.done == "dead-end":
                end = p.pts[-1]
                if any(len(q.pts) > len(p.pts) and (((q.pts - end) ** 2).sum(1) < radius**2).any()
                       for q in finals if q is not p):
                    continue
            keep.append(p)
        return keep

    @staticmethod
    def _merge(paths: list[Path], radius: float) -> list[Path]:
        """Keep the best of paths whose heads coincide with about the same heading."""
        kept: list[Path] = []
        for p in paths:  # best first
            hp = p.pts[-1]
            dup = False
            for k in kept:
                # same heading, and the head on the other's last few points: one hypothesis,
                # perhaps a step behind
                if abs(math.remainder(p.heading - k.heading, 2 * math.pi)) < math.radians(30) and (
                        ((k.pts[-3:] - hp) ** 2).sum(1) < radius**2).any():
                    dup = True
                    break
            if not dup:
                kept.append(p)
        return kept
