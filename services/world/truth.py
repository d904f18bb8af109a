"""Ground truth from the world state: knots, endpoints, workspace, oracle cage/pinch points,
and their projections into the camera image. Evaluation and labels only: the policy and
perception never see any of this.

Entry points
------------
- `analyse(points)` -> `Truth`: everything, with the oracle's working (which crossing, arc
  parameters, clearances, the endpoint each knot is untied from, the traced tail length).
- `ground_truth(points, project=None, image_size=None, seq=0, sim_time_s=0.0)` ->
  `schemas.messages.GroundTruth` (the message the motion service publishes).
- `centerline_labels(points, project, image_size=None)` -> dict with the ordered centre-line
  pixels and the over/under of every crossing in the image (GroundTruth has no field for it).
- `oracle_points(points, arc, endpoint)` -> `Oracle` for one knot seen from one endpoint.

Arc parameters: vertex k of the (N, 3) centre line has parameter s = k; s = k + f lies the
fraction f along segment k. Lengths along the cable are metres of the polyline.

The oracle's geometric rule ("tail rule")
-----------------------------------------
Only a knot adjacent to an endpoint is untied (the paper's policy does so to keep knots from
running into each other): knot 0 of `topology.knot_arcs` is adjacent to endpoint 0, the last
knot to endpoint 1 (a single knot to both). Seen from its endpoint e:

1. The knot's crossings are the crossings of the cable's top-down projection whose two
   strands both lie in the knot's arc [i0, i1]. Each crossing is visited twice along the
   cable. The ENTRY crossing is the one with the visit nearest the free end along the cable
   (smallest s from endpoint 0, largest from endpoint 1): where the tail, coming from the
   free end, first meets the knot. For an overhand laid flat from endpoint 0 this visit is
   the tail's undercrossing beneath the loop, "the undercrossing that forms the knot"; when
   the tail's first visit is an over-crossing the rule is the same (the geometry of the
   untie does not depend on it: the tail must come back out past that crossing).
2. CAGE: on the tail (the strand between the entry visit and the free end), `CAGE_OFFSET`
   (3 cm) of cable past the entry visit toward the free end: the first graspable point
   beyond the crossing. "Graspable": its horizontal distance to every other part of the cable
   (parts more than `OWN_STRAND` = 4 cm away along the cable) is at least `CLEARANCE`
   (1.5 cm, room for a jaw), so the point is walked further toward the free end until it is,
   never closer than `END_KEEP` to the plug. The cage lets the tail slide, so pulling it
   away from the knot drags the tail back out through the loop; the free end slides through.
3. PINCH: on the knot's loop, the OTHER strand of the entry crossing (the strand the tail
   passes under/over there), at the point nearest the crossing along that strand (within
   `PINCH_SEARCH` of cable, staying inside the knot's arc) that has the same clearance.
   Held tight, it keeps the loop in place and open while the tail is withdrawn.
   This is what untied an overhand in the prototype (SIM-NOTES: cage the strand on the
   endpoint's side ~3 cm past the knot's last crossing, pinch the other strand; with the
   roles swapped it did not).
4. The traced length from the endpoint to the knot is the cable length from the endpoint to
   the entry visit; a dilation must pull the grippers at least that far apart (plus margin)
   for the free end to come out.

Rule "inside" (cage just inside the knot beyond the entry crossing, the paper's wording read
literally) is the default (DEFAULT_RULE): its points untie knots when executed, where the tail
rule's slide the knot away from the free end (docs/world.md gives the figures of
bench/oracle_untangle.py). With no clear point within CAGE_SEARCH_IN (a compact knot) it walks
on into the knot up to CAGE_SEARCH_IN_FAR, then falls back to the tail rule's span
(INSIDE_FALLBACK); the first clear point wins.

When no clear point exists within the search, the point of largest clearance is used and
`Oracle.cage_clearance` / `pinch_clearance` say how much room there is.

Of the two endpoints of a single knot, `analyse` picks (`Truth.knots[k].endpoint`) the one
whose oracle is executable: endpoint on the table, one arm reaching the cage point and the
other the pinch point, room for both grippers, then the shorter tail (a shorter pull); both
options are kept in `KnotInfo.options`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from services import topology
from .model import CABLE_RADIUS, TABLE_HALF_X, TABLE_HALF_Y, TABLE_TOP_Z
from .reach import reachable, reachable_any

__all__ = ["Oracle", "KnotInfo", "Truth", "analyse", "oracle_points", "ground_truth",
           "centerline_labels", "knot_crossings", "outside_workspace", "on_table",
           "CAGE_OFFSET", "CLEARANCE"]

CAGE_OFFSET = 0.03      # m of cable from the entry crossing to the cage point
CLEARANCE = 0.015       # m, horizontal room around a grasp point to every other strand
OWN_STRAND = 0.04       # m along the cable within which cable counts as the same strand
END_KEEP = 0.03         # m, a cage point stays at least this far from the free end
KNOT_EXTEND = 0.15      # m of cable beyond a knot's arc whose crossings with it still count
CAGE_TUBE_HALF = 0.012  # m: the cage's jaws reach this far along the cable either side
# the rule whose points untie knots when executed (bench/oracle_untangle.py, docs/world.md);
# the labels the cage-pinch network learns follow it
DEFAULT_RULE = "inside"
CAGE_OFFSET_IN = 0.015  # m, rule 'inside': least cable from the entry crossing into the knot
CAGE_SEARCH = 0.15      # m of tail searched for a clear cage point
CAGE_SEARCH_IN = 0.06   # m of knot searched for a clear cage point, rule 'inside'
CAGE_SEARCH_IN_FAR = 0.15  # ... and, when none is clear, how far on into the knot
INSIDE_FALLBACK = ("far", "tail")
PINCH_SEARCH = 0.08     # m of loop searched either way for a clear pinch point
BOX_PAD_PX = 6.0        # knot boxes: padding in pixels (plus BOX_PAD_FRAC of the size)
BOX_PAD_FRAC = 0.1
# what a knot's box is drawn round: its whole arc (the knot's minimal closed sub-curve), or
# its own crossings, which a loose knot's arc box leaves mostly empty loop round (docs/perception.md)
KNOT_BOXES = ("arc", "crossings")
OFF_TABLE_Z = -0.01     # below this the cable has slid off the table top


# ----------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------
@dataclass
class Oracle:
    """Oracle cage and pinch points for one knot untied from one endpoint."""

    endpoint: int                 # 0 or 1: the free end the knot is untied from
    cage: np.ndarray              # (3,) world frame, on the centre line
    pinch: np.ndarray             # (3,)
    cage_s: float                 # arc parameters of the two points
    pinch_s: float
    entry_s: float                # the entry crossing's visit on the tail's strand
    partner_s: float              # ... and on the other (loop) strand
    entry_under: bool             # the tail passes under at the entry crossing
    tail_length_m: float          # cable length from the endpoint to the entry visit
    cage_clearance: float         # m, horizontal room around each point
    pinch_clearance: float
    reachable: bool               # one arm reaches the cage point and the other the pinch
    endpoint_on_table: bool

    @property
    def executable(self) -> bool:
        return (self.reachable and self.endpoint_on_table
                and self.cage_clearance >= CLEARANCE * 0.999
                and self.pinch_clearance >= CLEARANCE * 0.999)


@dataclass
class KnotInfo:
    kind: str                     # "overhand" | "figure8" | "other"
    arc: tuple[int, int]          # vertex range (knot_arcs)
    crossings: list               # (s_over, s_under) of the knot's own crossings
    adjacent: list[int]           # endpoints the knot is adjacent to: [0], [1], [0, 1] or []
    endpoint: Optional[int]       # the one the oracle unties it from (None: not adjacent)
    oracle: Optional[Oracle]      # options[endpoint]
    options: dict = field(default_factory=dict)   # endpoint -> Oracle

    @property
    def tail_length_m(self) -> Optional[float]:
        return None if self.oracle is None else self.oracle.tail_length_m


@dataclass
class Truth:
    knots: int
    knots_agreed: bool
    types: list[str]
    knot_list: list[KnotInfo]
    endpoints: np.ndarray         # (2, 3)
    outside_workspace: float      # share of the cable's length
    outside_mask: np.ndarray      # (N,) per vertex
    untangled: bool


# ----------------------------------------------------------------------------------------
# geometry helpers
# ----------------------------------------------------------------------------------------
def _arclen(P: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


def _at(P: np.ndarray, s: float) -> np.ndarray:
    """The point at arc parameter s."""
    s = float(np.clip(s, 0.0, len(P) - 1))
    k = min(int(math.floor(s)), len(P) - 2)
    f = s - k
    return P[k] + f * (P[k + 1] - P[k])


def _s_to_len(L: np.ndarray, s: float) -> float:
    return float(np.interp(s, np.arange(len(L)), L))


def _len_to_s(L: np.ndarray, ell: float) -> float:
    return float(np.interp(ell, L, np.arange(len(L))))


def _clearance(P: np.ndarray, L: np.ndarray, s: float, own: float = OWN_STRAND) -> float:
    """Horizontal distance from the point at s to the cable's segments lying more than
    `own` metres away along the cable (the other strands)."""
    p = _at(P, s)[:2]
    a, b = P[:-1, :2], P[1:, :2]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
    ls = _s_to_len(L, s)
    seg_lo, seg_hi = L[:-1], L[1:]          # arc length range of each segment
    gap = np.maximum(np.maximum(seg_lo - ls, ls - seg_hi), 0.0)
    far = gap > own
    return float(d[far].min()) if far.any() else math.inf


def _tube_clearance(P: np.ndarray, L: np.ndarray, s: float, half: float = CAGE_TUBE_HALF,
                    own: float = OWN_STRAND) -> float:
    """Clearance of a cage centred at s: the smallest `_clearance` of the points within
    `half` metres along the cable either side (the cage's jaws are 4 cm long and must not
    close on a neighbouring strand anywhere along them)."""
    ls = _s_to_len(L, s)
    ells = np.clip(ls + np.linspace(-half, half, 7), 0.0, L[-1])
    return min(_clearance(P, L, _len_to_s(L, e), own) for e in ells)


def _search(P, L, ell0, ell_stop, step=0.0025, need=CLEARANCE, tube=False):
    """Walk from cable length ell0 toward ell_stop; the first point with clearance >= need,
    else the point of largest clearance. Returns (s, clearance)."""
    n = max(1, int(math.ceil(abs(ell_stop - ell0) / step)))
    best = (None, -1.0)
    for k in range(n + 1):
        ell = ell0 + (ell_stop - ell0) * k / n
        s = _len_to_s(L, ell)
        c = _tube_clearance(P, L, s) if tube else _clearance(P, L, s)
        if c >= need:
            return s, c
        if c > best[1]:
            best = (s, c)
    return best


def on_table(points: np.ndarray) -> np.ndarray:
    """Vertices above the table surface: within its edges and no more than OFF_TABLE_Z below its top."""
    p = np.atleast_2d(points)
    return ((np.abs(p[:, 0]) <= TABLE_HALF_X) & (np.abs(p[:, 1]) <= TABLE_HALF_Y)
            & (p[:, 2] >= TABLE_TOP_Z + OFF_TABLE_Z))


def off_table(points: np.ndarray) -> np.ndarray:
    """Vertices not above the table surface (beyond its edges, or hanging below its top)."""
    return ~on_table(points)


def out_of_reach(points: np.ndarray) -> np.ndarray:
    """Vertices that neither arm's gripper can reach: those below the table top, and those on
    or above it that no arm reaches at their own height (at least the table top's)."""
    p = np.atleast_2d(np.asarray(points, float)).copy()
    below = p[:, 2] < TABLE_TOP_Z + OFF_TABLE_Z
    p[:, 2] = np.maximum(p[:, 2], TABLE_TOP_Z)
    return below | ~np.asarray(reachable_any(p), bool)


def outside_workspace(points: np.ndarray) -> tuple[float, np.ndarray]:
    """(share of the cable's length, per-vertex mask) lying off the table top or out of
    both arms' reach: where the paper's exposure applies. The share weights each vertex by
    half its two segments' lengths."""
    P = np.asarray(points, float)
    out = off_table(P) | out_of_reach(P)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    w = np.zeros(len(P))
    w[:-1] += seg / 2
    w[1:] += seg / 2
    share = float((w * out).sum() / max(w.sum(), 1e-12))
    return share, out


# ----------------------------------------------------------------------------------------
# oracle
# ----------------------------------------------------------------------------------------
def knot_crossings(points: np.ndarray, arc: tuple[int, int], cr: topology.Crossings | None = None,
                   slack: float = 1.5, reach: float = KNOT_EXTEND) -> topology.Crossings:
    """The knot's own crossings: those whose two strands both lie within the knot's arc
    (± `slack` vertices), plus those with one strand in that span and the other at most
    `reach` metres of cable beyond it. `knot_arcs` gives a minimal sub-curve that still
    holds the knot once closed, and such a window can stop short of the knot's last
    crossing (the closure stands in for it): seen from the free end that crossing is still
    where the tail meets the knot."""
    c = topology.crossings(points) if cr is None else cr
    i0, i1 = arc
    lo, hi = i0 - slack, i1 + slack
    P = np.asarray(points, float)
    ext = reach / max(float(np.mean(np.linalg.norm(np.diff(P, axis=0), axis=1))), 1e-9)
    inn_i = (c.s_i >= lo) & (c.s_i <= hi)
    inn_j = (c.s_j >= lo) & (c.s_j <= hi)
    near_i = (c.s_i >= lo - ext) & (c.s_i <= hi + ext)
    near_j = (c.s_j >= lo - ext) & (c.s_j <= hi + ext)
    return c.subset((inn_i & near_j) | (inn_j & near_i))


def oracle_points(points: np.ndarray, arc: tuple[int, int], endpoint: int,
                  cr: topology.Crossings | None = None, rule: str = DEFAULT_RULE) -> Optional[Oracle]:
    """Oracle cage and pinch points of the knot on `arc`, untied from `endpoint` (0 or 1), by
    the tail rule of the module docstring. None when the arc has no crossing.

    rule="inside" (experimental, the paper's wording read literally): the cage goes on the
    first clear point INTO the knot beyond the entry crossing (at least `CAGE_OFFSET_IN` past
    it) instead of onto the tail; the pinch is the same."""
    P = np.asarray(points, float)
    L = _arclen(P)
    kc = knot_crossings(P, arc, cr)
    if len(kc) == 0:
        return None
    visits = np.concatenate([kc.s_i, kc.s_j])
    partners = np.concatenate([kc.s_j, kc.s_i])
    under = np.concatenate([~kc.over_i, kc.over_i])
    k = int(np.argmin(visits)) if endpoint == 0 else int(np.argmax(visits))
    entry, partner, entry_under = float(visits[k]), float(partners[k]), bool(under[k])
    ell_e = _s_to_len(L, entry)
    total = float(L[-1])
    # cage: CAGE_OFFSET past the entry visit toward the free end, walked on until clear
    sgn = -1.0 if endpoint == 0 else 1.0
    end_ell = END_KEEP if endpoint == 0 else total - END_KEEP
    start = ell_e + sgn * CAGE_OFFSET
    if sgn * (start - end_ell) > 0:          # tail shorter than the offset
        start = end_ell
    stop = ell_e + sgn * (CAGE_OFFSET + CAGE_SEARCH)
    stop = max(stop, end_ell) if endpoint == 0 else min(stop, end_ell)
    if rule not in ("tail", "inside"):
        raise ValueError(f"rule must be 'tail' or 'inside', not {rule!r}")
    tail_span = (start, stop)
    if rule == "inside":
        start, stop = ell_e - sgn * CAGE_OFFSET_IN, ell_e - sgn * (CAGE_OFFSET_IN + CAGE_SEARCH_IN)
    cage_s, cage_c = _search(P, L, start, stop, tube=True)
    if rule == "inside" and cage_c < CLEARANCE:
        # no room for the jaws just inside the knot (a compact or crowded knot): walk on
        # into the knot (staying inside its arc), then fall back to the tail; the first
        # clear point wins, else the roomiest of all
        lo_a, hi_a = _s_to_len(L, arc[0]), _s_to_len(L, arc[1])
        far = float(np.clip(ell_e - sgn * (CAGE_OFFSET_IN + CAGE_SEARCH_IN_FAR), lo_a, hi_a))
        spans = {"far": (stop, far), "tail": tail_span}
        best = (cage_s, cage_c)
        for name in INSIDE_FALLBACK:
            a_, b_ = spans[name]
            if sgn * (b_ - a_) > 0 if name == "tail" else -sgn * (b_ - a_) > 0:
                s_, c_ = _search(P, L, a_, b_, tube=True)
                if c_ >= CLEARANCE:
                    best = (s_, c_)
                    break
                if c_ > best[1]:
                    best = (s_, c_)
        cage_s, cage_c = best
    # pinch: on the other strand at the entry crossing, the nearest clear point along it
    # (both ways, within PINCH_SEARCH, inside the knot's arc)
    ell_p = _s_to_len(L, partner)
    lo, hi = _s_to_len(L, arc[0]), _s_to_len(L, arc[1])
    cands = []
    for d in (+1.0, -1.0):
        stop_p = float(np.clip(ell_p + d * PINCH_SEARCH, lo, hi))
        s, c = _search(P, L, ell_p, stop_p)
        cands.append((c >= CLEARANCE, -abs(_s_to_len(L, s) - ell_p), c, s))
    ok, _, pinch_c, pinch_s = max(cands)
    cage, pinch = _at(P, cage_s), _at(P, pinch_s)
    tail = ell_e if endpoint == 0 else total - ell_e
    reach = any(bool(reachable(a, cage)) and bool(reachable(1 - a, pinch)) for a in (0, 1))
    end_ok = bool(on_table(P[0 if endpoint == 0 else -1])[0])
    return Oracle(int(endpoint), cage, pinch, float(cage_s), float(pinch_s), entry, partner,
                  entry_under, float(tail), float(cage_c), float(pinch_c), reach, end_ok)


def _choose(options: dict) -> Optional[int]:
    if not options:
        return None
    def key(e):
        o = options[e]
        return (o.executable, o.reachable and o.endpoint_on_table, -o.tail_length_m)
    return max(options, key=key)


def analyse(points: np.ndarray, n_closures: int = 9, rule: str = DEFAULT_RULE) -> Truth:
    """Ground truth of the centre line (N, 3): knots, their arcs and oracle points,
    endpoints, the share outside the workspace, untangled."""
    P = np.asarray(points, float)
    kc = topology.count_knots(P, n_closures)
    arcs = topology.knot_arcs(P, n_closures) if kc.count else []
    cr = topology.crossings(P)
    infos = []
    for k, (i0, i1, kind) in enumerate(arcs):
        adj = ([0] if k == 0 else []) + ([1] if k == len(arcs) - 1 else [])
        opts = {}
        for e in adj:
            o = oracle_points(P, (i0, i1), e, cr, rule=rule)
            if o is not None:
                opts[e] = o
        e = _choose(opts)
        own = knot_crossings(P, (i0, i1), cr)
        infos.append(KnotInfo(kind, (int(i0), int(i1)),
                              [(float(a), float(b)) for a, b in zip(own.s_over, own.s_under)],
                              adj, e, opts.get(e) if e is not None else None, opts))
    share, mask = outside_workspace(P)
    return Truth(kc.count, bool(kc.agreed), list(kc.types), infos, P[[0, -1]].copy(),
                 share, mask, bool(kc.count == 0 and kc.agreed))


# ----------------------------------------------------------------------------------------
# projections and the message
# ----------------------------------------------------------------------------------------
def _inside(px: np.ndarray, image_size) -> np.ndarray:
    W, H = image_size
    px = np.atleast_2d(px)
    return (px[:, 0] >= -0.5) & (px[:, 0] <= W - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= H - 0.5)


def padded_box(uv) -> tuple[float, float, float, float]:
    """Pixel box (x0, y0, x1, y1) round the pixels `uv` (K, 2), padded by BOX_PAD_PX plus
    BOX_PAD_FRAC of its larger side."""
    uv = np.atleast_2d(np.asarray(uv, float))
    lo, hi = uv.min(0), uv.max(0)
    pad = BOX_PAD_PX + BOX_PAD_FRAC * float((hi - lo).max())
    return (float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad))


