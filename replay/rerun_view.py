"""`sgtm replay view FILE --out FILE.rrd`: a recorded rollout as a rerun recording.

Frames (RGB and depth), detected boxes (possible knots dimmer), traces as line strips, cage and
pinch points and heatmaps, the policy's decisions and the motion results as text, and the knot
count over time (ground truth) as a plot, on the recording's log time and on the rollout's step, with a
blueprint that lays them out. Open it with `rerun FILE.rrd`.
"""

from __future__ import annotations

import sys

import numpy as np

from replay.reader import Recording, RecordingError, warn_if_cut
from schemas import codec, keys
from schemas import messages as m
from schemas.messages import AnyMessage

KNOT_COLOR, ENDPOINT_COLOR, POSSIBLE_KNOT_COLOR = (255, 80, 60), (60, 200, 255), (150, 110, 60)


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera: boxes, traces, cage (green) and pinch (magenta)", origin="camera",
                                  contents=["camera/rgb", "camera/detections", "camera/possible_knots", "camera/traces/**",
                                            "camera/cagepinch/**"]),
                rrb.Spatial2DView(name="depth", origin="camera", contents=["camera/depth"]),
                row_shares=[3, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="knots over time (ground truth)", origin="metrics"),
                rrb.Spatial2DView(name="cage / pinch heatmaps (ensemble minimum)", origin="heatmaps"),
                rrb.TextLogView(name="decisions and motions", origin="log"),
                row_shares=[1, 1, 2]),
            column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def _colormap(h: np.ndarray) -> np.ndarray:
    import cv2

    u8 = (np.clip(h, 0, 1) * 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(u8, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def cells_of(path: str) -> list[str]:
    return sorted({p[0] for r in Recording(path) if (p := keys.parse(r.key))})


def choose_cell(path: str, cell: str | None) -> str:
    """The cell to show: the one asked for, or the recording's only one."""
    cells = cells_of(path)
    if not cells:
        raise RecordingError(f"{path}: no sgtm messages")
    if cell is None:
        if len(cells) > 1:
            raise RecordingError(f"{path} holds cells {', '.join(cells)}; choose one with --cell")
        return cells[0]
    if cell not in cells:
        raise RecordingError(f"{path} has no cell {cell!r} (it has {', '.join(cells)})")
    return cell


def export(path: str, out: str, cell: str | None = None) -> dict:
    """Write `out` (.rrd); returns counts of what was logged."""
    import rerun as rr

    cell = choose_cell(path, cell)
    rec = Recording(path)
    warn_if_cut(rec)
    stream = rr.RecordingStream(application_id="sgtm", recording_id=f"{path}:{cell}")
    stream.save(out, default_blueprint=blueprint())
    counts: dict[str, int] = {}
    crops: dict[str, tuple] = {}  # cage-pinch request id -> crop box
    step = 0
    for r in rec:
        p = keys.parse(r.key)
        if p is None or p[0] != cell:
            continue
        service = p[1]
        try:
            msg = codec.decode(r.data, AnyMessage)
        except codec.SchemaError:  # a malformed payload the recorder kept: nothing to show
            continue
        stream.set_time("log_time", timestamp=r.log_time_ns * 1e-9)
        stream.set_time("step", sequence=step)
        name = type(msg).__name__
        counts[name] = counts.get(name, 0) + 1
        if isinstance(msg, m.CameraFrame) and service == "sensing":
            stream.log("camera/rgb", rr.Image(msg.image()))
            stream.log("camera/depth", rr.DepthImage(msg.depth_m(), meter=1.0))
            for path_ in ("camera/detections", "camera/possible_knots", "camera/traces", "camera/cagepinch"):
                stream.log(path_, rr.Clear(recursive=True))
        elif isinstance(msg, m.DetectResult):
            if msg.boxes:
                stream.log("camera/detections", rr.Boxes2D(
                    array=np.array([b.box for b in msg.boxes]), array_format=rr.Box2DFormat.XYXY,
                    labels=[f"{b.cls} {b.score:.3f}" for b in msg.boxes],
                    colors=[KNOT_COLOR if b.cls == "knot" else ENDPOINT_COLOR for b in msg.boxes]))
            else:
                stream.log("camera/detections", rr.Clear(recursive=False))
            if msg.possible_knots:  # not acted on; a knot trace through one is uncertain
                stream.log("camera/possible_knots", rr.Boxes2D(
                    array=np.array([b.box for b in msg.possible_knots]), array_format=rr.Box2DFormat.XYXY,
                    labels=[f"possible knot {b.score:.2f}" for b in msg.possible_knots], colors=POSSIBLE_KNOT_COLOR))
            else:
                stream.log("camera/possible_knots", rr.Clear(recursive=False))
        elif isinstance(msg, m.TraceResult) and msg.paths:
            ok = msg.status == "TRACE_CERTAIN"
            stream.log(f"camera/traces/{msg.id.replace(':', '_')}", rr.LineStrips2D(
                [np.asarray(pth) for pth in msg.paths],
                colors=[(80, 255, 80) if (i == msg.best and ok) else (255, 200, 0) if i == msg.best else (120, 120, 120)
                        for i in range(len(msg.paths))],
                radii=[1.5 if i == msg.best else 0.6 for i in range(len(msg.paths))],
                labels=[f"{msg.status} {msg.length_m:.2f} m" if i == msg.best else "" for i in range(len(msg.paths))]))
        elif isinstance(msg, m.CagePinchRequest):
            crops[msg.id] = tuple(msg.crop_box)
        elif isinstance(msg, m.CagePinchResult):
            stream.log("camera/cagepinch/points", rr.Points2D(
                [msg.cage, msg.pinch], colors=[(0, 255, 0), (255, 0, 255)], radii=4.0,
                labels=[f"cage {msg.cage_score:.2f}", f"pinch {msg.pinch_score:.2f}"]))
            if msg.id in crops:
                x0, y0, x1, y1 = crops[msg.id]
                stream.log("camera/cagepinch/crop", rr.Boxes2D(array=[[x0, y0, x1, y1]], array_format=rr.Box2DFormat.XYXY,
                                                               labels=[msg.status], colors=[(255, 255, 255)]))
            if msg.heatmaps is not None:
                h = msg.heatmaps.numpy()
                stream.log("heatmaps/cage", rr.Image(_colormap(h[0])))
                stream.log("heatmaps/pinch", rr.Image(_colormap(h[1])))
        elif isinstance(msg, m.PolicyDecision):
            step = msg.step
            stream.set_time("step", sequence=step)
            unc = ", ".join(f"{k} {v}" for k, v in codec.to_plain(msg.uncertainty).items() if v)
            stream.log("log/decisions", rr.TextLog(
                f"step {msg.step} @ {msg.robot_time_s:.1f} s: {msg.branch} -> {msg.primitive or '-'}"
                + (f" [{unc}]" if unc else "") + (f"; {msg.detail}" if msg.detail else ""), level="INFO"))
        elif isinstance(msg, m.PrimitiveResult):
            stream.log("log/motion", rr.TextLog(
                f"{msg.primitive} {msg.status} in {msg.robot_time_s:.1f} s" + (f": {msg.reason}" if msg.reason else ""),
                level="INFO" if msg.status == "ok" else "WARN"))
        elif isinstance(msg, m.GroundTruth):
            stream.log("metrics/knots", rr.Scalars(float(msg.knots)))
        elif isinstance(msg, m.RolloutStatus):
            stream.log("metrics/robot_time_s", rr.Scalars(float(msg.robot_time_s)))
            if msg.state in ("done", "timeout", "error", "stuck", "cut"):
                stream.log("log/status", rr.TextLog(f"rollout {msg.state}: {msg.detail}",
                                                    level="ERROR" if msg.state == "error" else "INFO"))
    stream.flush()
    stream.disconnect()
    return counts


def main(args) -> int:
    try:
        counts = export(args.file, args.out, args.cell)
    except RecordingError as e:
        print(f"sgtm replay view: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + f" (open it with `rerun {args.out}`)")
    return 0
