"""`sgtm replay export FILE --foxglove OUT.mcap`: a recorded rollout in Foxglove's own schemas.

Foxglove does not decode our MessagePack payloads, so this rewrites one cell of a recording with
the Foxglove SDK's well-known schemas (protobuf-encoded):

  /camera/rgb            RawImage rgb8, each frame once (sensing's reply, or the first request
                         carrying it inline)
  /camera/depth          RawImage 16UC1 millimetres (depth that travelled as whole mm), else
                         32FC1 metres
  /camera/calibration    CameraCalibration from the frame's intrinsics (pinhole, no distortion)
  /camera/detections     ImageAnnotations: boxes as line loops labelled "cls score", possible
                         knots dimmer
  /camera/traces         ImageAnnotations: every trace on the frame so far as line strips
  /camera/cagepinch      ImageAnnotations: cage (green) and pinch (magenta) points, crop box
  /log/decisions         Log INFO per PolicyDecision: step, branch -> primitive
  /log/motion, /log/rollout, /log/errors   Log: motion results, rollout states, ErrorReplies

Messages keep the recording's log time; annotations carry their frame's timestamp (the log time
of the frame) so Foxglove's image panel draws them on that frame. A result finds its frame by
its request's id (the request refers to the frame, by FrameRef or inline), else by frame_seq.
Open the output in Foxglove (app or app.foxglove.dev): Open local file, then an Image panel on
/camera/rgb with the /camera/* annotation topics ticked, and a Log panel on /log/*.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from replay.reader import Recording, RecordingError, warn_if_cut
from replay.rerun_view import choose_cell
from schemas import codec, keys
from schemas import messages as m
from schemas.messages import AnyMessage

FRAME_ID = "camera"
TOPICS = {
    "rgb": "/camera/rgb", "depth": "/camera/depth", "calibration": "/camera/calibration",
    "detections": "/camera/detections", "traces": "/camera/traces", "cagepinch": "/camera/cagepinch",
    "decisions": "/log/decisions", "motion": "/log/motion", "rollout": "/log/rollout", "errors": "/log/errors",
}
KNOT, ENDPOINT, POSSIBLE_KNOT = (255, 80, 60), (60, 200, 255), (150, 110, 60)
CAGE, PINCH, CROP = (0, 255, 0), (255, 0, 255), (255, 255, 255)
TRACE_BEST, TRACE_UNSURE, TRACE_OTHER = (80, 255, 80), (255, 200, 0), (120, 120, 120)
MM = 0.001  # depth in counts of exactly 1 mm is 16UC1 as ROS and Foxglove read it: millimetres


def _fg():
    """The SDK's modules, imported late so `sgtm` starts without them."""
    import foxglove
    from foxglove import channels, messages

    return foxglove, channels, messages


