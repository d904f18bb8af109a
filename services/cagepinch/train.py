"""`sgtm train cagepinch --data DIR`: train the three-member cage-pinch ensemble on knot crops
from `sgtm datagen` frames (labels: the world's oracle cage and pinch points), calibrate kappa
on held-out crops, save the weights the cagepinch service loads.

Augmentations as in the paper: rotation, flip, shear, and distractor cable segments drawn
into the crop.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from services.cagepinch import model as cagepinch_model
from services.nets.datasets import knot_boxes_of, load_split, read_frame, sample_mm_per_px, working_scale_of
from services.nets import frame_maps, set_threads
from services.nets.training import checkpoint_path, cosine_with_warmup, load_checkpoint, save_checkpoint, split_held_out
from services.nets.training import step as train_step

TARGET_SIGMA = 2.0  # crop pixels
TAIL_VERTICES = 10  # the incoming segment: this many centre-line vertices before the knot
GOOD_MM = 20.4  # a point this close to the oracle's counts as right (8 px of the 2.55 mm frames it was set in)


def tail_to_box(tail: np.ndarray, box) -> np.ndarray:
    """The incoming segment as a trace gives it: up to where it enters the knot's box (the
    tracer stops there), not on to the knot's first crossing."""
    x0, y0, x1, y1 = box
    inside = (tail[:, 0] >= x0) & (tail[:, 0] <= x1) & (tail[:, 1] >= y0) & (tail[:, 1] <= y1)
    i = int(np.argmax(inside)) if inside.any() else len(tail) - 1
    return tail[: max(i, 1) + 1]


def knot_examples(samples: list[dict], height_ref: str = "table", mm_per_px: float | None = None) -> list[dict]:
    """One example per knot that has an oracle: frame, box, incoming tail, target points, what
    its height channel is measured from (services.nets.HEIGHT_REFS) and its smallest crop (at
    the frames' scale `mm_per_px`, as the service crops)."""
    out = []
    for s in samples:
        cl = np.asarray(s["centerline"], float)
        for k in s["knots"]:
            if not k.get("oracle") or k.get("endpoint") is None or "arc" not in k:
                continue
            a0, a1 = k["arc"]
            if k["endpoint"] == 0:
                tail = cl[max(0, a0 - TAIL_VERTICES): a0 + 1]
            else:
                tail = cl[a1: a1 + TAIL_VERTICES + 1][::-1]
            out.append({"sample": s, "box": k["box"], "tail": tail_to_box(tail, k["box"]), "cage": k["cage_px"],
                        "pinch": k["pinch_px"], "height_ref": height_ref,
                        "min_crop": cagepinch_model.min_crop_px(mm_per_px)})
    return out


def gaussian(p, size=cagepinch_model.CROP, sigma=TARGET_SIGMA) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    return np.exp(-((xs - p[0]) ** 2 + (ys - p[1]) ** 2) / (2 * sigma**2)).astype(np.float32)


def _window(ex: dict):
    """The frame's maps around the knot, read once and kept (a crop and its jitter fit)."""
    if "_win" not in ex:
        rgb, depth = read_frame(ex["sample"])
        grey, height = frame_maps(rgb, depth, ex["height_ref"])
        g = cagepinch_model.crop_geometry(ex["box"], min_size=ex["min_crop"])
        m = 0.6 * g.size
        h, w = grey.shape
        x0, y0 = int(max(0, g.x0 - m)), int(max(0, g.y0 - m))
        x1, y1 = int(min(w, g.x0 + g.size + m)), int(min(h, g.y0 + g.size + m))
        ex["_win"] = (grey[y0:y1, x0:x1].copy(), height[y0:y1, x0:x1].copy(), (float(x0), float(y0)))
    return ex["_win"]


def example_tensors(ex: dict, rng: np.random.Generator | None):
    grey, height, origin = _window(ex)
    g = cagepinch_model.crop_geometry(ex["box"], min_size=ex["min_crop"])
    if rng is not None:  # jitter the crop itself: the detector's boxes are not exact
        j = g.size * 0.08
        g = cagepinch_model.CropGeometry(g.x0 + rng.uniform(-j, j), g.y0 + rng.uniform(-j, j), g.size * rng.uniform(0.9, 1.15))
    x = cagepinch_model.crop_from_maps(grey, height, g, ex["tail"], origin)
    cage, pinch = g.to_crop(ex["cage"]), g.to_crop(ex["pinch"])
    if rng is not None:
        x, cage, pinch = augment(x, cage, pinch, rng)
    y = np.stack([gaussian(cage), gaussian(pinch)])
    return x, y, cage, pinch, g


