"""`sgtm train detection|verifier|cagepinch`: the trainers' options. The trainers live beside
their networks (services/detection/train.py, train_verifier.py, services/cagepinch/train.py)
and are imported only when a training runs, so the command line starts without torch."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from services.vision.table import HEIGHT_REFS


def shipped(service: str, name: str) -> str:
    """The path of a service's shipped weights, found without importing the service."""
    spec = importlib.util.find_spec(f"services.{service}")
    return str(Path(spec.submodule_search_locations[0]) / "weights" / name)


def add_common_args(p: argparse.ArgumentParser, weights: str, steps: int, batch: int) -> None:
    p.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="training frames: one or more `sgtm datagen` folders")
    p.add_argument("--val", default=None, nargs="+", metavar="DIR",
                   help="held-out frames (default: every tenth world seed of --data)")
    p.add_argument("--hold-out", type=int, nargs="+", default=(), metavar="SEED",
                   help="world seeds held out besides every tenth (e.g. one of a few rollout seeds)")
    p.add_argument("--out", default=weights, help="where to write the weights")
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--batch", type=int, default=batch)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (more only on an idle machine: busy OpenMP threads on shared cores slow each other many times over)")


RESUME_HELP = "go on from the checkpoint an interrupted run with the same options left beside --out"


def add_detection(p: argparse.ArgumentParser) -> None:
    add_common_args(p, shipped("detection", "detector.safetensors"), steps=3000, batch=8)
    p.add_argument("--resume", action="store_true", help=RESUME_HELP)
    p.add_argument("--crop", type=int, default=256, help="training crop side (the network is fully convolutional)")
    p.add_argument("--init", default=None, help="continue training from these weights (with --steps 0: calibrate them again)")
    p.add_argument("--calibrate-on", choices=("all", "generated"), default="all",
                   help="held-out frames the scores are calibrated on: all, or only generated states "
                        "(initial and after random primitives, not those of recorded rollouts)")
    p.add_argument("--calibrate-kept", action="store_true",
                   help="calibrate the knot scores on the boxes the service keeps (one per knot, no simple loops), not on "
                        "every peak (docs/perception.md)")
    p.add_argument("--cumulative-at", type=float, default=None, metavar="P",
                   help="move the knot score's calibrated step to P down to the lowest raw score of a true kept box at "
                        "which P of the kept boxes at or above it are true on the held-out frames (what the 0.99 "
                        "threshold means; isotonic alone steps where the local rate reaches P); below it the curve is kept")
    p.add_argument("--cumulative-classes", default="knot", metavar="CLS[,CLS]",
                   help="the classes --cumulative-at moves (default knot; the PhoXi's weights: knot,endpoint)")
    p.add_argument("--add-stage", type=int, default=0, metavar="WIDTH",
                   help="grow the --init network by one stage of WIDTH channels at twice its deepest stride before "
                        "training (its lateral starts at zero: the same answers until trained; the shipped weights "
                        "were grown from three stages to four so)")
    p.add_argument("--add-blocks", type=int, nargs="+", default=(), metavar="STRIDE",
                   help="deepen the --init network by one residual block at the end of the stage at each STRIDE "
                        "(4, 8, 16, 32; a stride may be given twice); a new block starts as the identity")
    p.add_argument("--height-ref", choices=HEIGHT_REFS, default=None,
                   help="what the input's height channel is measured from (default: the --init weights' own, "
                        "'table' for fresh weights; see services.nets.HEIGHT_REFS): 'table' with --init weights of "
                        "'median' trains them on to the table's height")
    p.add_argument("--mm-per-px", type=float, default=None, metavar="MM",
                   help="the scale the detector works at, coarser than the frames' (default: the frames' own, "
                        "services/vision/scale.py's 1.5 mm); the frames are resampled to it, as the service "
                        "resamples its requests to the scale the weights record (the shipped detector: 2.55)")


def add_verifier(p: argparse.ArgumentParser) -> None:
    add_common_args(p, shipped("detection", "knot_verifier.safetensors"), steps=3000, batch=64)
    p.add_argument("--detector", default=shipped("detection", "detector.safetensors"), help="the detector whose knot proposals are verified")
    p.add_argument("--calibrate-on", choices=("all", "generated"), default="generated",
                   help="held-out frames the knot score is calibrated on: all, or only generated states "
                        "(initial and after random primitives, not those of recorded rollouts)")
    p.add_argument("--cumulative-at", type=float, default=None, metavar="P",
                   help="move the knot score's calibrated step to P down to the lowest verifier probability of a true "
                        "kept box at which P of the kept boxes at or above it are true on the held-out frames (as "
                        "`sgtm train detection --cumulative-at`)")


def add_cagepinch(p: argparse.ArgumentParser) -> None:
    add_common_args(p, shipped("cagepinch", "cagepinch.safetensors"), steps=2000, batch=16)
    p.add_argument("--resume", action="store_true", help=RESUME_HELP + " (members finished before the interruption)")
    p.add_argument("--init", default=None, help="start each member from these weights' member (as many members as they have)")
    p.add_argument("--members", type=int, default=3, help="ensemble members (different initialisations)")
    p.add_argument("--height-ref", choices=HEIGHT_REFS, default="table",
                   help="what the crop's height channel is measured from (see services.nets.HEIGHT_REFS; the shipped "
                        "weights were trained on 'median')")


def add_parser(sub) -> None:
    pt = sub.add_parser("train", help="train the perception networks on sgtm datagen frames")
    ts = pt.add_subparsers(dest="train_what", required=True)
    add_detection(ts.add_parser("detection", help="the endpoint and knot detector"))
    add_verifier(ts.add_parser("verifier", help="the knot verifier: a second look at each knot box"))
    add_cagepinch(ts.add_parser("cagepinch", help="the cage-pinch ensemble"))


def run(args: argparse.Namespace) -> int:
    if args.train_what == "detection":
        from services.detection import train
    elif args.train_what == "verifier":
        from services.detection import train_verifier as train
    else:
        from services.cagepinch import train
    return train.run(args)
