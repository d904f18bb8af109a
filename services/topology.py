"""Knot counting from a cable centre line: the world's ground truth (evaluation) and the policy's
perceived topology (orchestrator/traced_topology.py) both call it. Pure numpy.

Pipeline (see ../shared/SIM-NOTES.md, "Counting knots from the state"):

1. `crossings`: project the (N, 3) centre line on the table plane and find every crossing
   of non-adjacent segments (vectorised, bounding-box pruned), with the over strand (by z
   interpolated at the crossing), both arc parameters and the sign.
2. Closure: the cable is open, and an open curve has no knot type until it is closed. Both
   ends are extended along one common 3D direction `v` to far outside the workspace (the
   "closure at infinity" in direction v) and joined out there. The joining segment lies
   beyond everything, so only the two rays can add crossings. `v` rises (or falls) at
   `elevation_deg` so that a ray climbs above (or dives below) the cable within a few cm of
   its end. One closure is ambiguous while a free end lies inside a knot, so several
   directions are used (default 9 azimuths, alternately rising and falling) and their
   answers must agree; the majority is reported otherwise.
3. The diagram (Gauss code) is simplified with Reidemeister I and II moves (exact, O(n)),
   then the Alexander polynomial is the determinant of the (n-1)x(n-1) minor of the
   Alexander (Fox) matrix, computed EXACTLY over Z[t, 1/t]: every pivot that is a unit
   +-t^k is eliminated first (sparse, Markowitz order; this empties the matrix of a
   140-crossing unknotted tangle in ~2 ms and leaves a few rows per knot), and the small
   core left is evaluated at t = 2^b (b from a Hadamard bound on the coefficients), its
   integer determinant computed fraction-free (Bareiss, Python ints) and read back as
   balanced base-2^b digits. No floating point touches the polynomial.
4. `count_knots` divides out t^2 - t + 1 (overhand/trefoil) and t^2 - 3t + 1 (figure-8);
   any remaining non-trivial factor is reported once as "other".
5. `knot_arcs` locates each knot by binary searches over windows closed on their own.

Speed (141 points, one core): `count_knots` 0.5-1 ms for 0-3 knots, ~7 ms for a
100-crossing tangle; `knot_arcs` ~5 ms per knot (bench/topology.py).

Limitations. Of the invariant: the Alexander polynomial cannot tell a granny from a square
knot (both (t^2-t+1)^2, both counted as two overhands, which is what they are), it is 1 for
some non-trivial knots (e.g. the Kinoshita-Terasaka knot: counted as 0), and a remaining
factor ("other") is counted as one knot even if it is a product of several. Of closing an
open curve: the answer is only defined up to where the ends go; a closure ray that runs
back through a knot (an end inside a knot, or a cable standing steeply up so that a ray
follows it) can change that closure's answer, which is why several closures vote and
`agreed` reports whether they all concur. Two centre lines crossing at the same height
(interpenetrating strands) have no defined over/under; a float comparison then decides it,
so such an input can be miscounted (a simulated cable keeps its strands >= 2 radii apart).
`knot_arcs` finds a minimal sub-curve per knot; for an "other" knot in series with an
overhand, a partial "other" that looks like an overhand may be reported instead.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Crossings", "KnotCount", "crossings", "closure_directions", "count_knots",
    "knot_arcs", "alexander_polynomial", "pd_code", "classify",
    "knotted_cable", "monotone_tangle",
]

TREFOIL = (1, -1, 1)        # t^2 - t + 1, the overhand knot (either handedness)
FIGURE8 = (1, -3, 1)        # t^2 - 3t + 1
UNKNOT = (1,)

# A tiny, fixed tilt of the projection direction (a shear x += a z, y += b z). Synthetic or
# symmetric inputs (straight tails along x, planar curves, vertices exactly on another
# segment's line) are then generic; 1e-7 rad moves a point 5 cm above the table by 5 nm.
_SHEAR = np.array([1.0e-7 * math.sqrt(2.0), 1.0e-7 * math.sqrt(3.0)])
# Azimuth offset of the closure directions (irrational, so that no ray runs along an axis).
_AZ0 = 0.1234567 * math.pi


# ----------------------------------------------------------------------------------------
# 1. crossings
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Crossings:
    """Crossings of a polyline's xy projection; one entry per crossing, i < j.

    `s_i`, `s_j` are arc parameters (segment index + fraction along it, so vertex k has
    parameter k); `over_i` says strand i is the upper one; `sign` is the crossing sign
    (+1 right-handed: the over strand crosses the under strand from right to left).
    """

    i: np.ndarray
    j: np.ndarray
    s_i: np.ndarray
    s_j: np.ndarray
    over_i: np.ndarray
    sign: np.ndarray

    def __len__(self) -> int:
        return len(self.i)

    @property
    def s_over(self) -> np.ndarray:
        return np.where(self.over_i, self.s_i, self.s_j)

    @property
    def s_under(self) -> np.ndarray:
        return np.where(self.over_i, self.s_j, self.s_i)

    def subset(self, mask: np.ndarray) -> "Crossings":
        return Crossings(self.i[mask], self.j[mask], self.s_i[mask], self.s_j[mask],
                         self.over_i[mask], self.sign[mask])


def _project(points: np.ndarray, perturb: bool = True) -> np.ndarray:
    """(x', y', z): the xy projection along the slightly tilted direction, z kept."""
    q = np.array(points, dtype=np.float64, copy=True)
    if q.ndim != 2 or q.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {q.shape}")
    if perturb:
        q[:, :2] += q[:, 2:3] * _SHEAR
    return q


def _cross2(ax, ay, bx, by):
    # One formula everywhere: the orientation of a shared vertex against a line is then
    # bitwise the same for both segments that share it, so a vertex lying exactly on a line
    # is put on the same side for both and a crossing is never counted twice or lost.
    return ax * by - ay * bx


def _dedupe(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop a point equal to its successor (a zero-length segment would make its two
    neighbours non-adjacent and let them "cross" at their shared point). Keeps the last of
    each run, so kept segment k is original segment idx[k]. Returns (points, idx)."""
    keep = np.ones(len(q), dtype=bool)
    keep[:-1] = np.any(q[:-1] != q[1:], axis=1)
    idx = np.nonzero(keep)[0]
    return q[keep], idx