class _Writer:
    """One export: the channels and what the walk has seen (frames, requests) so far."""

    def __init__(self, context):
        _, ch, fm = _fg()
        self.fm = fm
        self.channels = {
            "rgb": ch.RawImageChannel(TOPICS["rgb"], context=context),
            "depth": ch.RawImageChannel(TOPICS["depth"], context=context),
            "calibration": ch.CameraCalibrationChannel(TOPICS["calibration"], context=context),
            **{k: ch.ImageAnnotationsChannel(TOPICS[k], context=context) for k in ("detections", "traces", "cagepinch")},
            **{k: ch.LogChannel(TOPICS[k], context=context) for k in ("decisions", "motion", "rollout", "errors")},
        }
        self.counts = {k: 0 for k in TOPICS} | {"unmatched": 0}
        self.frames: dict[tuple[int, str], int] = {}  # (seq, digest) -> the frame's timestamp (ns)
        self.by_seq: dict[int, tuple[int, str]] = {}  # seq -> its latest frame
        self.request_frame: dict[str, tuple[int, str]] = {}  # perception request id -> its frame
        self.crops: dict[str, tuple] = {}  # cage-pinch request id -> crop box
        self.traces: dict[tuple[int, str], list] = {}  # frame -> its trace annotations so far
        self.cagepinch: dict[tuple[int, str], list] = {}  # frame -> its cage-pinch annotations so far

    def _log(self, name: str, msg, ns: int) -> None:
        self.channels[name].log(msg, log_time=ns)
        self.counts[name] += 1

    def ts(self, ns: int):
        return self.fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

    def color(self, rgb, a: float = 1.0):
        return self.fm.Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=a)

    # --- frames -----------------------------------------------------------------------------

    def frame(self, f: m.CameraFrame, ns: int) -> tuple[int, str]:
        """Log a frame the first time it is seen; its key either way."""
        key = (f.seq, f.digest)
        self.by_seq[f.seq] = key
        if key in self.frames:
            return key
        self.frames[key] = ns
        fm, ts = self.fm, self.ts(ns)
        rgb = np.ascontiguousarray(f.image(), dtype=np.uint8)
        h, w = rgb.shape[:2]
        self._log("rgb", fm.RawImage(timestamp=ts, frame_id=FRAME_ID, width=w, height=h, encoding="rgb8",
                                     step=w * 3, data=rgb.tobytes()), ns)
        if f.depth_unit == MM:  # lossless and half the size
            d, enc = np.ascontiguousarray(f.depth.numpy(), dtype="<u2"), "16UC1"
        else:
            d, enc = np.ascontiguousarray(f.depth_m(), dtype="<f4"), "32FC1"
        self._log("depth", fm.RawImage(timestamp=ts, frame_id=FRAME_ID, width=d.shape[1], height=d.shape[0],
                                       encoding=enc, step=d.shape[1] * d.itemsize, data=d.tobytes()), ns)
        K = f.intrinsics
        self._log("calibration", fm.CameraCalibration(
            timestamp=ts, frame_id=FRAME_ID, width=K.width, height=K.height, distortion_model="plumb_bob",
            D=[0.0] * 5, K=[K.fx, 0.0, K.cx, 0.0, K.fy, K.cy, 0.0, 0.0, 1.0], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            P=[K.fx, 0.0, K.cx, 0.0, 0.0, K.fy, K.cy, 0.0, 0.0, 0.0, 1.0, 0.0]), ns)
        return key

    def frame_for(self, request_id: str, seq: int | None = None) -> tuple[int, str] | None:
        if request_id in self.request_frame:  # the frame its request named, by seq and digest
            key = self.request_frame[request_id]
        else:
            key = self.by_seq.get(seq) if seq is not None else None
        if key not in self.frames:  # recorded without its frame (the recorder started late): nothing to draw on
            key = None
            self.counts["unmatched"] += 1
        return key

    # --- annotations ------------------------------------------------------------------------

    def _points(self, ts, kind, pts, rgb, thickness: float, a: float = 1.0):
        fm = self.fm
        return fm.PointsAnnotation(timestamp=ts, type=kind, points=[fm.Point2(x=float(x), y=float(y)) for x, y in pts],
                                   outline_color=self.color(rgb, a), thickness=thickness)

    def _text(self, ts, xy, text: str, rgb):
        fm = self.fm
        return fm.TextAnnotation(timestamp=ts, position=fm.Point2(x=float(xy[0]), y=float(xy[1])), text=text,
                                 font_size=14.0, text_color=self.color(rgb), background_color=self.color((0, 0, 0), 0.6))

    def _box(self, ts, box, rgb, thickness: float, a: float = 1.0):
        x0, y0, x1, y1 = box
        return self._points(ts, self.fm.PointsAnnotationType.LineLoop, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)],
                            rgb, thickness, a)

    def detections(self, r: m.DetectResult, ns: int) -> None:
        key = self.frame_for(r.id, r.frame_seq)
        if key is None:
            return
        ts = self.ts(self.frames[key])
        pts, texts = [], []
        for b in r.boxes:
            c = KNOT if b.cls == "knot" else ENDPOINT
            pts.append(self._box(ts, b.box, c, 2.0))
            texts.append(self._text(ts, b.box[:2], f"{b.cls} {b.score:.3f}", c))
        for b in r.possible_knots:  # not acted on; a knot trace through one is uncertain
            pts.append(self._box(ts, b.box, POSSIBLE_KNOT, 1.0, 0.7))
            texts.append(self._text(ts, b.box[:2], f"possible knot {b.score:.2f}", POSSIBLE_KNOT))
        self._log("detections", self.fm.ImageAnnotations(timestamp=ts, points=pts, texts=texts), ns)

    def trace(self, r: m.TraceResult, ns: int) -> None:
        key = self.frame_for(r.id)
        if key is None:
            return
        ts = self.ts(self.frames[key])
        acc = self.traces.setdefault(key, [[], []])
        for i, path in enumerate(r.paths):
            best = i == r.best
            c = (TRACE_BEST if r.status == "TRACE_CERTAIN" else TRACE_UNSURE) if best else TRACE_OTHER
            acc[0].append(self._points(ts, self.fm.PointsAnnotationType.LineStrip, path, c, 3.0 if best else 1.0))
            if best and path:
                acc[1].append(self._text(ts, path[-1], f"{r.status} {r.length_m:.2f} m", c))
        # every trace of the frame so far: a message on a topic replaces the one before it
        self._log("traces", self.fm.ImageAnnotations(timestamp=ts, points=list(acc[0]), texts=list(acc[1])), ns)

    def cage_pinch(self, r: m.CagePinchResult, ns: int) -> None:
        key = self.frame_for(r.id)
        if key is None:
            return
        ts = self.ts(self.frames[key])
        acc = self.cagepinch.setdefault(key, [[], []])
        fm = self.fm
        acc[0].append(self._points(ts, fm.PointsAnnotationType.Points, [r.cage], CAGE, 8.0))
        acc[0].append(self._points(ts, fm.PointsAnnotationType.Points, [r.pinch], PINCH, 8.0))
        acc[1].append(self._text(ts, r.cage, f"cage {r.cage_score:.2f}", CAGE))
        acc[1].append(self._text(ts, r.pinch, f"pinch {r.pinch_score:.2f}", PINCH))
        if r.id in self.crops:
            acc[0].append(self._box(ts, self.crops[r.id], CROP, 1.0))
            acc[1].append(self._text(ts, self.crops[r.id][:2], r.status, CROP))
        self._log("cagepinch", fm.ImageAnnotations(timestamp=ts, points=list(acc[0]), texts=list(acc[1])), ns)

    # --- text -------------------------------------------------------------------------------

    def text(self, topic: str, name: str, text: str, ns: int, level: str = "Info") -> None:
        fm = self.fm
        self._log(topic, fm.Log(timestamp=self.ts(ns), level=getattr(fm.LogLevel, level), message=text, name=name), ns)

    # --- one record -------------------------------------------------------------------------

    def record(self, service: str, msg, ns: int) -> None:
        if isinstance(msg, m.CameraFrame) and service == "sensing":
            self.frame(msg, ns)
        elif isinstance(msg, (m.DetectRequest, m.TraceRequest, m.CagePinchRequest)):
            f = msg.frame
            # a reference names its frame; an inline frame may be the only copy (old recordings, tools)
            self.request_frame[msg.id] = (f.seq, f.digest) if isinstance(f, m.FrameRef) else self.frame(f, ns)
            if isinstance(msg, m.CagePinchRequest):
                self.crops[msg.id] = tuple(msg.crop_box)
        elif isinstance(msg, m.DetectResult):
            self.detections(msg, ns)
        elif isinstance(msg, m.TraceResult):
            self.trace(msg, ns)
        elif isinstance(msg, m.CagePinchResult):
            self.cage_pinch(msg, ns)
        elif isinstance(msg, m.PolicyDecision):
            unc = ", ".join(f"{k} {v}" for k, v in codec.to_plain(msg.uncertainty).items() if v)
            self.text("decisions", "orchestrator", f"step {msg.step} @ {msg.robot_time_s:.1f} s: {msg.branch} -> "
                      f"{msg.primitive or '-'}" + (f" [{unc}]" if unc else "") + (f"; {msg.detail}" if msg.detail else ""), ns)
        elif isinstance(msg, m.PrimitiveResult):
            self.text("motion", "motion", f"{msg.primitive} {msg.status} in {msg.robot_time_s:.1f} s"
                      + (f": {msg.reason}" if msg.reason else ""), ns, "Info" if msg.status == "ok" else "Warning")
        elif isinstance(msg, m.RolloutStatus):
            self.text("rollout", "orchestrator", f"rollout {msg.state} at step {msg.step}, {msg.robot_time_s:.1f} s"
                      + (f": {msg.detail}" if msg.detail else ""), ns, "Error" if msg.state == "error" else "Info")
        elif isinstance(msg, m.ErrorReply):
            self.text("errors", msg.service or service, f"{msg.kind} {msg.id}: {msg.reason}", ns, "Warning")


