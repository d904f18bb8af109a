"""The knot count of the cable as the policy sees it, a check on DONE.

The detector is trained on compact knots. A cage-pinch dilation that does not untie a knot
loosens it to 20-40 cm of loops, which the detector then scores like plain cable. Such a knot
still shows as crossings. So before DONE the policy traces
the cable from one endpoint to the other (the tracing service, cable mode, the other
endpoint's box as the target), reads which strand is on top at each crossing of the traced
path from the depth, and counts the knots of that diagram (services/topology.py, the
invariant the world's ground truth uses).

Over or under: beside a crossing the upper strand rests on the lower one, so along the
upper pass the cable is a few millimetres higher than along the lower pass. The heights are
sampled along each pass a little beyond the other strand's width, where it is not occluded.

The count is only as good as the trace: a path that jumps between strands where they meet
at a shallow angle skips a loop and is the diagram of a different curve. The cable's length
tells: of the tracer's final paths (cable mode), only one that reaches the other endpoint
after the cable's whole length (within `LENGTH_TOLERANCE`) is read, and the cable is traced
both ways round. Without such a path the check says nothing and DONE stands on the
detector's views alone.

What the check is worth, measured on calibration rollouts (bench/verify_views.py), is in
docs/policy.md.

Where two strands cross at a shallow angle, the upper one hides the lower one along both
passes for a while, both passes read its height, and the crossing can be read the wrong way
round with a clear difference in height: a false proof of an unknotted cable. `min_angle_deg`
(the policy's `shallow_crossing_deg`, 30 degrees by default; 0 here) reads such crossings as
ambiguous.
"""

from __future__ import annotations

import itertools

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from orchestrator import pixels
from services import topology
from services.vision.cable import cable_mask
from services.vision.scale import metres_per_pixel

# sizes in millimetres at the table (the pixels they were tuned in, at 2.55 mm per pixel, kept at their meaning)
STEP_MM = 3.8  # the traced path is resampled this finely
SIDE_MM = (6.4, 15.3)  # heights are sampled this far along a pass, either side of a crossing
MIN_DZ_M = 0.001  # passes closer in height than this: the crossing is ambiguous
TANGENT_MM = 19.0  # a pass's direction at a crossing: its chord over this much either side
MAX_AMBIGUOUS_TRIED = 6  # a diagram is read every way round only up to this many ambiguous crossings
BOX_PAD_MM = 15.3  # a knot's box: its arc's traced pixels padded by this
# A path from one endpoint's box centre into the other's is the cable's length less a
# centimetre or two; paths that skipped a loop are much shorter (docs/policy.md).
LENGTH_TOLERANCE = 0.04


@dataclass
class TracedTopology:
    knots: int
    agreed: bool  # every closure of the traced diagram gave the same count
    crossings: int
    ambiguous: int  # crossings whose passes differed in height by less than MIN_DZ_M
    knot_boxes: list[tuple[float, float, float, float]]  # each knot's pixel box, from the trace's start
    unknotted_every_way: bool = False  # no knot whichever way the ambiguous crossings go
    readings_disagree: bool = False  # read the other way round, the cable did not prove unknotted

    @property
    def proves_unknotted(self) -> bool:
        """The diagram is unknotted however its ambiguous crossings are read, and no other
        reading of the cable says otherwise."""
        return self.knots == 0 and self.unknotted_every_way and not self.readings_disagree

    @property
    def summary(self) -> str:
        return (f"traced topology: {self.knots} knot(s) over {self.crossings} crossing(s)"
                f"{', closures disagree' if not self.agreed else ''}"
                f"{f', {self.ambiguous} ambiguous' if self.ambiguous else ''}"
                f"{', the other way round unproven' if self.readings_disagree else ''}"
                f"{', a knot if they go the other way' if self.knots == 0 and not self.unknotted_every_way and not self.readings_disagree else ''}")


