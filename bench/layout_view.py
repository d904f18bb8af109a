"""Does the verification's lay-out stay in the camera's view? Recorded verifications run again
on the physics with other spreads.

    python bench/layout_view.py DIR/recordings/*.mcap [--spreads 0.9,view] [--limit N] [--json]

For every incremental Reidemeister move (the policy's verification) in rollout recordings of
training seeds (`sgtm bench --calibration`; evaluation seeds are skipped), the world state it
started from is restored and the move's four stages run again with its grasps and lift, once
per spread: a number (metres), or `view`, the policy's own (its spread narrowed to the camera's
view, orchestrator/policy.py `_spread`). Each stage's view is rendered as the sensing service
renders it and the policy's checks run in process: the detector (the highest knot score of
each view down to the views' floor, their P(knot); both endpoints boxed at the operating
threshold in the last view, the laid-out cable), and on the last view the traced topology
(`bench/verify_views.py`'s check: a whole-cable trace read; whether it proves the cable
unknotted or finds a knot) against the world's truth. Prints a table a spread.
"""
from __future__ import annotations

import argparse
import json
import sys
import zlib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from bench.verify_views import traced  # noqa: E402
from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from schemas.messages import AnyMessage  # noqa: E402
from sgtm.seeds import EVAL_SEED_START  # noqa: E402


def starts(path: str):
    """(seed, state, first stage command) of each verification in one recording."""
    state, want = None, False
    for r in Recording(path):
        p = keys.parse(r.key)
        if p is None:
            continue
        if r.key.endswith("/motion/state"):
            state = codec.decode(r.data, m.SimState)
            continue
        if not (r.key.endswith("/orchestrator/decision") or r.key.endswith("/motion/req")):
            continue
        x = codec.decode(r.data, AnyMessage)
        if isinstance(x, m.PolicyDecision):
            want = x.branch == "no-knot:incremental-reidemeister"
        elif want and isinstance(x, m.IncrementalReidemeisterStage) and x.stage == 0 and state is not None:
            yield state.seed, state, x
            want = False


class Checker:
    """The world, the camera and the policy's perception, in process."""

    def __init__(self):
        from services.detection.detector import Detector
        from services.world.camera import Camera
        from services.world.world import World

        self.world = World()
        self.camera = Camera(self.world, kind="phoxi")
        self.detector = Detector()

    def frame(self, seed: int, render_seed: int) -> m.CameraFrame:
        from services.sensing.frames import frame_message

        f = self.camera.render(seed=render_seed, world_seed=seed)
        return frame_message(1, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "mujoco")

    def run(self, seed: int, state: m.SimState, cmd: m.IncrementalReidemeisterStage, spread: str) -> dict:
        from orchestrator.policy import POLICIES, Policy, knot_probability
        from services.motion import primitives
        from services.world.truth import analyse

        cfg = POLICIES["sgtm2"]
        self.world.set_state({k: a.numpy() for k, a in state.state.items()})
        before = self.frame(seed, state.render_seed)
        s = Policy(None, cfg, seed)._spread(before) if spread == "view" else float(spread)
        views = []  # the highest knot score of each view (after every stage, as the policy looks)
        for stage in range(cmd.n_stages):
            try:
                primitives.incremental_reidemeister_stage(self.world, cmd.left_grasp, cmd.right_grasp, stage,
                                                          cmd.n_stages, cmd.lift_m, s)
            except primitives.Refusal as e:
                return {"spread": s, "refused": str(e)}
            view = self.frame(seed, zlib.crc32(f"{seed}:{state.render_seed}:{stage}".encode()))
            rgb, depth = view.image(), view.depth_m()
            boxes = self.detector.detect(rgb, depth, threshold=cfg.view_floor, fx=view.intrinsics.fx)
            views.append(max((b.score for b in boxes if b.cls == "knot"), default=0.0))
        ends = [b for b in boxes if b.cls == "endpoint" and b.score >= self.detector.threshold]
        # the policy's last view: every box down to the views' floor (its two best endpoints are traced between)
        det = m.DetectResult(id="", frame_seq=view.seq, boxes=boxes, threshold=cfg.view_floor)
        topo = traced(view, det, cfg.shallow_crossing_deg)  # as bench/verify_views.py checks a recorded view
        truth = analyse(self.world.cable_points())
        return {"spread": s, "knots": int(truth.knots), "ends_seen": len(ends), "views": views,
                "p_knot": knot_probability(views), "knot_score": views[-1],
                "read": topo is not None, "proves": bool(topo and topo.proves_unknotted), "finds": bool(topo and topo.knots)}


def summary(rows: list[dict], done_below: float) -> dict:
    """Counts over the runs of one spread: of the knotted cables and of the untangled ones, how
    many views said DONE (P(knot) below `done_below`), how many last views showed both ends,
    read a whole-cable trace, and proved the cable unknotted (of the untangled ones: also
    those the views doubted)."""
    ok = [r for r in rows if "refused" not in r]
    knotted, clean = [r for r in ok if r["knots"]], [r for r in ok if not r["knots"]]

    def frac(sel, of):
        return f"{sum(1 for r in of if sel(r))}/{len(of)}"

    return {"runs": len(rows), "refused": len(rows) - len(ok),
            "spread_median": round(float(np.median([r["spread"] for r in rows])), 3) if rows else None,
            "both_ends_seen": frac(lambda r: r["ends_seen"] >= 2, ok), "read": frac(lambda r: r["read"], ok),
            "views_done_untangled": frac(lambda r: r["p_knot"] < done_below, clean),
            "views_done_knotted": frac(lambda r: r["p_knot"] < done_below, knotted),
            "proved_untangled": frac(lambda r: r["proves"], clean),
            "proved_untangled_views_doubted": frac(lambda r: r["proves"] and r["p_knot"] >= done_below, clean),
            "proved_knotted": frac(lambda r: r["proves"], knotted),
            "found_knotted": frac(lambda r: r["finds"], knotted)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+")
    ap.add_argument("--spreads", default="0.9,view", help="comma-separated: metres, or `view` (the policy's)")
    ap.add_argument("--limit", type=int, default=0, help="at most this many verifications (0: all)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    spreads = a.spreads.split(",")
    todo, skipped = [], 0
    for f in a.files:
        for seed, state, cmd in starts(f):
            if seed >= EVAL_SEED_START:
                skipped += 1
            else:
                todo.append((seed, state, cmd))
    if a.limit:
        todo = todo[: a.limit]
    if skipped:
        print(f"skipped {skipped} verifications of evaluation seeds (>= {EVAL_SEED_START:,}): tune on training seeds",
              file=sys.stderr)
    from tqdm import tqdm

    checker = Checker()
    rows = {s: [] for s in spreads}
    for seed, state, cmd in tqdm(todo, desc="verifications", file=sys.stderr):
        for s in spreads:
            rows[s].append({"seed": seed, "seq": state.seq, **checker.run(seed, state, cmd, s)})
    checker.camera.close()
    from orchestrator.policy import POLICIES

    table = {s: summary(r, POLICIES["sgtm2"].done_below) for s, r in rows.items()}
    if a.json:
        print(json.dumps({"table": table, "runs": rows}))
        return 0
    cols = list(next(iter(table.values())).keys()) if table else []
    print("| spread | " + " | ".join(cols) + " |\n|---|" + "---|" * len(cols))
    for s, t in table.items():
        print(f"| {s} | " + " | ".join(str(t[c]) for c in cols) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