def export(path: str, out: str, cell: str | None = None, force: bool = False) -> dict[str, int]:
    """Write `out` (MCAP, Foxglove schemas); returns the messages written per topic name."""
    rec = Recording(path)
    if os.path.exists(out) and not force:
        raise RecordingError(f"{out} exists (--force to overwrite)")
    if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
        raise RecordingError(f"{out}: no such directory")
    if os.path.exists(out) and os.path.samefile(path, out):
        raise RecordingError(f"{out} is the input")
    cell = choose_cell(path, cell)
    foxglove, _, _ = _fg()
    context = foxglove.Context()  # channels of its own: several exports in one process do not mix
    part = out + ".part"  # a failed export leaves no half file under the output's name
    writer = foxglove.open_mcap(part, allow_overwrite=True, context=context)
    done = False
    try:
        w = _Writer(context)
        for name, meta in rec.read_metadata().items():
            writer.write_metadata(name, meta)
        writer.write_metadata("sgtm.export", {"source": os.path.abspath(path), "cell": cell})
        for r in rec:
            p = keys.parse(r.key)
            if p is None or p[0] != cell:
                continue
            try:
                msg = codec.decode(r.data, AnyMessage)
            except codec.SchemaError:  # a malformed payload the recorder kept: nothing to show
                continue
            w.record(p[1], msg, r.log_time_ns)
        done = True
    finally:
        writer.close()
        if done:
            os.replace(part, out)
        elif os.path.exists(part):
            os.remove(part)
    warn_if_cut(rec)
    return w.counts


def main(args) -> int:
    try:
        counts = export(args.file, args.foxglove, args.cell, force=args.force)
    except (RecordingError, OSError) as e:
        print(f"sgtm replay export: {e}", file=sys.stderr)
        return 2
    shown = ", ".join(f"{v} {TOPICS.get(k, 'results without their frame')}" for k, v in counts.items() if v)
    print(f"wrote {args.foxglove}: {shown} (open it in Foxglove: Open local file)")
    return 0
