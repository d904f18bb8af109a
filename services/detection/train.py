"""`sgtm train detection --data DIR [--val DIR]`: train the endpoint and knot detector on
frames from `sgtm datagen`, calibrate its scores on held-out frames, save the weights the
detection service loads.

Augmentations as in the paper: flip, rotation, scale, shear, brightness, contrast,
saturation. Training runs on random crops (the network is fully convolutional) so that a CPU
manages it; evaluation and calibration run on whole frames.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from services.detection import model as detection_model
from services.vision.boxes import iou
from services.detection.knotfilter import kept_knots
from services.nets import HEIGHT_REFS, set_threads
from services.nets.datasets import at_scale, knot_boxes_of, load_split, read_frame, sample_mm_per_px, working_scale_of
from services.nets.training import (CHECKPOINT_EVERY, checkpoint_path, cosine_with_warmup, load_checkpoint,
                                    save_checkpoint, split_held_out)
from services.nets.training import step as train_step

MATCH_MM = 25.5  # an endpoint box is right when its centre is this close (10 px of the 2.55 mm frames it was set in)
MATCH_IOU = 0.5  # a knot box is right at this IoU


# --- data -----------------------------------------------------------------------------------


def targets_of(s: dict) -> list[tuple[int, tuple[float, float, float, float]]]:
    """(class index, box) of a frame's labels: visible endpoints and knots."""
    t = [(0, tuple(e["box"])) for e in s["endpoints"] if e["visible"]]
    return t + [(1, tuple(k["box"])) for k in s["knots"]]


def augment(rgb, depth, boxes, rng: np.random.Generator, size: tuple[int, int]):
    """Random affine (flip, rotation, scale, shear) into a `size` crop, and photometric jitter."""
    h, w = depth.shape
    ch, cw = size
    ang = rng.uniform(-180, 180) if rng.random() < 0.5 else rng.uniform(-15, 15)
    sc = rng.uniform(0.8, 1.25)
    sh = rng.uniform(-0.15, 0.15)
    # centre the crop on a random object half of the time, else anywhere
    if boxes and rng.random() < 0.7:
        b = boxes[int(rng.integers(len(boxes)))][1]
        cx, cy = (b[0] + b[2]) / 2 + rng.uniform(-60, 60), (b[1] + b[3]) / 2 + rng.uniform(-60, 60)
    else:
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    A = cv2.getRotationMatrix2D((cx, cy), ang, sc)
    A = np.vstack([A, [0, 0, 1]])
    S = np.array([[1, sh, -sh * cy], [0, 1, 0], [0, 0, 1]])
    T = np.array([[1, 0, cw / 2 - cx], [0, 1, ch / 2 - cy], [0, 0, 1]])
    M = T @ S @ A
    if rng.random() < 0.5:
        M = np.array([[-1, 0, cw - 1], [0, 1, 0], [0, 0, 1]]) @ M
    if rng.random() < 0.5:
        M = np.array([[1, 0, 0], [0, -1, ch - 1], [0, 0, 1]]) @ M
    border = tuple(int(x) for x in np.median(rgb.reshape(-1, 3), 0))
    rgb2 = cv2.warpAffine(rgb, M[:2], (cw, ch), flags=cv2.INTER_LINEAR, borderValue=border)
    dep2 = cv2.warpAffine(depth, M[:2], (cw, ch), flags=cv2.INTER_NEAREST, borderValue=float(np.median(depth)))
    # photometric: brightness, contrast, saturation
    f = rgb2.astype(np.float32)
    grey = f.mean(2, keepdims=True)
    f = grey + (f - grey) * rng.uniform(0.5, 1.5)
    f = (f - f.mean()) * rng.uniform(0.7, 1.3) + f.mean() + rng.uniform(-25, 25)
    rgb2 = np.clip(f, 0, 255).astype(np.uint8)
    out = []
    for cls, (x0, y0, x1, y1) in boxes:
        if cls == 0:  # endpoints keep their fixed box size around the moved centre
            c = M @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.0])
            hw = (x1 - x0) / 2
            nb = (c[0] - hw, c[1] - hw, c[0] + hw, c[1] + hw)
        else:
            corners = np.array([[x0, y0, 1], [x1, y0, 1], [x0, y1, 1], [x1, y1, 1]], float) @ M.T
            # a rotated box's axis-aligned hull overstates it: shrink toward the rotated size
            lo, hi = corners[:, :2].min(0), corners[:, :2].max(0)
            c = (lo + hi) / 2
            half = (hi - lo) / 2 / (abs(math.cos(math.radians(ang))) + abs(math.sin(math.radians(ang)))) ** 0.5
            nb = (c[0] - half[0], c[1] - half[1], c[0] + half[0], c[1] + half[1])
        cu, cv_ = (nb[0] + nb[2]) / 2, (nb[1] + nb[3]) / 2
        if 0 <= cu < cw and 0 <= cv_ < ch:
            out.append((cls, nb))
    return rgb2, dep2, out