def _self_crossings(q: np.ndarray, closed: bool = False, idx: np.ndarray | None = None) -> Crossings:
    """All crossings among non-adjacent segments of polyline q (already projected, no
    repeated points); idx maps q's vertices to original vertex numbers."""
    if closed and len(q) > 1 and np.all(q[0] == q[-1]):
        q = q[:-1]                     # the closing segment is implicit
    a = q if not closed else np.vstack([q, q[:1]])
    p0, p1 = a[:-1], a[1:]
    s = len(p0)
    if s < 3:
        e = np.zeros(0, dtype=np.int64)
        return Crossings(e, e, e.astype(float), e.astype(float), e.astype(bool), e.astype(np.int8))
    lo = np.minimum(p0[:, :2], p1[:, :2])
    hi = np.maximum(p0[:, :2], p1[:, :2])
    # bounding-box pruning: an (s, s) boolean test is ~50 us for 140 segments and leaves a
    # few hundred candidate pairs for the exact test
    ov = ((lo[:, None, 0] <= hi[None, :, 0]) & (lo[None, :, 0] <= hi[:, None, 0])
          & (lo[:, None, 1] <= hi[None, :, 1]) & (lo[None, :, 1] <= hi[:, None, 1]))
    ov = np.triu(ov, 2)
    if closed:
        ov[0, s - 1] = False          # first and last segments share vertex 0
    I, J = np.nonzero(ov)
    if idx is None:
        return _pair_crossings(p0, p1, I, J, p0, p1)
    base = idx[:s].astype(np.float64)
    c = _pair_crossings(p0, p1, I, J, p0, p1, base, base)
    return Crossings(idx[c.i], idx[c.j], c.s_i, c.s_j, c.over_i, c.sign)


def _pair_crossings(a0, a1, I, J, b0, b1, base_a=None, base_b=None) -> Crossings:
    """Exact-predicate segment tests for candidate pairs (segment a0[I]->a1[I], b0[J]->b1[J]).

    base_a / base_b: arc parameter of each segment's start (default: its index).
    """
    ax, ay = a0[I, 0], a0[I, 1]
    dix, diy = a1[I, 0] - ax, a1[I, 1] - ay
    bx, by = b0[J, 0], b0[J, 1]
    djx, djy = b1[J, 0] - bx, b1[J, 1] - by
    o1 = _cross2(dix, diy, bx - ax, by - ay)                      # b0 vs line a
    o2 = _cross2(dix, diy, b1[J, 0] - ax, b1[J, 1] - ay)          # b1 vs line a
    o3 = _cross2(djx, djy, ax - bx, ay - by)                      # a0 vs line b
    o4 = _cross2(djx, djy, a1[I, 0] - bx, a1[I, 1] - by)          # a1 vs line b
    # symbolic perturbation: orientation 0 counts as "negative" side, consistently
    hit = ((o1 > 0) != (o2 > 0)) & ((o3 > 0) != (o4 > 0))
    I, J = I[hit], J[hit]
    o1, o2, o3, o4 = o1[hit], o2[hit], o3[hit], o4[hit]
    ti = o3 / (o3 - o4)               # denominators are non-zero: the signs differ
    tj = o1 / (o1 - o2)
    zi = a0[I, 2] + ti * (a1[I, 2] - a0[I, 2])
    zj = b0[J, 2] + tj * (b1[J, 2] - b0[J, 2])
    over_i = zi > zj
    # cross(d_i, d_j) = o2 - o1, whose sign is certain because o1, o2 straddle 0
    sgn = np.where((o2 - o1) > 0, 1, -1) * np.where(over_i, 1, -1)
    si = (I if base_a is None else base_a[I]) + ti
    sj = (J if base_b is None else base_b[J]) + tj
    return Crossings(I, J, si, sj, over_i, sgn.astype(np.int8))


def crossings(points: np.ndarray, closed: bool = False, perturb: bool = True) -> Crossings:
    """Every crossing of non-adjacent segments of the (N, 3) polyline seen from above.

    closed: also the segment from the last point back to the first.
    perturb: tilt the projection direction by ~1e-7 rad (deterministic) so that exactly
    degenerate inputs (collinear or touching segments, vertices on lines) become generic.
    """
    q, idx = _dedupe(_project(points, perturb))
    return _self_crossings(q, closed, idx)


