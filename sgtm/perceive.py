"""`sgtm perceive IMAGE [--depth FILE] [--camera CAMERA.json] [--table-distance M] [--json] [--out OVERLAY.png]`
and `sgtm perceive --recording FILE --frame SEQ`: the shipped perception on one image from any
camera, or on one frame of a recording.

Runs what the services run, in this process: detection (boxes with calibrated scores, and the
possible knots), a knot trace from each of the two best endpoints toward the knots, and
cage-pinch on the knot the policy would act on (the one a certain trace reaches soonest), each
on the frame resampled to the working scale, as the services do, and given in the input
image's pixels.

Depth: metres (`.npy`) or millimetres (16-bit `.png`); without it the table is taken as flat
at `--table-distance` (1.0 m), and the output says so. The camera: `CAMERA.json` with
`fx, fy, cx, cy` (and optionally `world_from_camera`, which perception does not need: the
table's plane comes from the depth); without it, the PhoXi's half-size intrinsics scaled to
the image's width.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


class BadInput(ValueError):
    """An input perception cannot take; the message says which and why."""


def add_parser(sub) -> None:
    p = sub.add_parser("perceive", help="the shipped perception on one image (any camera) or one recorded frame")
    p.add_argument("image", nargs="?", default=None, help="an image file (PNG, JPEG): colour or grey")
    p.add_argument("--depth", default=None, metavar="FILE", help="depth: metres (.npy) or millimetres (16-bit .png)")
    p.add_argument("--camera", default=None, metavar="CAMERA.json", help="fx, fy, cx, cy (and optionally world_from_camera)")
    p.add_argument("--table-distance", type=float, default=1.0, metavar="M",
                   help="without --depth: the table is taken as flat at this distance (default 1.0 m)")
    p.add_argument("--recording", default=None, metavar="FILE", help="instead of IMAGE: a recording (MCAP)")
    p.add_argument("--frame", type=int, default=None, metavar="SEQ", help="with --recording: the camera frame's sequence number")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, metavar="OVERLAY.png", help="write the image with what was found drawn on it")


def read_image(path: str) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR) if Path(path).exists() else None
    if img is None:
        raise BadInput(f"{path}: not a readable image (PNG or JPEG)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: str, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    p = Path(path)
    if not p.exists():
        raise BadInput(f"--depth {path}: no such file")
    if p.suffix.lower() == ".npy":
        try:
            d = np.load(p).astype(np.float32)
        except (ValueError, OSError) as e:
            raise BadInput(f"--depth {path}: not a NumPy array ({e})") from None
    else:
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2:
            raise BadInput(f"--depth {path}: not a one-channel 16-bit PNG of millimetres (or an .npy of metres)")
        d = raw.astype(np.float32) / 1000.0
    if d.shape != shape:
        raise BadInput(f"--depth {path}: {d.shape[1]}x{d.shape[0]} does not match the image's {shape[1]}x{shape[0]}")
    if not np.isfinite(d).all() or (d < 0).any():
        raise BadInput(f"--depth {path}: depth must be finite and not negative (0 where there is none)")
    return d


def read_camera(path: str | None, width: int, height: int) -> tuple[tuple[float, float, float, float], list]:
    """(fx, fy, cx, cy) and world_from_camera (identity when not given)."""
    from services.world import phoxi

    if path is None:
        f = phoxi.FX * width / phoxi.WIDTH
        return (f, f, width / 2, height / 2), np.eye(4).tolist()
    try:
        c = json.loads(Path(path).read_text())
        K = tuple(float(c[k]) for k in ("fx", "fy", "cx", "cy"))
        pose = np.asarray(c.get("world_from_camera", np.eye(4)), float)
    except FileNotFoundError:
        raise BadInput(f"--camera {path}: no such file") from None
    except (ValueError, KeyError, TypeError) as e:
        raise BadInput(f"--camera {path}: needs numbers fx, fy, cx, cy (and optionally a 4x4 world_from_camera): {e}") from None
    if pose.shape != (4, 4) or not np.isfinite(pose).all() or not all(np.isfinite(K)) or K[0] <= 0 or K[1] <= 0:
        raise BadInput(f"--camera {path}: fx and fy must be positive and world_from_camera a finite 4x4 matrix")
    return K, pose.tolist()


def frame_from_files(args) -> tuple[object, str]:
    from services.sensing.frames import frame_message

    rgb = read_image(args.image)
    h, w = rgb.shape[:2]
    note = ""
    if args.depth:
        depth = read_depth(args.depth, (h, w))
    else:
        if not args.table_distance > 0:
            raise BadInput("--table-distance must be a positive distance in metres")
        depth = np.full((h, w), args.table_distance, np.float32)
        note = f"no depth given: the table is taken as flat at {args.table_distance:g} m"
    K, pose = read_camera(args.camera, w, h)
    return frame_message(0, rgb, depth, K, pose, f"files:{Path(args.image).name}"), note


def frame_from_recording(path: str, seq: int):
    from replay.reader import Recording, RecordingError
    from schemas import codec, keys
    from schemas import messages as m

    try:
        rec = Recording(path)
        for r in rec:
            p = keys.parse(r.key)
            if p and p[1:] == ("sensing", "rep") and codec.peek(r.data).type == "CameraFrame/1":
                f = codec.decode(r.data, m.CameraFrame)
                if f.seq == seq:
                    return f
    except (RecordingError, OSError) as e:
        raise BadInput(f"--recording {path}: {e}") from None
    raise BadInput(f"--recording {path}: no camera frame with sequence number {seq}")


def perceive(frame) -> dict:
    """Detection, traces from the two best endpoints and cage-pinch on the knot acted on, as
    the services and the policy make them (in process)."""
    from orchestrator.policy import TAIL_POINTS, centre
    from schemas import messages as m
    from schemas import to_plain
    from services.cagepinch.service import CagePinch
    from services.cagepinch.model import WEIGHTS as CAGEPINCH_WEIGHTS
    from services.detection.detector import Detector
    from services.tracing.service import trace
    from services.tracing.tracer import Tracer

    det = Detector()(m.DetectRequest(id="perceive", frame=frame))
    ends = sorted((b for b in det.boxes if b.cls == "endpoint"), key=lambda b: -b.score)[:2]
    knots = [b for b in det.boxes if b.cls == "knot"]
    tracer = Tracer()
    traces = [trace(tracer, m.TraceRequest(id=f"trace-{i}", frame=frame, start=centre(e.box), mode="knot", targets=knots,
                                           possible_knots=det.possible_knots)) for i, e in enumerate(ends)] if knots else []
    certain = [t for t in traces if t.status == "TRACE_CERTAIN" and t.target >= 0 and t.paths]
    cp = None
    if certain:
        t = min(certain, key=lambda t: t.length_m)
        cp = CagePinch(CAGEPINCH_WEIGHTS, None, None)(m.CagePinchRequest(
            id="cagepinch", frame=frame, crop_box=knots[t.target].box, trace_tail=t.paths[t.best][-TAIL_POINTS:]))

    def plain(x):
        d = to_plain(x)
        for k in ("type", "stamp_ns", "id"):
            d.pop(k, None)
        return d

    return {"detection": {"boxes": [plain(b) for b in det.boxes], "possible_knots": [plain(b) for b in det.possible_knots]},
            "traces": [plain(t) for t in traces], "cagepinch": plain(cp) if cp is not None else None}


def overlay(frame, out: dict, path: str) -> None:
    import cv2

    img = cv2.cvtColor(frame.image().copy(), cv2.COLOR_RGB2BGR)
    colours = {"endpoint": (0, 200, 255), "knot": (255, 80, 255)}
    for b in out["detection"]["boxes"]:
        x0, y0, x1, y1 = (int(round(v)) for v in b["box"])
        cv2.rectangle(img, (x0, y0), (x1, y1), colours[b["cls"]], 2)
        cv2.putText(img, f"{b['cls']} {b['score']:.3f}", (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colours[b["cls"]], 1)
    for b in out["detection"]["possible_knots"]:
        x0, y0, x1, y1 = (int(round(v)) for v in b["box"])
        cv2.rectangle(img, (x0, y0), (x1, y1), (150, 60, 150), 1)
    for t in out["traces"]:
        if t["paths"] and t["best"] >= 0:
            pts = np.round(np.asarray(t["paths"][t["best"]])).astype(np.int32)
            cv2.polylines(img, [pts], False, (80, 255, 80) if t["status"] == "TRACE_CERTAIN" else (60, 160, 255), 2)
    if out["cagepinch"]:
        for name, c in (("cage", (255, 200, 0)), ("pinch", (0, 0, 255))):
            u, v = (int(round(x)) for x in out["cagepinch"][name])
            cv2.circle(img, (u, v), 6, c, 2)
            cv2.putText(img, name, (u + 8, v), cv2.FONT_HERSHEY_SIMPLEX, 0.45, c, 1)
    if not cv2.imwrite(path, img):
        raise BadInput(f"--out {path}: could not write the overlay there")


def print_result(out: dict, note: str) -> None:
    if note:
        print(f"note: {note}")
    det = out["detection"]
    print(f"detection: {len(det['boxes'])} box(es) at the operating threshold, {len(det['possible_knots'])} possible knot(s)")
    for b in det["boxes"] + [dict(b, cls="possible knot") for b in det["possible_knots"]]:
        print(f"  {b['cls']:<13} score {b['score']:.4f}  box " + " ".join(f"{v:.1f}" for v in b["box"]))
    for i, t in enumerate(out["traces"]):
        print(f"trace {i}: {t['status']}, {len(t['paths'])} path(s), target knot {t['target']}, {t['length_m']:.3f} m"
              + (f" ({t['reason']})" if t["reason"] else ""))
    cp = out["cagepinch"]
    if cp:
        print(f"cage-pinch: {cp['status']}, cage ({cp['cage'][0]:.1f}, {cp['cage'][1]:.1f}), pinch ({cp['pinch'][0]:.1f}, "
              f"{cp['pinch'][1]:.1f}), score {cp['cage_score'] * cp['pinch_score']:.3f} (kappa {cp['kappa']:.2f})")
    else:
        print("cage-pinch: none (no certain trace reached a knot)")


def run(args) -> int:
    try:
        if args.recording:
            if args.frame is None:
                raise BadInput("--recording needs --frame SEQ (the camera frame's sequence number; `sgtm replay cat` lists them)")
            frame, note = frame_from_recording(args.recording, args.frame), ""
        elif args.image:
            frame, note = frame_from_files(args)
        else:
            raise BadInput("give an IMAGE, or --recording FILE --frame SEQ")
        out = perceive(frame)
        if args.out:
            overlay(frame, out, args.out)
    except BadInput as e:
        print(f"sgtm perceive: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out | ({"note": note} if note else {})))
    else:
        print_result(out, note)
        if args.out:
            print(f"overlay: {args.out}")
    return 0
