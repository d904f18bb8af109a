"""`python -m services.detection`: endpoints and knots as scored boxes from one RGB-D frame.

Scores are calibrated probabilities (see services/detection/model.py); boxes below the
operating threshold (the paper's 0.99, `--threshold`) are dropped, and so are knot boxes
that a simple loop of cable fills and the weaker of two boxes on one knot
(services/detection/knotfilter.py). With `--verifier`, a
knot box's score is the knot verifier's (services/detection/verifier.py), a second network
that looks at the box alone; off by default (docs/perception.md).

The reply also lists the possible knots: knot boxes scored below the threshold down to
`--possible-floor` (0.3; 1 turns them off), kept as the others are (one per knot, no simple
loop). The policy does not act on them, but a knot trace that passes through one is uncertain
(services/tracing/tracer.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.bus import run_service
from services.bus.frames import FrameCache
from services.detection import model as detection_model
from services.detection import verifier
from services.detection.detector import OPERATING_THRESHOLD, POSSIBLE_KNOT_FLOOR, Detector
from services.nets import set_threads


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", default=str(detection_model.WEIGHTS))
    p.add_argument("--threshold", type=float, default=OPERATING_THRESHOLD, help="calibrated score threshold (the paper's 0.99)")
    p.add_argument("--no-loop-filter", action="store_true", help="keep knot boxes that a simple loop fills")
    p.add_argument("--possible-floor", type=float, default=POSSIBLE_KNOT_FLOOR, metavar="SCORE",
                   help="knot boxes from this score up to the threshold are replied as possible knots, "
                        "and a knot trace through one is uncertain (default 0.3, chosen on held-out frames; 1: none)")
    p.add_argument("--verifier", nargs="?", const=str(verifier.WEIGHTS), default=None, metavar="WEIGHTS",
                   help="score knot boxes by the knot verifier (`sgtm train verifier`; without WEIGHTS the shipped "
                        "ones); by default the detector's calibration scores them")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default $SGTM_TORCH_THREADS or 1)")


def make_handler(args, bus):
    set_threads(args.threads)
    try:
        det = Detector(Path(args.weights), args.threshold, not args.no_loop_filter,
                       Path(args.verifier) if args.verifier else None, args.possible_floor)
    except FileNotFoundError as e:
        raise SystemExit(f"detection: {e}")
    det.frames = FrameCache(bus)
    return det


def main(argv: list[str] | None = None) -> int:
    return run_service("detection", make_handler, description=__doc__, add_args=add_args, argv=argv)