def resample(path_px, step: float) -> np.ndarray:
    """The polyline at even `step` spacing (its last point kept)."""
    p = np.asarray(path_px, float)
    L = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    s = np.append(np.arange(0.0, L[-1], step), L[-1])
    return np.stack([np.interp(s, L, p[:, 0]), np.interp(s, L, p[:, 1])], 1)


def _pass_height(frame, q: np.ndarray, L: np.ndarray, s: float, mask: np.ndarray, side: tuple[float, float]) -> float:
    """Median world height of the cable along the path at arc lengths s +- side (px), where
    the pixel is cable and has depth (a hole, depth 0, would read as the camera's own height);
    NaN with no such pixel."""
    ds = np.linspace(side[0], side[1], 5)
    at = np.concatenate([s + ds, s - ds])
    at = at[(at >= 0) & (at <= L[-1])]
    u = np.rint(np.interp(at, L, q[:, 0])).astype(int)
    v = np.rint(np.interp(at, L, q[:, 1])).astype(int)
    h, w = mask.shape
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v = u[ok], v[ok]
    depth = frame.depth_m()
    on = (mask[v, u] > 0) & (depth[v, u] > 0)
    if not on.any():
        return float("nan")
    u, v = u[on], v[on]
    d = depth[v, u].astype(np.float64)
    return float(np.median(pixels.to_world(frame, u.astype(float), v.astype(float), d)[:, 2]))


def path_length_m(path_px, mpp: np.ndarray) -> float:
    """Length along the cable of a pixel path, with `mpp` the tracer's metres-per-pixel map
    (services/tracing/tracer.metres_per_pixel), read at the middle of each step."""
    p = np.asarray(path_px, float)
    if len(p) < 2:
        return 0.0
    h, w = mpp.shape
    mid = np.rint((p[1:] + p[:-1]) / 2).astype(int)
    at = mpp[np.clip(mid[:, 1], 0, h - 1), np.clip(mid[:, 0], 0, w - 1)].astype(np.float64)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1) * at))


def whole_cable_path(frame, paths, target_box, cable_length_m: float) -> list | None:
    """Of a trace's final paths, the one that ends in `target_box` (the other endpoint's)
    with a length nearest the cable's, if within LENGTH_TOLERANCE of it; else None."""
    x0, y0, x1, y1 = target_box
    mpp = metres_per_pixel(frame.depth_m(), frame.intrinsics.fx)
    best, best_err = None, LENGTH_TOLERANCE * cable_length_m
    for p in paths:
        if len(p) < 2 or not (x0 - 1 <= p[-1][0] <= x1 + 1 and y0 - 1 <= p[-1][1] <= y1 + 1):
            continue
        err = abs(path_length_m(p, mpp) - cable_length_m)
        if err <= best_err:
            best, best_err = p, err
    return best


def crossing_angle_deg(q: np.ndarray, si: float, sj: float, half: int) -> float:
    """The angle (0-90 degrees) at which the passes of path `q` at indices si and sj meet,
    each pass's direction its chord over `half` points either side."""
    def direction(s):
        k = int(round(s))
        t = q[min(len(q) - 1, k + half)] - q[max(0, k - half)]
        return t / (np.linalg.norm(t) + 1e-12)

    return float(np.degrees(np.arccos(min(1.0, abs(float(direction(si) @ direction(sj)))))))