# ----------------------------------------------------------------------------------------
# 2. closures
# ----------------------------------------------------------------------------------------
def closure_directions(n: int = 9, elevation_deg: float = 45.0) -> np.ndarray:
    """(n, 3) unit directions: azimuths spread evenly round the circle, alternately rising
    and falling at `elevation_deg` (a rising ray ends above everything, a falling one below;
    the two kinds disagree exactly when an end is tucked inside a knot)."""
    k = np.arange(n)
    az = _AZ0 + 2.0 * np.pi * k / n
    el = np.radians(elevation_deg) * np.where(k % 2 == 0, 1.0, -1.0)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def _ray_crossings(q, i0, i1, dirs, reach) -> Crossings:
    """Crossings of all closures' rays with cable segments i0..i1-1 of projected points q.

    Closure k has ray B (index 2k) leaving q[i1] along dirs[k] (closed-curve parameter
    i1 + t) and ray A (index 2k + 1) coming back into q[i0] from far along dirs[k]
    (parameter i1 + 2 + t); the far joining segment (parameter i1 + 1 + t) lies beyond
    everything and the two rays are parallel, so these are the only new crossings. The ray
    is strand "i" (Crossings.i = ray index), the cable segment strand "j". One vectorised
    test for all closures.
    """
    K = len(dirs)
    seg0, seg1 = q[i0:i1], q[i0 + 1:i1 + 1]
    S = i1 - i0
    r0 = np.empty((2 * K, 3))
    r1 = np.empty((2 * K, 3))
    r0[0::2] = q[i1]
    r1[0::2] = q[i1] + reach * dirs
    r0[1::2] = q[i0] + reach * dirs
    r1[1::2] = q[i0]
    lo, hi = np.minimum(r0[:, :2], r1[:, :2]), np.maximum(r0[:, :2], r1[:, :2])
    slo, shi = np.minimum(seg0[:, :2], seg1[:, :2]), np.maximum(seg0[:, :2], seg1[:, :2])
    cand = ((slo[None, :, 0] <= hi[:, None, 0]) & (lo[:, None, 0] <= shi[None, :, 0])
            & (slo[None, :, 1] <= hi[:, None, 1]) & (lo[:, None, 1] <= shi[None, :, 1]))
    cand[0::2, S - 1] = False          # ray B and the last segment share q[i1]
    cand[1::2, 0] = False              # ray A and the first segment share q[i0]
    I, J = np.nonzero(cand)
    base_a = np.where(np.arange(2 * K) % 2 == 0, float(i1), float(i1 + 2))
    base_b = np.arange(i0, i1, dtype=np.float64)
    c = _pair_crossings(r0, r1, I, J, seg0, seg1, base_a, base_b)
    return Crossings(c.i, c.j + i0, c.s_i, c.s_j, c.over_i, c.sign)


def _closed_gauss(cab: Crossings, ray: Crossings):
    """Gauss code of one closure from its cable and ray crossings.

    Returns (seq_crossing, seq_over, signs) as Python lists: the crossing id and over flag of
    each visit in order along the closed curve, and each crossing's sign.
    """
    s1 = np.concatenate([cab.s_i, ray.s_i])
    s2 = np.concatenate([cab.s_j, ray.s_j])
    o1 = np.concatenate([cab.over_i, ray.over_i])
    sg = np.concatenate([cab.sign, ray.sign])
    n = len(s1)
    pos = np.concatenate([s1, s2])
    ids = np.concatenate([np.arange(n), np.arange(n)])
    ovf = np.concatenate([o1, ~o1])
    order = np.argsort(pos, kind="stable")
    return ids[order].tolist(), ovf[order].tolist(), sg.tolist()


def _window_crossings(cab: Crossings, i0: int, i1: int) -> Crossings:
    """Cable crossings whose both strands lie on segments i0..i1-1."""
    if i0 == 0 and i1 >= (cab.j.max(initial=-1) + 1):
        return cab
    return cab.subset((cab.i >= i0) & (cab.j <= i1 - 1))


def _directions_projected(dirs: np.ndarray) -> np.ndarray:
    d = np.array(dirs, dtype=np.float64, copy=True)
    d[:, :2] += d[:, 2:3] * _SHEAR
    return d


def _safe_directions(q, i0, i1, dirs):
    """Nudge the azimuth of any direction along which the two (parallel) rays of a closure
    would overlap in projection (the ends aligned with the direction)."""
    ab = q[i1, :2] - q[i0, :2]
    nab = math.hypot(ab[0], ab[1])
    h = dirs[:, :2]
    bad = np.abs(_cross2(h[:, 0], h[:, 1], ab[0], ab[1])) <= 1e-9 * np.hypot(h[:, 0], h[:, 1]) * nab
    if nab < 1e-12 or not bad.any():
        return dirs
    dirs = dirs.copy()
    for k in np.nonzero(bad)[0]:
        c, s = math.cos(1e-3), math.sin(1e-3)
        x, y = dirs[k, 0], dirs[k, 1]
        dirs[k, 0], dirs[k, 1] = c * x - s * y, s * x + c * y
    return dirs


