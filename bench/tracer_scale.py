"""The tracer at the working scale: how often its certainty is right on the PhoXi's frames
(1032 x 772, resampled to 1.5 mm per pixel by the tracing service) against the earlier camera's
640 x 480 frames (2.55 mm per pixel, as they come), on the same held-out states.

    MUJOCO_GL=egl python bench/tracer_scale.py [--states 30] [--first-seed 1000000]

The tracer alone is judged: every trace starts at a true endpoint and is given true boxes
(services/world/truth.py), as the policy gives it the detector's. Two modes:
- whole cable ("cable"), from endpoint 0 to endpoint 1's box, as the policy's DONE check
  traces it: right when the best path is the cable's length (within LENGTH_TOLERANCE of
  `cable_length_m`, as orchestrator/traced_topology.py accepts a path) and ends in the box;
- to the first knot ("knot"), from each endpoint toward the true knot boxes: right when it
  stops in the knot first from that endpoint along the cable.
States: world seeds from --first-seed, tiers 0, 1, 2, 3 in turn (tier 0 has no knot, so its
whole-cable traces should be certain and right). Figures are counts over the states.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path


os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from sgtm.datagen import ENDPOINT_BOX_MM  # noqa: E402  (the endpoint boxes the detector learns)
from sgtm.seeds import EVAL_SEED_START  # noqa: E402


def _inside(uv, box, pad: float = 1.0) -> bool:
    return box[0] - pad <= uv[0] <= box[2] + pad and box[1] - pad <= uv[1] <= box[3] + pad


def traces_of(frame, gt) -> dict:
    """Both modes' results on one frame: lists of (certain, right, length_m)."""
    from orchestrator.config import PolicyConfig
    from orchestrator.pixels import px_per_mm
    from orchestrator.traced_topology import LENGTH_TOLERANCE
    from schemas import messages as m
    from services.tracing.service import trace
    from services.tracing.tracer import Tracer

    tracer, L = Tracer(), PolicyConfig().cable_length_m
    h = ENDPOINT_BOX_MM * px_per_mm(frame) / 2
    ends = [tuple(p) for p in gt.endpoints_px]
    out = {"cable": [], "knot": []}
    if all(gt.endpoints_visible):
        (u, v) = ends[1]
        box = (u - h, v - h, u + h, v + h)
        r = trace(tracer, m.TraceRequest(id="b", frame=frame, start=ends[0], mode="cable",
                                         targets=[m.Box(cls="endpoint", box=box, score=1.0)]))
        right = bool(r.paths) and abs(r.length_m - L) <= LENGTH_TOLERANCE * L and _inside(r.paths[r.best][-1], box)
        out["cable"].append((r.status == "TRACE_CERTAIN", right, r.length_m))
    knots = [m.Box(cls="knot", box=tuple(k.box_px), score=1.0) for k in gt.knot_list]
    if knots:
        for e in (0, 1):
            if not gt.endpoints_visible[e]:
                continue
            first = min(range(len(knots)), key=lambda i: gt.knot_list[i].arc[0]) if e == 0 else \
                max(range(len(knots)), key=lambda i: gt.knot_list[i].arc[1])
            r = trace(tracer, m.TraceRequest(id="b", frame=frame, start=ends[e], mode="knot", targets=knots))
            out["knot"].append((r.status == "TRACE_CERTAIN", r.target == first, r.length_m))
    return out


def run(camera: str, states: int, first_seed: int) -> dict:
    from services.sensing.frames import frame_message
    from services.world import truth
    from services.world.camera import Camera
    from services.world.world import World

    w = World()
    cam = Camera(w, kind=camera)
    got = {"cable": [], "knot": []}
    for i in range(states):
        seed = first_seed + i
        w.reset(i % 4, seed)
        cam.use_rig(seed)
        P = w.cable_points()
        gt = truth.ground_truth(P, project=cam.project, image_size=(cam.width, cam.height))
        f = cam.render(seed=seed, world_seed=seed)
        for k, v in traces_of(frame_message(i, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "bench"), gt).items():
            got[k] += v
        print(f"  {camera}: {i + 1}/{states}", file=sys.stderr, end="\r")
    cam.close()
    print(file=sys.stderr)
    return got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=EVAL_SEED_START)
    a = ap.parse_args()
    if a.first_seed < EVAL_SEED_START:
        ap.error(f"benchmarks use held-out world seeds (>= {EVAL_SEED_START:,})")
    print(f"| camera ({a.states} states from seed {a.first_seed}) | mode | traces | certain | certain and right | "
          "certain but wrong (lengths, m) | uncertain lengths (median, m) |")
    print("|---|---|---|---|---|---|---|")
    for camera, label in (("legacy", "earlier camera, 640x480, 2.55 mm/px"), ("phoxi", "PhoXi 1032x772, traced at 1.5 mm/px")):
        got = run(camera, a.states, a.first_seed)
        for mode in ("cable", "knot"):
            t = got[mode]
            cert = [x for x in t if x[0]]
            wrong = [f"{x[2]:.2f}" for x in cert if not x[1]]
            unc = [x[2] for x in t if not x[0]]
            print(f"| {label} | {mode} | {len(t)} | {len(cert)} | {sum(x[1] for x in cert)} | "
                  f"{', '.join(wrong) or '-'} | {statistics.median(unc):.2f} |" if unc else
                  f"| {label} | {mode} | {len(t)} | {len(cert)} | {sum(x[1] for x in cert)} | {', '.join(wrong) or '-'} | - |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
