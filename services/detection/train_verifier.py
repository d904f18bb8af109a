"""`sgtm train verifier --data DIR [--val DIR]`: train the knot verifier on the detector's own
knot proposals, calibrate the knot score on held-out frames, save the weights the detection
service loads beside the detector's.

The detector (`--detector`, the shipped weights by default) proposes knot boxes on every
frame at a low raw score; a proposal is a knot when it overlaps a true knot at IoU 0.5.
Augmentations: the eight flips and quarter turns, a little shift and scale of the crop,
brightness and contrast.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from services.detection import model as detection_model
from services.detection import verifier
from services.vision.boxes import iou, suppress_overlaps
from services.nets.datasets import at_scale
from services.detection.train import (MATCH_IOU, check_precision, isotonic, load_split, lowest_raw_at_precision, read_frame,
                                      with_step_at)
from services.nets import set_threads
from services.nets.training import cosine_with_warmup, split_held_out
from services.nets.training import step as train_step

JITTERS = 4  # crops stored per proposal, each at a random shift and scale


@dataclass
class Proposals:
    """The knot proposals of a set of frames: crops (N x JITTERS x C x S x S, float16), boxes,
    the detector's raw scores, whether a true knot is there (IoU 0.5), the frame each came
    from, and each frame's true knot boxes."""

    crops: np.ndarray
    boxes: np.ndarray
    raw: np.ndarray
    knot: np.ndarray
    frame: np.ndarray
    truth: list[list[tuple[float, float, float, float]]]


def propose(detector, samples: list[dict], rng: np.random.Generator, jitters: int, desc: str) -> Proposals:
    from tqdm import tqdm

    crops, boxes, raw, knot, frame, truth = [], [], [], [], [], []
    for i, s in enumerate(tqdm(samples, desc=desc, unit="frame", file=sys.stderr)):
        rgb, depth = read_frame(s)
        x, cands = detector.knot_proposals(rgb, depth)
        fill = verifier.table_values(x)
        truth.append([tuple(k["box"]) for k in s["knots"]])
        for box, r in cands:
            crops.append(np.stack([verifier.crop_of(x, box, fill, scale=1.0 if k == 0 else rng.uniform(0.9, 1.1),
                                             shift=(0.0, 0.0) if k == 0 else tuple(rng.uniform(-0.05, 0.05, 2)))
                                   for k in range(jitters)]).astype(np.float16))
            boxes.append(box)
            raw.append(r)
            knot.append(max((iou(box, t) for t in truth[-1]), default=0.0) >= MATCH_IOU)
            frame.append(i)
    shape = (0, jitters, 2, verifier.CROP, verifier.CROP)
    return Proposals(np.stack(crops) if crops else np.zeros(shape, np.float16), np.array(boxes, float).reshape(-1, 4),
                     np.array(raw, np.float32), np.array(knot, bool), np.array(frame, int), truth)