def read(frame, path_px, min_angle_deg: float = 0.0) -> TracedTopology:
    """The knot count of the traced path `path_px` (pixels, start to end) in `frame`. Passes
    that meet at less than `min_angle_deg` make an ambiguous crossing whatever the depth says:
    where two strands run nearly side by side, the upper one hides the lower one along both
    passes, and both read its height."""
    scale = pixels.px_per_mm(frame)
    q = resample(path_px, STEP_MM * scale)
    L = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    flat = np.column_stack([q, np.zeros(len(q))])
    cr = topology.crossings(flat)
    mask = cable_mask(frame.image())
    side = (SIDE_MM[0] * scale, SIDE_MM[1] * scale)
    passes, unsure = [], []  # (upper, lower) segments of each crossing; which are ambiguous
    for si, sj in zip(cr.s_i, cr.s_j):
        hi, hj = (_pass_height(frame, q, L, float(np.interp(s, np.arange(len(L)), L)), mask, side) for s in (si, sj))
        passes.append((int(si), int(sj)) if hi > hj else (int(sj), int(si)))
        shallow = min_angle_deg > 0 and crossing_angle_deg(q, si, sj, round(TANGENT_MM / STEP_MM)) < min_angle_deg
        if not (abs(hi - hj) >= MIN_DZ_M) or shallow:  # NaN too
            unsure.append(len(passes) - 1)

    def diagram(flipped=()) -> np.ndarray:
        """The traced path with each crossing's upper pass raised (the other one where
        `flipped`), image (u right, v down) to a right-handed frame: only the diagram matters."""
        z = np.zeros(len(q))
        for c, (up, down) in enumerate(passes):
            k = down if c in flipped else up
            z[k] = z[min(k + 1, len(z) - 1)] = 1.0
        return np.column_stack([q[:, 0], -q[:, 1], z])

    P = diagram()
    kc = topology.count_knots(P)
    # unknotted however the ambiguous crossings go: every other reading of them counted too
    every_way = kc.count == 0 and len(unsure) <= MAX_AMBIGUOUS_TRIED
    for n in range(1, len(unsure) + 1 if every_way else 0):
        if any(topology.count_knots(diagram(set(f))).count for f in itertools.combinations(unsure, n)):
            every_way = False
            break
    boxes = []
    if kc.count:
        pad = BOX_PAD_MM * scale
        for i0, i1, _ in topology.knot_arcs(P):
            a = q[i0: i1 + 1]
            boxes.append((float(a[:, 0].min() - pad), float(a[:, 1].min() - pad),
                          float(a[:, 0].max() + pad), float(a[:, 1].max() + pad)))
    return TracedTopology(kc.count, kc.agreed, len(cr), len(unsure), boxes, every_way)


def between_endpoints(frame, ends, trace: Callable, cable_length_m: float,
                      min_angle_deg: float = 0.0) -> TracedTopology | None:
    """The knots of the cable traced between endpoint boxes `ends[0]` and `ends[1]`, both
    ways round: each way's path of the cable's whole length is read, and the cable counts as
    knotted only if every reading says so (a path that jumped between strands is another
    curve's diagram, and reads an untangled cable as knotted more easily than the reverse),
    and proven unknotted only if every reading proves it. None without any such path.
    `trace(start_uv, target_box)` returns the tracer's final paths (cable mode); `min_angle_deg`
    as for `read`."""
    reads = []
    for a, b in ((ends[0], ends[1]), (ends[1], ends[0])):
        start = ((a[0] + a[2]) / 2, (a[1] + a[3]) / 2)
        path = whole_cable_path(frame, trace(start, b), b, cable_length_m)
        if path is not None:
            reads.append(read(frame, path, min_angle_deg))
    if not reads:
        return None
    best = min(reads, key=lambda t: (t.knots, not t.proves_unknotted))
    # unknotted is proven only if every reading proves it: two that disagree prove nothing
    return replace(best, readings_disagree=best.knots == 0 and not all(t.proves_unknotted for t in reads))


def of_detection(frame, det, trace: Callable, cable_length_m: float,
                 min_angle_deg: float = 0.0) -> TracedTopology | None:
    """`between_endpoints` of the two most likely endpoint boxes of the detection result
    `det` (what the policy checks before DONE); None without two, or without a path of the
    cable's whole length between them."""
    ends = sorted((b for b in det.boxes if b.cls == "endpoint"), key=lambda b: -b.score)[:2]
    if len(ends) < 2:
        return None
    return between_endpoints(frame, [e.box for e in ends], trace, cable_length_m, min_angle_deg)