# ----------------------------------------------------------------------------------------
# 3. diagram simplification and the Alexander polynomial
# ----------------------------------------------------------------------------------------
def _simplify(seq_c, seq_o, level: str = "full"):
    """Reidemeister I (and II if level == "full") on a Gauss code, to a fixpoint.

    R1: the two visits of a crossing are consecutive (a kink). R2: two consecutive visits
    are both over (so their partners both under) and the partners are consecutive too (a
    bigon). On the sphere the loop/bigon bounds a disc with nothing in it (the rest of the
    diagram is connected and does not meet it), so both moves are always valid. Uses a
    doubly linked list and a work stack: O(n) for n crossings.
    """
    L = len(seq_c)
    if L == 0 or level == "none":
        return seq_c, seq_o
    nxt = list(range(1, L)) + [0]
    prv = [L - 1] + list(range(L - 1))
    first = {}
    partner = [0] * L
    for k, c in enumerate(seq_c):
        if c in first:
            partner[k] = first[c]
            partner[first[c]] = k
        else:
            first[c] = k
    alive = [True] * L
    n_alive = L
    stack = list(range(L))
    r2 = level == "full"

    def remove(ks):
        nonlocal n_alive
        for x in ks:
            alive[x] = False
            p, n = prv[x], nxt[x]
            nxt[p] = n
            prv[n] = p
            n_alive -= 1
        for x in ks:
            p = prv[x]
            while not alive[p] and n_alive:
                p = prv[p]
            if n_alive:
                stack.append(p)

    while stack and n_alive:
        v = stack.pop()
        if not alive[v]:
            continue
        w = nxt[v]
        if w == partner[v]:
            remove((v, w))
        elif r2 and seq_o[v] == seq_o[w]:
            pv, pw = partner[v], partner[w]
            if nxt[pv] == pw or nxt[pw] == pv:
                remove((v, w, pv, pw))
    if n_alive == 0:
        return [], []
    start = next(k for k in range(L) if alive[k])
    out_c, out_o = [], []
    k = start
    while True:
        out_c.append(seq_c[k])
        out_o.append(seq_o[k])
        k = nxt[k]
        if k == start:
            break
    return out_c, out_o


def _relabel(seq_c, seq_o, signs):
    """Crossings renumbered 0..n-1 in order of first visit; (seq_c, seq_o, signs, key)."""
    m = {}
    for c in seq_c:
        if c not in m:
            m[c] = len(m)
    sc = [m[c] for c in seq_c]
    sg = [0] * len(m)
    for c, k in m.items():
        sg[k] = signs[c]
    return sc, list(seq_o), sg, (tuple(sc), tuple(seq_o), tuple(sg))


def _alexander_rows(seq_c, seq_o, signs):
    """Sparse rows of the Alexander matrix minus its last row and column.

    Row c (crossing c) comes from the Fox derivatives of its Wirtinger relation: 1 - t at
    the over arc, and t / -1 at the incoming / outgoing under arc (swapped for the other
    sign). Entries are Laurent polynomials {exponent: coefficient}; arcs break at
    under-visits and edge k leaves visit k.
    """
    n = len(signs)
    L = 2 * n
    arc_of_edge = [0] * L
    a = -1
    for k in range(L):
        if not seq_o[k]:
            a += 1
        arc_of_edge[k] = a % n
    under_pos = [0] * n
    over_pos = [0] * n
    for k in range(L):
        (over_pos if seq_o[k] else under_pos)[seq_c[k]] = k
    rows = []
    for c in range(n - 1):
        u, o = under_pos[c], over_pos[c]
        r: dict[int, dict[int, int]] = {}
        ins, outs = ((1, 1), (0, -1)) if signs[c] > 0 else ((0, -1), (1, 1))
        for arc, (e, x) in ((arc_of_edge[o], (0, 1)), (arc_of_edge[o], (1, -1)),
                            (arc_of_edge[(u - 1) % L], ins), (arc_of_edge[u], outs)):
            d = r.setdefault(arc, {})
            d[e] = d.get(e, 0) + x
        rows.append({k: d2 for k, d in r.items() if k != n - 1
                     for d2 in [{e: x for e, x in d.items() if x}] if d2})
    return rows


def _lmul(a, b):
    out: dict[int, int] = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            out[ea + eb] = out.get(ea + eb, 0) + ca * cb
    return out


