"""The YuMi's reach over the table as a precomputed map, so that the policy's many reach checks
(`services.robot.reachable`) need no IK solve: for each arm, on a grid over the workspace box,
whether `services.robot.ik.solve` (seeded by its neighbour's joints) finds joints within limits that put the tool there pointing
down. Built once (`python -m services.robot.reachmap`, a few minutes) into reachmap.npz beside
this file; a point is reachable when all 8 grid points around it are (those of the plane it lies on,
if it does: a lift to exactly 0.07 m reads the 0.07 m plane only; conservative, so that
the motion service's own IK rarely refuses what the map allowed).
"""
from __future__ import annotations

import bisect
import functools
import pathlib
import sys
import time

import numpy as np

PATH = pathlib.Path(__file__).with_name("reachmap.npz")
STEP = 0.05
XS = np.round(np.arange(-0.65, 0.6501, STEP), 4)
YS = np.round(np.arange(-0.425, 0.4251, STEP), 4)
ZS = np.array([0.0035, 0.03, 0.07, 0.12, 0.2, 0.3, 0.45])  # the floor (table + cable radius) to ARM_Z_MAX


def build(log=print) -> np.ndarray:
    """ok (2, X, Y, Z) bool: solve every grid point, sweeping in a snake so that each solve is
    seeded by its neighbour's joints."""
    from services.robot import ik
    ok = np.zeros((2, len(XS), len(YS), len(ZS)), bool)
    t0 = time.time()
    for a in (0, 1):
        q = None
        for k, z in enumerate(ZS):
            for i, x in enumerate(XS):
                js = range(len(YS)) if i % 2 == 0 else range(len(YS) - 1, -1, -1)
                for j in js:
                    try:
                        q = ik.solve(a, (x, YS[j], z), q).q
                        ok[a, i, j, k] = True
                    except ik.Unreachable:
                        pass
            log(f"arm {a} z {z}: {ok[a, :, :, k].mean():.2f} reachable, {time.time() - t0:.0f} s")
    return ok


@functools.cache
def load() -> np.ndarray:
    f = np.load(PATH)
    assert np.allclose(f["xs"], XS) and np.allclose(f["ys"], YS) and np.allclose(f["zs"], ZS), "stale reach map: rebuild"
    return f["ok"]


_GRIDS = (XS.tolist(), YS.tolist(), ZS.tolist())


def _one(ok: np.ndarray, xyz) -> bool:
    """`reachable` for one point, in plain Python: the policy asks one point at a time, often."""
    x, y, z = (float(v) for v in xyz)
    if -1e-3 <= z < _GRIDS[2][0]:
        z = _GRIDS[2][0]
    spans = []
    for v, g in zip((x, y, z), _GRIDS):
        if not g[0] - 1e-9 <= v <= g[-1] + 1e-9:  # also False for a NaN
            return False
        i = min(max(bisect.bisect_right(g, v) - 1, 0), len(g) - 1)
        spans.append((i,) if abs(v - g[i]) < 1e-9 else (min(i, len(g) - 2), min(i, len(g) - 2) + 1))
    return all(ok[i, j, k] for i in spans[0] for j in spans[1] for k in spans[2])


def reachable(arm: int, xyz) -> bool | np.ndarray:
    """Whether the map says `arm` reaches `xyz` ((3,) or (K, 3)): all 8 grid points around it
    reachable; False outside the grid."""
    ok = load()[arm]
    p = np.asarray(xyz, float)
    if p.shape == (3,):
        return bool(_one(ok, p))
    flat = p.reshape(-1, 3).copy()
    # between the table top and the floor level (the cable's radius above it) read the floor's:
    # the policy plans grasps on the table top; safety refuses a command below the floor
    low = (flat[:, 2] < ZS[0]) & (flat[:, 2] >= -1e-3)
    flat[low, 2] = ZS[0]
    res = np.ones(len(flat), bool)
    for ax, g in enumerate((XS, YS, ZS)):
        inside = (flat[:, ax] >= g[0] - 1e-9) & (flat[:, ax] <= g[-1] + 1e-9)
        res &= inside
    lo, hi = [], []
    for ax, g in enumerate((XS, YS, ZS)):
        i = np.clip(np.searchsorted(g, flat[:, ax], side="right") - 1, 0, len(g) - 1)
        on_plane = np.abs(flat[:, ax] - g[i]) < 1e-9  # on a grid plane: only that plane's points count
        lo.append(np.minimum(i, len(g) - 2) * ~on_plane + i * on_plane)
        hi.append(np.where(on_plane, i, np.minimum(i, len(g) - 2) + 1))
    for i in (lo[0], hi[0]):
        for j in (lo[1], hi[1]):
            for k in (lo[2], hi[2]):
                res &= ok[i, j, k]
    return bool(res[0]) if p.ndim == 1 else res.reshape(p.shape[:-1])


if __name__ == "__main__":
    t = time.time()
    ok = build(lambda m: print(m, file=sys.stderr, flush=True))
    np.savez_compressed(PATH, ok=ok, xs=XS, ys=YS, zs=ZS)
    print(f"built {ok.size} points in {time.time() - t:.0f} s: {PATH}")