def crossing_box_px(centerline_px: np.ndarray, crossings) -> tuple[float, float, float, float] | None:
    """Pixel box round a knot's own crossings (`padded_box`): their points on the over strand,
    at the vertex parameters s_over of `crossings` ((s_over, s_under) pairs, KnotInfo.crossings),
    interpolated along the centre line's pixels (K, 2); None for a knot without one."""
    if not len(crossings):
        return None
    uv = np.asarray(centerline_px, float)
    s = np.array([c[0] for c in crossings], float)
    i = np.clip(np.floor(s).astype(int), 0, len(uv) - 2)
    f = (s - i)[:, None]
    return padded_box(uv[i] * (1 - f) + uv[i + 1] * f)


def knot_box_of(centerline_px: np.ndarray, knot: KnotInfo, kind: str = "arc") -> tuple[float, float, float, float]:
    """The knot's pixel box of `kind` (KNOT_BOXES), from the centre line's pixels; a knot
    without a crossing of its own keeps its arc's box."""
    if kind not in KNOT_BOXES:
        raise ValueError(f"knot boxes are {' or '.join(KNOT_BOXES)}, not {kind!r}")
    arc_box = padded_box(np.asarray(centerline_px)[knot.arc[0]: knot.arc[1] + 1])
    return (crossing_box_px(centerline_px, knot.crossings) or arc_box) if kind == "crossings" else arc_box


