"""How sure is DONE? The verification views of recorded rollouts against the world's truth.

    python bench/verify_views.py DIR/recordings/*.mcap [--json]

For every incremental Reidemeister move in the recordings (the policy's verification), the
highest calibrated knot score of each view, their combination P(knot) = 1 - prod(1 - p_i),
and the ground-truth knot count at the time. Prints, for candidate `done_below` settings, how
often DONE would be said over a knotted cable (false termination) and how often it would be
withheld from an untangled one. Tune on `sgtm bench --calibration` rollouts (training seeds),
never on evaluation seeds.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from schemas.messages import AnyMessage  # noqa: E402


def verifications(path: str) -> list[dict]:
    out, views, truth, active = [], [], None, False
    for r in Recording(path):
        p = keys.parse(r.key)
        if p is None:
            continue
        x = codec.decode(r.data, AnyMessage)
        if isinstance(x, m.GroundTruth):
            truth = x
        elif isinstance(x, m.PolicyDecision):
            if x.branch == "no-knot:incremental-reidemeister":
                active, views = True, []
            elif active and x.branch.startswith("no-knot:"):
                out.append({"views": views, "knots": truth.knots if truth else None, "branch": x.branch})
                active = False
        elif active and isinstance(x, m.DetectResult):
            views.append(max((b.score for b in x.boxes if b.cls == "knot"), default=0.0))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    vs = [v for f in a.files for v in verifications(f) if len(v["views"]) > 1]
    for v in vs:
        v["p_knot"] = 1.0 - float(np.prod([1.0 - s for s in v["views"]]))
    knotted = [v for v in vs if v["knots"]]
    clean = [v for v in vs if v["knots"] == 0]
    rows = []
    for thr in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        rows.append({"done_below": thr,
                     "false_done": sum(v["p_knot"] < thr for v in knotted), "knotted": len(knotted),
                     "withheld": sum(v["p_knot"] >= thr for v in clean), "untangled": len(clean)})
    if a.json:
        print(json.dumps({"verifications": vs, "table": rows}))
        return 0
    print(f"{len(vs)} verifications: {len(knotted)} over a knotted cable, {len(clean)} over an untangled one")
    print("| done_below | DONE over knots (false termination) | DONE withheld from untangled |\n|---|---|---|")
    for r in rows:
        print(f"| {r['done_below']} | {r['false_done']}/{r['knotted']} | {r['withheld']}/{r['untangled']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