def heat_targets(boxes, h: int, w: int) -> dict[str, np.ndarray]:
    """CenterNet targets at stride 4: Gaussian peaks, sizes and offsets at the centres."""
    H, W = h // detection_model.STRIDE, w // detection_model.STRIDE
    heat = np.zeros((len(detection_model.CLASSES), H, W), np.float32)
    size = np.zeros((2, H, W), np.float32)
    off = np.zeros((2, H, W), np.float32)
    mask = np.zeros((H, W), np.float32)
    ys, xs = np.mgrid[0:H, 0:W]
    for cls, (x0, y0, x1, y1) in boxes:
        bw, bh = max(x1 - x0, 2.0), max(y1 - y0, 2.0)
        cu, cv_ = ((x0 + x1) / 2 + 0.5) / detection_model.STRIDE - 0.5, ((y0 + y1) / 2 + 0.5) / detection_model.STRIDE - 0.5
        iu, iv = int(round(cu)), int(round(cv_))
        if not (0 <= iu < W and 0 <= iv < H):
            continue
        sigma = max(0.8, min(bw, bh) / detection_model.STRIDE / 6)
        g = np.exp(-((xs - iu) ** 2 + (ys - iv) ** 2) / (2 * sigma**2))
        heat[cls] = np.maximum(heat[cls], g)
        size[:, iv, iu] = np.log([bw, bh])
        off[:, iv, iu] = (cu - iu, cv_ - iv)
        mask[iv, iu] = 1.0
    return {"heat": heat, "size": size, "offset": off, "mask": mask}


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.eq(1).float()
    neg = 1 - pos
    pl = -torch.log(p) * (1 - p) ** 2 * pos
    nl = -torch.log(1 - p) * p**2 * (1 - target) ** 4 * neg
    return (pl.sum() + nl.sum()) / pos.sum().clamp(min=1)


def batch_loss(model, batch) -> torch.Tensor:
    x, tg = batch
    out = model(x)
    m = tg["mask"].unsqueeze(1)
    l_heat = focal_loss(out["heat"], tg["heat"])
    l_size = (F.l1_loss(out["size"], tg["size"], reduction="none") * m).sum() / m.sum().clamp(min=1)
    l_off = (F.l1_loss(out["offset"], tg["offset"], reduction="none") * m).sum() / m.sum().clamp(min=1)
    return l_heat + 0.1 * l_size + l_off


def make_batch(samples, rng, crop: tuple[int, int], height_ref: str):
    xs, tgs = [], []
    for s in samples:
        rgb, depth = read_frame(s)
        rgb, depth, boxes = augment(rgb, depth, targets_of(s), rng, crop)
        xs.append(detection_model.frame_input(rgb, depth, height_ref))
        tgs.append(heat_targets(boxes, *crop))
    x = torch.from_numpy(np.stack(xs))
    tg = {k: torch.from_numpy(np.stack([t[k] for t in tgs])) for k in tgs[0]}
    return x, tg


# --- evaluation and calibration -------------------------------------------------------------


def match(pred, truth, cls: str, mm_per_px: float | None = None) -> tuple[list[bool], int]:
    """Greedy matching of predictions (best first) to the frame's true boxes of one class
    (endpoints by distance, at the frame's `mm_per_px`; knots by IoU). Returns whether each
    prediction is true, and how many true boxes were found."""
    tb = [b for c, b in truth if detection_model.CLASSES[c] == cls]
    used = [False] * len(tb)
    flags = []
    for _, box, _ in sorted([p for p in pred if p[0] == cls], key=lambda p: -p[2]):
        best, bi = -1.0, -1
        for i, t in enumerate(tb):
            if used[i]:
                continue
            if cls == "endpoint":
                d = math.dist(((box[0] + box[2]) / 2, (box[1] + box[3]) / 2), ((t[0] + t[2]) / 2, (t[1] + t[3]) / 2))
                r = MATCH_MM / mm_per_px
                q = 1.0 - d / r if d <= r else -1.0
            else:
                q = iou(box, t) if iou(box, t) >= MATCH_IOU else -1.0
            if q > best:
                best, bi = q, i
        if bi >= 0:
            used[bi] = True
        flags.append(bi >= 0)
    return flags, sum(used)