def ground_truth(points: np.ndarray, *, project: Callable | None = None, image_size=None,
                 seq: int = 0, sim_time_s: float = 0.0, truth: Truth | None = None, knot_boxes: str = "arc"):
    """The GroundTruth message of the centre line. With `project` (world (K, 3) -> pixels
    (K, 2)) and `image_size` (W, H), also the pixel fields: endpoint pixels and visibility
    (inside the image and on the table), knot boxes (of the kind `knot_boxes`, KNOT_BOXES),
    cage and pinch pixels. A knot not adjacent to an endpoint gets its arc's middle point for
    cage and pinch (no oracle)."""
    from schemas.messages import GroundTruth, KnotTruth

    tr = analyse(points) if truth is None else truth
    P = np.asarray(points, float)
    uv = np.asarray(project(P), float) if project is not None else None
    knots = []
    for ki in tr.knot_list:
        if ki.oracle is not None:
            cage, pinch = ki.oracle.cage, ki.oracle.pinch
        else:
            cage = pinch = P[(ki.arc[0] + ki.arc[1]) // 2]
        kw = {}
        if project is not None:
            c_px, p_px = np.asarray(project(np.stack([cage, pinch])), float)
            kw = {"box_px": knot_box_of(uv, ki, knot_boxes), "cage_px": (float(c_px[0]), float(c_px[1])),
                  "pinch_px": (float(p_px[0]), float(p_px[1]))}
        kind = ki.kind if ki.kind in ("overhand", "figure8") else "other"
        knots.append(KnotTruth(kind=kind, arc=ki.arc, cage=tuple(map(float, cage)),
                               pinch=tuple(map(float, pinch)), **kw))
    kw = {}
    if project is not None:
        e_px = np.asarray(project(tr.endpoints), float)
        vis = on_table(tr.endpoints)
        if image_size is not None:
            vis = vis & _inside(e_px, image_size)
        kw = {"endpoints_px": [(float(u), float(v)) for u, v in e_px],
              "endpoints_visible": [bool(v) for v in vis]}
    return GroundTruth(seq=int(seq), sim_time_s=float(sim_time_s), knots=tr.knots,
                       knots_agreed=tr.knots_agreed, knot_list=knots,
                       endpoints=[tuple(map(float, e)) for e in tr.endpoints],
                       outside_workspace=tr.outside_workspace, untangled=tr.untangled, **kw)


def centerline_labels(points: np.ndarray, project: Callable, image_size=None) -> dict:
    """Ordered centre-line pixels and the over/under of each crossing as the camera sees it.

    Crossings are found in the image (the projected polyline, so parallax is accounted for);
    which strand is over is decided by height z above the table (the camera looks down).
    Returns {'pixels': (N, 2), 'visible': (N,) bool (inside the image and on the table),
    'crossings': [(over_vertex, under_vertex, (u, v)), ...] sorted along the cable by the
    under strand, 'crossings_s': [(s_over, s_under), ...] the exact arc parameters}.
    """
    P = np.asarray(points, float)
    uv = np.asarray(project(P), float)
    vis = on_table(P)
    if image_size is not None:
        vis = vis & _inside(uv, image_size)
    img = np.column_stack([uv, P[:, 2]])
    c = topology.crossings(img)
    out, exact = [], []
    order = np.argsort(c.s_under)
    for k in order:
        so, su = float(c.s_over[k]), float(c.s_under[k])
        px = _at(uv, so)
        out.append((int(round(so)), int(round(su)), (float(px[0]), float(px[1]))))
        exact.append((so, su))
    return {"pixels": uv, "visible": vis, "crossings": out, "crossings_s": exact}


def strand_gap(points: np.ndarray) -> float:
    """Smallest surface-to-surface distance between segments that share no vertex (metres);
    negative means the strands interpenetrate by that much."""
    from . import geometry

    return geometry.min_nonadjacent_distance(np.asarray(points, float), min_gap=2) - 2 * CABLE_RADIUS


def count_knots(points: np.ndarray):
    """The knots of the centre line (closed several ways, `agreed` when they agree)."""
    return topology.count_knots(np.asarray(points, float))