def _eliminate_units(rows, m):
    """Eliminate every pivot that is a unit +-t^k of Z[t, 1/t] (Markowitz order).

    Exact: the determinant only changes by the pivots, which are units, and the Alexander
    polynomial is defined up to units anyway. Two of the three entries of each row start
    as units, and on diagrams of real curves this usually empties the matrix or leaves a
    core of a few rows per knot (140 crossings: ~2 ms). Returns the core as dense rows of
    Laurent polynomials, or None if a row or column vanished (determinant 0).
    """
    R = dict(enumerate(rows))
    cols: dict[int, set] = {c: set() for c in range(m)}
    for i, r in R.items():
        for c in r:
            cols[c].add(i)
    while R:
        best = None
        for i, r in R.items():
            for c, p in r.items():
                if len(p) == 1:
                    (e, x), = p.items()
                    if x == 1 or x == -1:
                        cost = (len(r) - 1) * (len(cols[c]) - 1)
                        if best is None or cost < best[0]:
                            best = (cost, i, c)
                            if cost == 0:
                                break
            if best is not None and best[0] == 0:
                break
        if best is None:
            break
        _, r0, c0 = best
        prow = R.pop(r0)
        (e, x), = prow.pop(c0).items()
        inv = {-e: x}                                   # (x t^e)^-1 for x = +-1
        for c in prow:
            cols[c].discard(r0)
        for i in cols.pop(c0):
            if i == r0:
                continue
            ri = R[i]
            f = _lmul(ri.pop(c0), inv)
            for c, p in prow.items():
                old = ri.get(c, {})
                for ee, xx in _lmul(f, p).items():
                    old[ee] = old.get(ee, 0) - xx
                old = {ee: xx for ee, xx in old.items() if xx}
                if old:
                    ri[c] = old
                    cols[c].add(i)
                elif c in ri:
                    del ri[c]
                    cols[c].discard(i)
    if any(not r for r in R.values()) or any(not s for s in cols.values()):
        return None
    cl = sorted(cols)
    return [[R[i].get(c, {}) for c in cl] for i in sorted(R)]


def _det_core(core) -> list[int] | None:
    """Exact determinant of a small matrix of Laurent polynomials, up to a power of t.

    Each row is shifted to non-negative exponents (a unit), the matrix is evaluated at
    t = 2^b with b from Hadamard's bound (every coefficient of det is at most
    max_{|t|=1} |det| <= prod of the rows' 2-norms there <= prod sqrt(sum ||p||_1^2)),
    the integer determinant is computed fraction-free and read back as balanced
    base-2^b digits. Returns ascending coefficients.
    """
    m = len(core)
    if m == 0:
        return [1]
    logb = 0.0
    for r in core:
        logb += 0.5 * math.log2(sum(sum(abs(x) for x in p.values()) ** 2 for p in r))
    bits = int(logb) + 3
    T = 1 << bits
    M = []
    for r in core:
        lo = min(e for p in r for e in p)
        M.append([sum(x << (bits * (e - lo)) for e, x in p.items()) for p in r])
    det = _bareiss(M)
    coeffs = []
    half = T >> 1
    while det:
        d = det & (T - 1)
        if d >= half:
            d -= T
        coeffs.append(d)
        det = (det - d) >> bits
    return coeffs


def _alexander_from_gauss(seq_c, seq_o, signs, method: str = "sparse") -> tuple[int, ...] | None:
    """Normalised Alexander polynomial of a knot diagram given as a relabelled Gauss code.

    method "sparse": unit-pivot elimination then an exact core determinant (default);
    "dense": the exact determinant of the whole minor (slow; kept to cross-check).
    Returns None if the diagram is not a consistent knot diagram (det(1) != +-1 or not
    symmetric), which only degenerate geometry (touching strands) could cause.
    """
    n = len(signs)
    if n <= 1:
        return UNKNOT
    rows = _alexander_rows(seq_c, seq_o, signs)
    if method == "sparse":
        core = _eliminate_units(rows, n - 1)
        if core is None:
            return None
    else:
        core = [[r.get(c, {}) for c in range(n - 1)] for r in rows]
        if any(not r for r in rows):
            return None
    poly = _normalise(_det_core(core))
    if poly is None or abs(sum(poly)) != 1 or poly != poly[::-1]:
        return None
    return poly


def _bareiss(M: list[list[int]]) -> int:
    """Exact determinant of an integer matrix (fraction-free Gaussian elimination)."""
    n = len(M)
    sign, prev = 1, 1
    for k in range(n - 1):
        if M[k][k] == 0:
            for r in range(k + 1, n):
                if M[r][k] != 0:
                    M[k], M[r] = M[r], M[k]
                    sign = -sign
                    break
            else:
                return 0
        rk = M[k]
        akk = rk[k]
        for i in range(k + 1, n):
            ri = M[i]
            aik = ri[k]
            if aik == 0:
                if akk != prev:
                    for j in range(k + 1, n):
                        if ri[j]:
                            ri[j] = ri[j] * akk // prev
            else:
                for j in range(k + 1, n):
                    ri[j] = (ri[j] * akk - aik * rk[j]) // prev
        prev = akk
    return sign * M[n - 1][n - 1]


def _normalise(coeffs) -> tuple[int, ...] | None:
    """Drop powers of t, make the lowest coefficient positive. None for the zero poly."""
    c = list(coeffs)
    while c and c[-1] == 0:
        c.pop()
    k = 0
    while k < len(c) and c[k] == 0:
        k += 1
    c = c[k:]
    if not c:
        return None
    if c[0] < 0:
        c = [-x for x in c]
    return tuple(c)


def _divide(p, q):
    """p / q over Z for monic q (ascending coefficients); None if not exact."""
    p = list(p)
    if len(p) < len(q):
        return None
    dq = len(q) - 1
    out = [0] * (len(p) - dq)
    for k in range(len(p) - 1, dq - 1, -1):
        c = p[k]                           # q's leading coefficient is 1
        out[k - dq] = c
        if c:
            for i in range(dq + 1):
                p[k - dq + i] -= c * q[i]
    if any(p[:dq]):
        return None
    return tuple(out)