def isotonic(raw: np.ndarray, y: np.ndarray) -> list[tuple[float, float]]:
    """Pool-adjacent-violators fit of P(true | raw score), as (raw, p) knots for np.interp."""
    order = np.argsort(raw)
    r, t = raw[order], y[order].astype(float)
    blocks = [[t[i], 1.0, r[i], r[i]] for i in range(len(r))]  # sum, count, lo, hi
    merged: list[list[float]] = []
    for b in blocks:
        merged.append(b)
        while len(merged) > 1 and merged[-2][0] / merged[-2][1] > merged[-1][0] / merged[-1][1]:
            s, c, lo, _ = merged.pop(-2)
            merged[-1] = [merged[-1][0] + s, merged[-1][1] + c, lo, merged[-1][3]]
    pts = []
    for s, c, lo, hi in merged:
        pts += [(float(lo), s / c), (float(hi), s / c)]
    return [(0.0, 0.0)] + pts + [(1.0, pts[-1][1])] if pts else []


@torch.inference_mode()
def predict_raw(model, samples) -> list[list]:
    """The raw-scored peaks of each frame."""
    identity = detection_model.Calibration()
    out = []
    for s in samples:
        rgb, depth = read_frame(s)
        x = torch.from_numpy(detection_model.frame_input(rgb, depth, model.cfg.height_ref))[None]
        out.append(detection_model.decode(model(x), identity, threshold=0.02, max_boxes=30))
    return out


def kept_only(preds, samples) -> list[list]:
    """Of each frame's knot peaks, only the boxes the detection service keeps (`kept_knots`:
    one per knot, none that a simple loop fills); endpoints as they are."""
    out = []
    for found, s in zip(preds, samples):
        rgb, _ = read_frame(s)
        knots = kept_knots(rgb, [(box, raw) for cls, box, raw in found if cls == "knot"])
        out.append([f for f in found if f[0] == "endpoint"] + [("knot", box, raw) for box, raw in knots])
    return out


def evaluate(preds, samples, threshold: float) -> dict:
    res = {}
    for cls in detection_model.CLASSES:
        tp = fp = found = total = 0
        for pred, s in zip(preds, samples):
            keep = [p for p in pred if p[2] >= threshold]
            flags, f = match(keep, targets_of(s), cls, sample_mm_per_px(s))
            tp += sum(flags)
            fp += len(flags) - sum(flags)
            found += f
            total += sum(1 for c, _ in targets_of(s) if detection_model.CLASSES[c] == cls)
        res[cls] = {"precision": tp / max(1, tp + fp), "recall": found / max(1, total), "tp": tp, "fp": fp, "truth": total}
    return res


def check_precision(cumulative_at: float | None) -> None:
    """`--cumulative-at` is a precision strictly between 0 and 1 (or not given)."""
    if cumulative_at is not None and not 0.0 < cumulative_at < 1.0:
        raise ValueError(f"--cumulative-at is a precision in (0, 1), not {cumulative_at}")


def lowest_raw_at_precision(raw: np.ndarray, y: np.ndarray, precision: float) -> float | None:
    """The lowest raw score of a true box such that `precision` of the boxes scored that or
    more are true (None when there is none)."""
    order = np.argsort(-raw, kind="stable")
    r, t = raw[order], y[order].astype(float)
    prec = np.cumsum(t) / np.arange(1, len(r) + 1)
    group_end = np.append(r[1:] < r[:-1], True)  # a threshold at r takes every box tied at r
    ok = np.nonzero((prec >= precision) & group_end & (t > 0))[0]  # a false box there adds nothing
    return float(r[ok[-1]]) if len(ok) else None


def with_step_at(pts: list[tuple[float, float]], at: float, p: float) -> list[tuple[float, float]]:
    """The calibration curve `pts` moved so that raw scores from `at` up score `p` or more and
    those below score less; elsewhere it is the curve itself (still monotone)."""
    xs, ys = np.array(pts, float).T
    below_p = p - 1e-4  # scores are sent rounded to 6 decimals: below stays below
    just_below = np.nextafter(at, -np.inf)
    return ([(x, min(y, below_p)) for x, y in pts if x < just_below]
            + [(float(just_below), min(float(np.interp(just_below, xs, ys)), below_p)),
               (at, max(float(np.interp(at, xs, ys)), p))]
            + [(x, max(y, p)) for x, y in pts if x > at])