def augment(x: np.ndarray, cage: np.ndarray, pinch: np.ndarray, rng: np.random.Generator):
    n = cagepinch_model.CROP
    ang = rng.uniform(-180, 180)
    sh = rng.uniform(-0.15, 0.15)
    A = cv2.getRotationMatrix2D((n / 2, n / 2), ang, 1.0)
    A = np.vstack([A, [0, 0, 1]]) @ np.array([[1, sh, -sh * n / 2], [0, 1, 0], [0, 0, 1]])
    if rng.random() < 0.5:
        A = np.array([[-1, 0, n - 1], [0, 1, 0], [0, 0, 1]]) @ A
    out = np.stack([cv2.warpAffine(c, A[:2], (n, n), flags=cv2.INTER_LINEAR, borderValue=float(np.median(c))) for c in x])
    tp = lambda p: (A @ np.r_[p, 1.0])[:2]  # noqa: E731
    cage, pinch = tp(cage), tp(pinch)
    # distractor cable segments, kept off the two labelled points
    for _ in range(int(rng.integers(0, 3))):
        pts = np.cumsum(rng.normal(0, 6, (12, 2)), 0) + rng.uniform(0, n, 2)
        if min(np.linalg.norm(pts - cage, axis=1).min(), np.linalg.norm(pts - pinch, axis=1).min()) < 8:
            continue
        canvas = np.zeros((n, n), np.float32)
        cv2.polylines(canvas, [np.round(pts).astype(np.int32)], False, 1.0, 1, cv2.LINE_AA)
        out[0] = np.maximum(out[0], canvas * out[0].max())
        out[1] = np.maximum(out[1], canvas * 0.15)
    out[0] = out[0] * rng.uniform(0.8, 1.2) + rng.uniform(-0.3, 0.3)
    return out.astype(np.float32), cage, pinch


def predict(ens: cagepinch_model.Ensemble, ex: dict, members: int | None = None):
    x, _, cage, pinch, g = example_tensors(ex, None)
    o = ens(x, members)
    return o, g


def errors_px(ens: cagepinch_model.Ensemble, exs: list[dict], members: int | None = None) -> list[tuple[float, float, float]]:
    """(cage error, pinch error, score) per example, in frame pixels."""
    out = []
    for ex in exs:
        o, g = predict(ens, ex, members)
        ce = float(np.linalg.norm(g.to_frame(o.cage) - ex["cage"]))
        pe = float(np.linalg.norm(g.to_frame(o.pinch) - ex["pinch"]))
        out.append((ce, pe, o.cage_score * o.pinch_score))
    return out


def calibrate_kappa(errs, mm_per_px: float, target: float = 0.9) -> float:
    """The smallest kappa at which the certain predictions are right (both points within
    GOOD_MM) at least `target` of the time on held-out crops; 1.0 if none is."""
    good = np.array([max(c, p) <= GOOD_MM / mm_per_px for c, p, _ in errs])
    score = np.array([s for _, _, s in errs])
    for kappa in np.linspace(0.0, 0.99, 100):
        sel = score >= kappa
        if sel.sum() >= 5 and good[sel].mean() >= target:
            return float(round(kappa, 2))
    return 1.0


def train_member(exs, steps: int, batch: int, lr: float, seed: int, label: str,
                 start: cagepinch_model.CagePinchFCN | None = None) -> cagepinch_model.CagePinchFCN:
    """One member, from scratch or on from `start` (trained further in place)."""
    from tqdm import tqdm

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = start if start is not None else cagepinch_model.CagePinchFCN()
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = cosine_with_warmup(opt, steps)
    bar = tqdm(range(steps), desc=f"train cagepinch {label}", unit="step", file=sys.stderr)
    ema = None
    for _ in bar:
        xs, ys = zip(*[example_tensors(exs[i], rng)[:2] for i in rng.integers(0, len(exs), batch)])
        x, y = torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))
        net.train()
        logits = net(x)
        # positives are rare: weight the Gaussian targets up
        loss = F.binary_cross_entropy_with_logits(logits, y, pos_weight=torch.tensor(50.0))
        ema = train_step(opt, sched, loss, ema)
        bar.set_postfix(loss=f"{ema:.4f}")
    net.eval()
    return net