def classify(poly) -> list[str]:
    """Knot factors of a normalised Alexander polynomial: "overhand" for each t^2-t+1,
    "figure8" for each t^2-3t+1, and one "other" for whatever non-trivial part remains."""
    p = tuple(poly)
    types = []
    for name, q in (("overhand", TREFOIL), ("figure8", FIGURE8)):
        while len(p) >= len(q):
            d = _divide(p, q)
            if d is None:
                break
            p = _normalise(d)
            types.append(name)
    if p != UNKNOT:
        types.append("other")
    return types


# ----------------------------------------------------------------------------------------
# 4. counting
# ----------------------------------------------------------------------------------------
@dataclass
class KnotCount:
    """Result of `count_knots`.

    count: number of prime knot factors found (overhand and figure-8 count 1 each; a
        non-trivial remainder counts 1 as "other").
    types: e.g. ["overhand", "overhand", "figure8"] (grouped by type, not ordered along the
        cable; `knot_arcs` gives the order).
    agreed: every closure gave the same polynomial (False: an end is probably inside a
        knot; count/types/polynomial are then the majority's).
    polynomial: normalised Alexander polynomial, ascending coefficients after dividing out
        the power of t (symmetric: the middle coefficient is t^0).
    per_closure: each closure's polynomial (None if a diagram failed the sanity checks
        |Delta(1)| = 1 and symmetry, which a consistent knot diagram always passes).
    n_crossings: crossings of the open curve's projection (before any simplification).
    """

    count: int
    types: list[str]
    agreed: bool
    polynomial: tuple[int, ...]
    per_closure: list[tuple[int, ...] | None] = field(default_factory=list)
    n_crossings: int = 0


class _Curve:
    """A projected curve with its cable crossings computed once, for many closures."""

    def __init__(self, points, n_closures=9, elevation_deg=45.0):
        self.q, self.idx = _dedupe(_project(points))
        if len(self.q) < 2:
            raise ValueError("need at least 2 distinct points")
        self.cab = _self_crossings(self.q)
        self.dirs = _directions_projected(closure_directions(n_closures, elevation_deg))
        if not abs(elevation_deg) < 85.0:
            raise ValueError("elevation_deg must be within (-85, 85)")
        ext = float(np.max(np.abs(self.q)))
        # Far outside everything: the rays' far ends are >= 10 m + 9 ext away horizontally,
        # so the joining segment between them cannot cross the cable's projection.
        self.reach = (10.0 + 10.0 * ext) / math.cos(math.radians(elevation_deg))
        self.cache: dict = {}

    def gauss(self, i0, i1, level="full", which=None):
        """Relabelled, simplified Gauss codes of the closures of window [i0, i1]."""
        cab = _window_crossings(self.cab, i0, i1)
        dirs = _safe_directions(self.q, i0, i1, self.dirs)
        ray = _ray_crossings(self.q, i0, i1, dirs, self.reach)
        closure = ray.i // 2
        out = []
        for k in range(len(dirs)) if which is None else which:
            sc, so, sg = _closed_gauss(cab, ray.subset(closure == k))
            sc, so = _simplify(sc, so, level)
            out.append(_relabel(sc, so, sg))
        return out

    def polys(self, i0, i1):
        out = []
        for sc, so, sg, key in self.gauss(i0, i1):
            if key not in self.cache:
                self.cache[key] = _alexander_from_gauss(sc, so, sg)
            out.append(self.cache[key])
        return out

    def count(self, i0, i1) -> KnotCount:
        per = self.polys(i0, i1)
        valid = [p for p in per if p is not None]
        if not valid:
            raise RuntimeError("every closure gave a degenerate diagram")
        tally = Counter(valid)
        best = max(tally.values())
        maj = next(p for p in valid if tally[p] == best)   # ties: earliest closure
        types = classify(maj)
        agreed = len(tally) == 1 and len(valid) == len(per)
        return KnotCount(len(types), types, agreed, maj, per, int(len(_window_crossings(self.cab, i0, i1))))


def count_knots(points: np.ndarray, n_closures: int = 9, elevation_deg: float = 45.0) -> KnotCount:
    """Count the knots in an open cable centre line ((N, 3) points, metres).

    Closes the curve in `n_closures` directions (see `closure_directions`), computes each
    closure's Alexander polynomial exactly, takes the majority and factors it.
    """
    c = _Curve(points, n_closures, elevation_deg)
    return c.count(0, len(c.q) - 1)


def alexander_polynomial(points: np.ndarray, closure_index: int = 0, simplify: str = "full",
                         n_closures: int = 9, elevation_deg: float = 45.0):
    """Normalised Alexander polynomial of one closure (simplify: "none", "kinks", "full")."""
    c = _Curve(points, n_closures, elevation_deg)
    (sc, so, sg, _), = c.gauss(0, len(c.q) - 1, _level(simplify), [closure_index])
    return _alexander_from_gauss(sc, so, sg)