def scored_boxes(preds, val, cls: str) -> tuple[np.ndarray, np.ndarray]:
    """The raw score of each predicted box of one class over the frames, and whether it is true."""
    raw, y = [], []
    for pred, s in zip(preds, val):
        flags, _ = match(pred, targets_of(s), cls, sample_mm_per_px(s))
        raw += [p[2] for p in sorted([p for p in pred if p[0] == cls], key=lambda p: -p[2])]
        y += flags
    return np.array(raw, float), np.array(y, bool)


def calibrate(model, val, kept: bool = False, cumulative_at: float | None = None,
              cumulative_classes: tuple[str, ...] = ("knot",)) -> tuple[detection_model.Calibration, dict]:
    """Isotonic P(true | raw) per class, on every peak or (`kept`) the boxes the service keeps.
    With `cumulative_at` p, the curve's step to p of each of `cumulative_classes` is then moved
    down to where p of the kept boxes at or above it are true: what "of the boxes scored p or
    more, p are true" means (isotonic steps at the raw score where the *local* rate reaches p,
    far higher). By default endpoints keep the isotonic step (the first camera's weights met
    their recall on it); the PhoXi's weights move both (docs/training.md)."""
    peaks = predict_raw(model, val)
    kept_preds = kept_only(peaks, val) if kept or cumulative_at is not None else None
    preds = kept_preds if kept else peaks
    calib = detection_model.Calibration()
    for cls in detection_model.CLASSES:
        raw, y = scored_boxes(preds, val, cls)
        if len(raw):
            calib.knots[cls] = isotonic(raw, y)
    steps = {}
    if cumulative_at is not None:
        for cls in cumulative_classes:
            at = lowest_raw_at_precision(*scored_boxes(kept_preds, val, cls), cumulative_at) if cls in calib.knots else None
            if at is not None:
                calib.knots[cls] = with_step_at(calib.knots[cls], at, cumulative_at)
                steps[cls] = round(at, 6)
        preds = kept_preds  # the boxes the service gives: measure on them
    cal_preds = [[(c, b, float(calib(c, np.array([r]))[0])) for c, b, r in p] for p in preds]
    return calib, {**evaluate(cal_preds, val, 0.99), **({"cumulative_steps_at_raw": steps} if steps else {})}


# --- training -------------------------------------------------------------------------------