def kept_and_true(score: np.ndarray, p: Proposals, suppress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """What the detection service makes of scored proposals: which it keeps (suppress_overlaps
    in each frame, as with the verifier), and which of those are true: matched one to one to
    the frame's knots, best score first, as the detection eval does."""
    keep = np.zeros(len(score), bool)
    true = np.zeros(len(score), bool)
    for f, knots in enumerate(p.truth):
        idx = np.flatnonzero(p.frame == f)
        kept = idx[suppress_overlaps([tuple(b) for b in p.boxes[idx]], score[idx])] if suppress else idx
        keep[kept] = True
        used: set[int] = set()
        for i in kept[np.argsort(-score[kept], kind="stable")]:
            free = [(iou(tuple(p.boxes[i]), t), j) for j, t in enumerate(knots) if j not in used]
            q, j = max(free, default=(0.0, -1))
            if q >= MATCH_IOU:
                used.add(j)
                true[i] = True
    return keep, true


def at_threshold(score: np.ndarray, p: Proposals, threshold: float, suppress: bool = True) -> dict:
    """Knot precision and recall of the boxes the service would give at `threshold`."""
    keep, true = kept_and_true(score, p, suppress)
    given = keep & (score >= threshold)
    tp = int((given & true).sum())
    fp = int(given.sum()) - tp
    n = sum(len(t) for t in p.truth)
    return {"precision": tp / max(1, tp + fp), "recall": tp / max(1, n), "tp": tp, "fp": fp, "truth": n}


def augment(crops: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A batch of crops (B x C x S x S): a random flip and quarter turn, brightness and contrast."""
    out = []
    for c in crops:
        c = np.rot90(c, int(rng.integers(4)), axes=(1, 2))
        if rng.random() < 0.5:
            c = c[:, :, ::-1]
        c = c.copy()
        c[0] = c[0] * rng.uniform(0.7, 1.3) + rng.uniform(-0.4, 0.4)
        out.append(c)
    return np.stack(out)


@torch.inference_mode()
def probabilities(net: verifier.KnotVerifier, p: Proposals, batch: int = 256) -> np.ndarray:
    out = []
    for i in range(0, len(p.raw), batch):
        crops = torch.from_numpy(p.crops[i:i + batch, 0].astype(np.float32))
        out.append(torch.sigmoid(net(crops, torch.from_numpy(p.raw[i:i + batch]))).numpy())
    return np.concatenate(out).astype(np.float64) if out else np.zeros(0)


def train(data, val, detector_weights: Path, out: Path, steps: int, batch: int, lr: float, seed: int, threads: int,
          hold_out: tuple[int, ...] = (), calibrate_on: str = "generated", cumulative_at: float | None = None,
          log=print) -> dict:
    from services.detection.detector import Detector
    from tqdm import tqdm

    check_precision(cumulative_at)
    set_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train_s, val_s = split_held_out(load_split(data), load_split(val) if val else [], tuple(hold_out))
    cal_s = val_s if calibrate_on == "all" else [s for s in val_s if s.get("after") != "rollout"]
    if not train_s or not cal_s:
        raise FileNotFoundError(f"no frames to train on ({len(train_s)}) or to calibrate on ({len(cal_s)}, {calibrate_on})")
    detector = Detector(detector_weights, verifier=None)
    if detector.model.cfg.mm_per_px is not None:  # the frames at the detector's scale, as the service resamples them
        train_s, cal_s = at_scale(train_s, detector.model.cfg.mm_per_px), at_scale(cal_s, detector.model.cfg.mm_per_px)
    t0 = time.time()
    tr = propose(detector, train_s, rng, JITTERS, "proposals (training)")
    cal = propose(detector, cal_s, rng, 1, "proposals (calibration)")
    if not len(tr.raw) or not len(cal.raw):
        raise FileNotFoundError(f"the detector proposed no knot boxes to train on ({len(tr.raw)}) or to calibrate on ({len(cal.raw)})")
    net = verifier.KnotVerifier()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = cosine_with_warmup(opt, steps)
    # half of each batch from the non-knots: the errors that matter are theirs
    pos, neg = np.flatnonzero(tr.knot), np.flatnonzero(~tr.knot)
    if not len(pos) or not len(neg):  # a tiny set of one kind only: sample it as it is
        pos = neg = np.arange(len(tr.raw))
    bar = tqdm(range(steps), desc="train verifier", unit="step", file=sys.stderr)
    ema = None
    for _ in bar:
        idx = np.concatenate([rng.choice(pos, batch - batch // 2), rng.choice(neg, batch // 2)])
        crops = augment(tr.crops[idx, rng.integers(0, JITTERS, len(idx))].astype(np.float32), rng)
        net.train()
        logit = net(torch.from_numpy(crops), torch.from_numpy(tr.raw[idx]))
        loss = F.binary_cross_entropy_with_logits(logit, torch.from_numpy(tr.knot[idx].astype(np.float32)))
        ema = train_step(opt, sched, loss, ema)
        bar.set_postfix(loss=f"{ema:.3f}")
    net.eval()
    prob = probabilities(net, cal)
    keep, true = kept_and_true(prob, cal)
    calibration = isotonic(prob[keep], true[keep])
    step = lowest_raw_at_precision(prob[keep], true[keep], cumulative_at) if cumulative_at is not None else None
    if step is not None:  # as `sgtm train detection --cumulative-at`: the step to P where P of the boxes above are true
        calibration = with_step_at(calibration, step, cumulative_at)
    score = detection_model.Calibration({"knot": calibration})("knot", prob)
    before = detector.calib("knot", cal.raw)
    meta = {"detector": str(detector_weights), "height_ref": detector.model.cfg.height_ref,
            "mm_per_px": detector.model.cfg.mm_per_px,
            "train_frames": len(train_s), "calibration_frames": len(cal_s),
            "train_proposals": len(tr.raw), "train_non_knots": int((~tr.knot).sum()), "steps": steps, "batch": batch,
            "seed": seed, "seconds": round(time.time() - t0), "data": data, "val": val, "calibrated_on": calibrate_on,
            "cumulative_at": cumulative_at, "cumulative_step_at_probability": None if step is None else round(step, 6),
            "calibration_at_0.99": at_threshold(score, cal, 0.99),
            "calibration_at_0.99_detector_alone": at_threshold(before, cal, 0.99, suppress=False)}
    verifier.save(net, calibration, out, meta)
    log(json.dumps(meta, indent=2))
    return meta


def run(args: argparse.Namespace) -> int:
    try:
        train(args.data, args.val, Path(args.detector), Path(args.out), args.steps, args.batch, args.lr, args.seed,
              args.threads, args.hold_out, args.calibrate_on, args.cumulative_at)
    except (FileNotFoundError, ValueError) as e:
        print(f"sgtm train verifier: {e}", file=sys.stderr)
        return 2
    return 0