def _level(simplify) -> str:
    lv = {"none": "none", "kinks": "r1", "full": "full", False: "none", True: "full"}.get(simplify)
    if lv is None:
        raise ValueError(f"simplify must be 'none', 'kinks' or 'full', got {simplify!r}")
    return lv


def pd_code(points: np.ndarray, closure_index: int = 0, simplify: str = "kinks",
            n_closures: int = 9, elevation_deg: float = 45.0) -> list[tuple[int, int, int, int]]:
    """Planar-diagram code of closure `closure_index`, as `knot_floer_homology.pd_to_hfk`
    (and KnotTheory / SnapPy) read it: one (a, b, c, d) per crossing, a the incoming under
    edge, then counter-clockwise; edges are numbered 0..2n-1 along the knot.

    simplify: "none" (raw diagram), "kinks" (Reidemeister I removed, the default: pd_to_hfk
    rejects kinks) or "full" (I and II). An unknotted diagram may come back empty.
    """
    c = _Curve(points, n_closures, elevation_deg)
    (sc, so, sg, _), = c.gauss(0, len(c.q) - 1, _level(simplify), [closure_index])
    L = len(sc)
    under_pos, over_pos = {}, {}
    for k in range(L):
        (over_pos if so[k] else under_pos)[sc[k]] = k
    pd = []
    for x in range(len(sg)):
        u, o = under_pos[x], over_pos[x]
        if sg[x] > 0:      # over strand goes right -> left seen from the incoming under strand
            pd.append(((u - 1) % L, o, u, (o - 1) % L))
        else:
            pd.append(((u - 1) % L, (o - 1) % L, u, o))
    return pd


# ----------------------------------------------------------------------------------------
# 5. where the knots are
# ----------------------------------------------------------------------------------------
def knot_arcs(points: np.ndarray, n_closures: int = 9, elevation_deg: float = 45.0
              ) -> list[tuple[int, int, str]]:
    """(i0, i1, type) per knot, ordered along the cable: the vertex range of a minimal
    sub-curve that, closed on its own, still holds that knot.

    F is the multiset of knot types of the whole cable and c(a, b) the number of those
    types found in the closed window [a, b] (majority over closures; counting only types
    of F keeps a partial knot, e.g. a trefoil inside a 5_1, from posing as a knot of its
    own). The k-th knot ends at e_k = min{e : c(0, e) >= k} and starts at the largest s
    with c(s, e_k) >= c(0, e_k) - k + 1; its type is the factor lost when s moves one
    vertex on. Both ends are binary searches (c is monotone in each end up to closure
    ambiguity), so 3 knots cost ~50 window counts, all closures sharing the cable's
    crossings.
    """
    cur = _Curve(points, n_closures, elevation_deg)
    N = len(cur.q)
    memo: dict = {}

    def types(a, b) -> Counter:
        if (a, b) not in memo:
            memo[(a, b)] = Counter(cur.count(a, b).types) if b - a >= 3 else Counter()
        return memo[(a, b)]

    F = types(0, N - 1)

    def c(a, b) -> int:
        return sum((types(a, b) & F).values())

    total = sum(F.values())
    ends = []
    lo = 1
    for k in range(1, total + 1):
        a, b = lo, N - 1
        while a < b:                         # smallest e with c(0, e) >= k
            m = (a + b) // 2
            if c(0, m) >= k:
                b = m
            else:
                a = m + 1
        ends.append(a)
        lo = a
    arcs = []
    for k, e in enumerate(ends, start=1):
        thr = c(0, e) - k + 1
        a, b = 0, e - 1                      # largest s with c(s, e) >= thr
        while a < b:
            m = (a + b + 1) // 2
            if c(m, e) >= thr:
                a = m
            else:
                b = m - 1
        here = types(a, e) & F
        lost = list((here - (types(a + 1, e) & F)).elements())
        kind = lost[0] if len(lost) == 1 else (sorted(here.elements())[0] if here else "other")
        arcs.append((int(cur.idx[a]), int(cur.idx[e]), kind))
    return arcs


# ----------------------------------------------------------------------------------------
# test support: analytic curves
# ----------------------------------------------------------------------------------------
def _closed_knot(kind: str, n: int = 2000) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if kind == "overhand":
        p = np.stack([np.sin(t) + 2 * np.sin(2 * t), np.cos(t) - 2 * np.cos(2 * t), -np.sin(3 * t)], 1)
    elif kind == "figure8":
        r = 2 + np.cos(2 * t)
        p = np.stack([r * np.cos(3 * t), r * np.sin(3 * t), np.sin(4 * t)], 1)
    elif kind == "cinquefoil":         # the (2, 5) torus knot 5_1: an "other" knot
        r = 2 + np.cos(5 * t)
        p = np.stack([r * np.cos(2 * t), r * np.sin(2 * t), -np.sin(5 * t)], 1)
    else:
        raise ValueError(kind)
    return p