def train(data: str | list[str], val: str | list[str] | None, out: Path, steps: int, batch: int, crop: int, lr: float, seed: int,
          threads: int, init: str | None = None, hold_out: tuple[int, ...] = (), calibrate_on: str = "all",
          calibrate_kept: bool = False, add_stage: int = 0, add_blocks: tuple[int, ...] = (),
          height_ref: str | None = None, cumulative_at: float | None = None, resume: bool = False, log=print,
          cumulative_classes: tuple[str, ...] = ("knot",), mm_per_px: float | None = None) -> dict:
    """Train (or, with `steps` 0 and `init`, calibrate again) and save the weights to `out`.
    A checkpoint is kept beside `out` every CHECKPOINT_EVERY steps; `resume` goes on from it
    (the same options give the same weights as an uninterrupted run)."""
    check_precision(cumulative_at)
    if unknown := set(cumulative_classes) - set(detection_model.CLASSES):
        raise ValueError(f"--cumulative-classes: {', '.join(sorted(unknown))} is not a class ({', '.join(detection_model.CLASSES)})")
    set_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    train_s, val_s = split_held_out(load_split(data), load_split(val) if val else [], tuple(hold_out))
    knot_boxes = knot_boxes_of(train_s + val_s)  # what a knot box is round: one kind, learned and judged
    if mm_per_px is not None:  # a detector that works coarser than the frames were made
        if not mm_per_px > 0:
            raise ValueError(f"--mm-per-px is a scale in millimetres per pixel, not {mm_per_px}")
        train_s, val_s = at_scale(train_s, mm_per_px), at_scale(val_s, mm_per_px)
    model, _, init_meta = detection_model.load(Path(init)) if init else (detection_model.CenterNetLite(), None, {})  # continue from earlier weights
    if add_stage:
        model = detection_model.grown(model, add_stage)
    if add_blocks:
        model = detection_model.deepened(model, tuple(add_blocks))
    if height_ref is not None:  # fresh weights use "table"; --init weights keep theirs unless told
        if height_ref not in HEIGHT_REFS:
            raise ValueError(f"--height-ref is one of {HEIGHT_REFS}, not {height_ref!r}")
        model.cfg.height_ref = height_ref
    model.cfg.mm_per_px = working_scale_of(train_s)  # the scale of the frames it learns: the service resamples to it
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    sched = cosine_with_warmup(opt, steps) if steps else None  # --steps 0 --init W: calibrate W again
    t0 = time.time()
    from tqdm import tqdm

    signature = {"data": data, "val": val, "steps": steps, "batch": batch, "crop": crop, "lr": lr, "seed": seed,
                 "init": init, "hold_out": list(hold_out), "add_stage": add_stage, "add_blocks": list(add_blocks),
                 "height_ref": model.cfg.height_ref, **({"mm_per_px": mm_per_px} if mm_per_px is not None else {})}
    first, ema = 0, None
    ck = load_checkpoint(out, signature) if resume and steps else None
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        rng.bit_generator.state = ck["rng"]
        first, ema = ck["step"], ck["ema"]
        log(f"train detection: resumed at step {first} of {steps} from {checkpoint_path(out)}")
    bar = tqdm(range(first, steps), desc="train detection", unit="step", file=sys.stderr, initial=first, total=steps)
    for step in bar:
        idx = rng.integers(0, len(train_s), batch)
        b = make_batch([train_s[i] for i in idx], rng, (crop, crop), model.cfg.height_ref)
        model.train()
        loss = batch_loss(model, b)
        ema = train_step(opt, sched, loss, ema)
        bar.set_postfix(loss=f"{ema:.3f}")
        if (step + 1) % CHECKPOINT_EVERY == 0 and step + 1 < steps:
            save_checkpoint(out, step + 1, signature=signature, model=model.state_dict(), opt=opt.state_dict(),
                            sched=sched.state_dict(), rng=rng.bit_generator.state, ema=ema)
    model.eval()
    cal_s = val_s if calibrate_on == "all" else [s for s in val_s if s.get("after") != "rollout"]
    if not cal_s:
        raise FileNotFoundError(f"no held-out frames to calibrate on ({calibrate_on})")
    calib, at99 = calibrate(model, cal_s, calibrate_kept, cumulative_at, tuple(cumulative_classes))
    meta = {"init": init, "train_frames": len(train_s), "val_frames": len(val_s), "steps": steps, "batch": batch, "crop": crop,
            "seed": seed, "seconds": round(time.time() - t0), "val_at_0.99": at99, "data": data, "val": val,
            "hold_out": list(hold_out), "calibrated_on": calibrate_on, "calibration_frames": len(cal_s),
            "calibrated_on_kept_boxes": calibrate_kept, "cumulative_at": cumulative_at,
            "cumulative_classes": list(cumulative_classes) if cumulative_at is not None else None, "added_stage": add_stage or None,
            "added_blocks": list(add_blocks) or None, "widths": list(model.cfg.widths), "depths": list(model.cfg.depths),
            "height_ref": model.cfg.height_ref, "mm_per_px": model.cfg.mm_per_px, "knot_boxes": knot_boxes}
    if init and not steps:  # calibrated again: keep how the weights were trained
        meta["trained"] = init_meta.get("trained", init_meta)
    elif init:  # trained on: keep how the weights it started from were made
        meta["init_meta"] = init_meta
    detection_model.save(model, calib, out, meta)
    checkpoint_path(out).unlink(missing_ok=True)
    log(json.dumps(meta, indent=2))
    return meta


def run(args: argparse.Namespace) -> int:
    if (args.add_stage or args.add_blocks) and not args.init:
        print("sgtm train detection: --add-stage and --add-blocks grow the weights given by --init", file=sys.stderr)
        return 2
    try:
        train(args.data, args.val, Path(args.out), args.steps, args.batch, args.crop, args.lr, args.seed, args.threads,
              args.init, args.hold_out, args.calibrate_on, args.calibrate_kept, args.add_stage,
              tuple(args.add_blocks), args.height_ref, args.cumulative_at, args.resume,
              cumulative_classes=tuple(c for c in args.cumulative_classes.split(",") if c), mm_per_px=args.mm_per_px)
    except (FileNotFoundError, ValueError) as e:
        print(f"sgtm train detection: {e}", file=sys.stderr)
        return 2
    return 0