def train(data: str | list[str], val: str | list[str] | None, out: Path, steps: int, batch: int, lr: float, seed: int,
          members: int, threads: int, hold_out: tuple[int, ...] = (), height_ref: str = "table",
          init: str | None = None, resume: bool = False) -> dict:
    """Train the ensemble's members one after the other (each from `init`'s member of the same
    index when given) and save it to `out`. Each finished member is kept in a checkpoint beside
    `out`; `resume` goes on from the first unfinished one."""
    set_threads(threads)
    t0 = time.time()
    tr, va = split_held_out(load_split(data), load_split(val) if val else [], tuple(hold_out))
    knot_boxes = knot_boxes_of(tr + va)  # the crops are round the knot boxes: the detector's kind at run time
    mm = working_scale_of(tr)  # None: frames of the first camera, as rendered
    tr_ex, va_ex = knot_examples(tr, height_ref, mm), knot_examples(va, height_ref, mm)
    if not tr_ex:
        raise FileNotFoundError(f"{data}: no knots with oracle points to train on")
    starts = [None] * members
    if init:
        given = cagepinch_model.load(Path(init), trainable=True)
        if len(given.members) < members or given.height_ref != height_ref:
            raise ValueError(f"--init {init}: {len(given.members)} member(s) on height reference {given.height_ref!r}; "
                             f"this run wants {members} on {height_ref!r}")
        starts = given.members[:members]
    signature = {"data": data, "val": val, "steps": steps, "batch": batch, "lr": lr, "seed": seed, "members": members,
                 "hold_out": list(hold_out), "height_ref": height_ref, "init": init}
    ck = load_checkpoint(out, signature) if resume else None
    nets = []
    for sd in (ck or {}).get("members", []):
        net = cagepinch_model.CagePinchFCN()
        net.load_state_dict(sd)
        nets.append(net.eval())
    if nets:
        print(f"train cagepinch: resumed with {len(nets)} of {members} member(s) done, from {checkpoint_path(out)}", file=sys.stderr)
    for i in range(len(nets), members):
        nets.append(train_member(tr_ex, steps, batch, lr, seed + 1000 * i, f"{i + 1}/{members}", starts[i]))
        if i + 1 < members:
            save_checkpoint(out, i + 1, signature=signature, members=[n.state_dict() for n in nets])
    ens = cagepinch_model.Ensemble(nets, cagepinch_model.PAPER_KAPPA, height_ref=height_ref, mm_per_px=mm)
    errs = errors_px(ens, va_ex) if va_ex else []
    kappa_cal = calibrate_kappa(errs, sample_mm_per_px(va[0]) if va else 2.55) if errs else cagepinch_model.PAPER_KAPPA
    meta = {"train_knots": len(tr_ex), "val_knots": len(va_ex), "steps": steps, "batch": batch, "seed": seed, "init": init,
            "members": members, "seconds": round(time.time() - t0), "kappa_paper": cagepinch_model.PAPER_KAPPA, "kappa_calibrated": kappa_cal,
            "val_cage_px_median": float(np.median([e[0] for e in errs])) if errs else None,
            "val_pinch_px_median": float(np.median([e[1] for e in errs])) if errs else None, "height_ref": height_ref,
            "mm_per_px": mm, "knot_boxes": knot_boxes}
    cagepinch_model.save(nets, out, cagepinch_model.PAPER_KAPPA, meta, height_ref, mm)
    checkpoint_path(out).unlink(missing_ok=True)
    print(json.dumps(meta, indent=2))
    return meta


def run(args: argparse.Namespace) -> int:
    try:
        train(args.data, args.val, Path(args.out), args.steps, args.batch, args.lr, args.seed, args.members, args.threads,
              args.hold_out, args.height_ref, args.init, args.resume)
    except (FileNotFoundError, ValueError) as e:
        print(f"sgtm train cagepinch: {e}", file=sys.stderr)
        return 2
    return 0