def _arclen(p):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _knot_module(kind, size, mirror, radius):
    """A knot on the x axis: enters at (x0, 0), leaves along +x at y = 0, no other crossing.

    The closed parametric knot is scaled to `size` (larger xy extent), cut open at its
    right-most point, and its start is reached by a detour round the top of the knot, so
    the tails cross nothing. Returns (dense points, [start, end) of the knot body).
    """
    k = _closed_knot(kind)
    k = k - k.mean(0)
    ext = max(np.ptp(k[:, 0]), np.ptp(k[:, 1]))
    k = k * (size / ext)
    k[:, 2] *= -1.0 if mirror else 1.0
    cut = int(np.argmax(k[:, 0]))
    g = len(k) // 100
    body = np.roll(k, -(cut + g), axis=0)[: len(k) - 2 * g]
    if body[0, 1] < body[-1, 1]:           # the start must lie above (y) the end
        body = body[::-1]
    body[:, 1] -= body[-1, 1]
    body[:, 2] += radius - body[:, 2].min()
    zt = radius
    R = float(np.max(np.hypot(body[:, 0], body[:, 1]))) + 0.02
    th = np.linspace(np.pi, 0.35, 60)
    det = np.stack([R * np.cos(th), R * np.sin(th), np.full_like(th, zt)], 1)
    con = np.linspace(det[-1], body[0], 20)[1:-1]
    out_end = np.array([R + 0.01, 0.0, zt])
    out = np.linspace(body[-1], out_end, 20)[1:]
    pts = np.vstack([det, con, body, out])
    return pts, (len(det) + len(con), len(det) + len(con) + len(body))


def knotted_cable(kinds=("overhand",), sizes=None, mirror=None, length: float = 2.7,
                  n: int = 141, radius: float = 0.005):
    """Test curve: knots of `kinds` in series along a cable of `length` metres, n points.

    sizes: knot sizes in metres (default alternating 0.07 and 0.13); mirror: per knot.
    Returns (points (n, 3), [(i0, i1)] vertex ranges of each knot body, in order).
    """
    kinds = list(kinds)
    sizes = list(sizes) if sizes is not None else [(0.07, 0.13)[i % 2] for i in range(len(kinds))]
    mirror = list(mirror) if mirror is not None else [False] * len(kinds)
    mods = [_knot_module(k, s, m, radius) for k, s, m in zip(kinds, sizes, mirror)]
    mod_len = sum(_arclen(p)[-1] for p, _ in mods)
    gap = (length - mod_len) / (len(mods) + 1)
    if gap <= 0.02:
        raise ValueError("knots do not fit in the cable")
    # straight gaps along x at y = 0 join the modules, so they add exactly `gap` each
    parts, bodies, x = [np.array([[0.0, 0.0, radius]])], [], 0.0
    for p, (b0, b1) in mods:
        x += gap
        q = p.copy()
        q[:, 0] += x - q[0, 0]
        base = sum(len(a) for a in parts)
        parts.append(q)
        bodies.append((base + b0, base + b1))
        x = q[-1, 0]
    parts.append(np.array([[x + gap + 0.5, 0.0, radius]]))    # spare tail for the chord walk
    dense = np.vstack(parts)
    # dense -> n points with equal chords length / (n - 1), like the simulated cable
    pts, at = _equal_chords(dense, n, length / (n - 1))
    pts[:, 0] -= 0.5 * (pts[:, 0].min() + pts[:, 0].max())
    ranges = [(int(np.searchsorted(at, b0)), int(np.searchsorted(at, b1 - 1))) for b0, b1 in bodies]
    return pts, ranges


def _equal_chords(dense, n, h):
    """Walk the dense polyline placing n points h apart (straight-line distance).
    Returns (points, index of the dense segment end each point was found on)."""
    out = [dense[0]]
    at = [0]
    j = 1
    p = dense[0]
    while len(out) < n:
        d = np.linalg.norm(dense[j:] - p, axis=1)
        k = np.nonzero(d >= h)[0]
        if len(k) == 0:
            raise ValueError("dense curve too short")
        k = j + int(k[0])
        a, b = dense[k - 1], dense[k]
        # |a + t (b - a) - p| = h, the root with t in [0, 1]
        ab, ap = b - a, a - p
        A, B, C = ab @ ab, 2 * ab @ ap, ap @ ap - h * h
        t = (-B + math.sqrt(max(B * B - 4 * A * C, 0.0))) / (2 * A)
        p = a + min(max(t, 0.0), 1.0) * ab
        out.append(p)
        at.append(k)
        j = k
    return np.array(out), np.array(at)


def monotone_tangle(seed: int, n: int = 141, length: float = 2.7, turn: float = 0.5,
                    half=(0.25, 0.2)) -> np.ndarray:
    """An unknotted tangle with many crossings: a random planar wander (steered back inside
    the box `half`) whose height decreases strictly along the arc. Any closure of a curve
    with monotone z has one maximum and one minimum of height, so it is an unknot."""
    rng = np.random.default_rng(seed)
    step = length / (n - 1)
    xy = np.zeros((n, 2))
    h = rng.uniform(0, 2 * np.pi)
    for k in range(1, n):
        h += rng.normal(0.0, turn)
        p = xy[k - 1]
        if abs(p[0]) > half[0] or abs(p[1]) > half[1]:        # steer back in
            want = math.atan2(-p[1], -p[0])
            h += 0.6 * math.atan2(math.sin(want - h), math.cos(want - h))
        xy[k] = p + step * np.array([math.cos(h), math.sin(h)])
    z = np.linspace(0.10, 0.005, n)
    return np.column_stack([xy, z])
