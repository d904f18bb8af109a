"""`sgtm replay export --foxglove`: the committed rollout fixture (frames inline in its requests)
and a copy of it whose requests refer to their frame (FrameRef) and whose depth is uint16 mm are
exported, the output is read back with the `mcap` reader, and every message is decoded with the
protobuf decoder built from the channel's own schema (mcap-protobuf-support) and checked against
what the source recording holds."""

from __future__ import annotations

import subprocess
from collections import Counter

import msgspec
import numpy as np
import pytest
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from replay import foxglove
from replay.reader import Recording
from schemas import codec, keys
from schemas import messages as m
from schemas.messages import AnyMessage
from services.recorder.mcap_sink import McapSink
from services.sensing.frames import sensed
from tests.conftest import PY, REPO

FIXTURE = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"
SCHEMA_OF = {
    "/camera/rgb": "foxglove.RawImage", "/camera/depth": "foxglove.RawImage",
    "/camera/calibration": "foxglove.CameraCalibration", "/camera/detections": "foxglove.ImageAnnotations",
    "/camera/traces": "foxglove.ImageAnnotations", "/camera/cagepinch": "foxglove.ImageAnnotations",
    "/log/decisions": "foxglove.Log", "/log/motion": "foxglove.Log", "/log/rollout": "foxglove.Log",
    "/log/errors": "foxglove.Log",
}


def source(path) -> list[tuple[int, object]]:
    """(log time, message) of every sgtm message of the recording, decoded with our codec."""
    return [(r.log_time_ns, codec.decode(r.data, AnyMessage)) for r in Recording(str(path)) if keys.parse(r.key)]


def decoded(path) -> dict[str, list]:
    """Every message of the export, per topic, as (log time, protobuf message); each checked
    against its channel's schema: protobuf, Foxglove's, no byte the schema does not account for."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        n = 0
        for schema, channel, msg, pb in reader.iter_decoded_messages():
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf", channel.topic
            assert schema.name == SCHEMA_OF[channel.topic] == pb.DESCRIPTOR.full_name, channel.topic
            assert len(UnknownFieldSet(pb)) == 0 and pb.SerializeToString(deterministic=True) == msg.data, channel.topic
            out.setdefault(channel.topic, []).append((msg.log_time, pb))
            n += 1
        assert n == reader.get_summary().statistics.message_count > 0
    return out


def ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def check_export(src: list[tuple[int, object]], got: dict[str, list]) -> None:
    """The export holds each frame once, each result as annotations on its frame, each decision as a Log."""
    # frames: sensing's replies, or the first request carrying one inline; by (seq, digest)
    frames: dict[tuple, tuple[int, m.CameraFrame]] = {}
    req_frame: dict[str, tuple] = {}
    for t, msg in src:
        if isinstance(msg, m.CameraFrame):
            frames.setdefault((msg.seq, msg.digest), (t, msg))
        elif isinstance(msg, (m.DetectRequest, m.TraceRequest, m.CagePinchRequest)):
            f = msg.frame
            req_frame[msg.id] = (f.seq, f.digest)
            if isinstance(f, m.CameraFrame):
                frames.setdefault((f.seq, f.digest), (t, f))
    assert frames
    order = sorted(frames.values(), key=lambda x: x[0])
    assert len(got["/camera/rgb"]) == len(got["/camera/depth"]) == len(got["/camera/calibration"]) == len(order)
    for (t, f), (lt, rgb), (_, depth), (_, cal) in zip(order, got["/camera/rgb"], got["/camera/depth"],
                                                        got["/camera/calibration"]):
        h, w, _ = f.rgb.shape
        assert lt == t == ns(rgb.timestamp) == ns(depth.timestamp) == ns(cal.timestamp)
        assert (rgb.width, rgb.height, rgb.encoding, rgb.step, rgb.frame_id) == (w, h, "rgb8", 3 * w, "camera")
        assert np.array_equal(np.frombuffer(rgb.data, np.uint8).reshape(h, w, 3), f.image())
        assert (depth.width, depth.height, depth.frame_id) == (w, h, "camera")
        if depth.encoding == "16UC1":  # millimetres, as they travelled
            assert f.depth_unit == 0.001 and depth.step == 2 * w
            assert np.array_equal(np.frombuffer(depth.data, "<u2").reshape(h, w), f.depth.numpy())
        else:
            assert depth.encoding == "32FC1" and depth.step == 4 * w
            assert np.array_equal(np.frombuffer(depth.data, "<f4").reshape(h, w), f.depth_m())
        K = f.intrinsics
        assert (cal.width, cal.height, cal.frame_id) == (K.width, K.height, "camera")
        assert list(cal.K) == [K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1]
        assert list(cal.P) == [K.fx, 0, K.cx, 0, 0, K.fy, K.cy, 0, 0, 0, 1, 0]
    frame_ts = {k: t for k, (t, _) in frames.items()}

    LOOP, STRIP, POINTS = 2, 3, 1  # foxglove.PointsAnnotation.Type
    dets = [(t, r) for t, r in src if isinstance(r, m.DetectResult)]
    traces = [(t, r) for t, r in src if isinstance(r, m.TraceResult)]
    cps = [(t, r) for t, r in src if isinstance(r, m.CagePinchResult)]
    assert dets and traces and cps
    assert len(got["/camera/detections"]) == len(dets)
    for (t, r), (lt, ann) in zip(dets, got["/camera/detections"]):
        boxes = r.boxes + r.possible_knots
        labels = [f"{b.cls} {b.score:.3f}" for b in r.boxes] + [f"possible knot {b.score:.2f}" for b in r.possible_knots]
        assert lt == t and len(ann.points) == len(ann.texts) == len(boxes) > 0
        assert [x.text for x in ann.texts] == labels
        for b, p in zip(boxes, ann.points):
            x0, y0, x1, y1 = b.box
            assert p.type == LOOP and [(q.x, q.y) for q in p.points] == [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
            assert ns(p.timestamp) == ns(ann.timestamp) == frame_ts[req_frame[r.id]]
    seen: Counter = Counter()  # the traces message of a frame holds all its traces so far
    assert len(got["/camera/traces"]) == len(traces)
    for (t, r), (lt, ann) in zip(traces, got["/camera/traces"]):
        key = req_frame[r.id]
        seen[key] += len(r.paths)
        assert lt == t and ns(ann.timestamp) == frame_ts[key] and len(ann.points) == seen[key] > 0
        assert all(p.type == STRIP for p in ann.points)
        assert [[(q.x, q.y) for q in p.points] for p in ann.points[-len(r.paths):]] == [list(map(tuple, p)) for p in r.paths]
    assert len(got["/camera/cagepinch"]) == len(cps)
    for (t, r), (lt, ann) in zip(cps, got["/camera/cagepinch"]):
        assert lt == t and ns(ann.timestamp) == frame_ts[req_frame[r.id]]
        pts = [(q.x, q.y) for p in ann.points if p.type == POINTS for q in p.points]
        assert pts[-2:] == [tuple(r.cage), tuple(r.pinch)]
        assert any(r.status in x.text for x in ann.texts)

    decisions = [(t, d) for t, d in src if isinstance(d, m.PolicyDecision)]
    assert decisions and len(got["/log/decisions"]) == len(decisions)
    for (t, d), (lt, log) in zip(decisions, got["/log/decisions"]):
        assert lt == t == ns(log.timestamp) and log.level == 2  # INFO
        assert d.branch in log.message and d.primitive in log.message and f"step {d.step}" in log.message
    assert len(got["/log/motion"]) == sum(isinstance(x, m.PrimitiveResult) for _, x in src)
    assert len(got["/log/rollout"]) == sum(isinstance(x, m.RolloutStatus) for _, x in src)
    # every message at a log time of the recording
    times = {t for t, _ in src}
    assert all(lt in times for msgs in got.values() for lt, _ in msgs)


def test_export_of_the_fixture_decodes_message_by_message_as_foxglove_schemas(tmp_path):
    out = tmp_path / "fixture.foxglove.mcap"
    p = subprocess.run([PY, "-m", "sgtm", "replay", "export", str(FIXTURE), "--foxglove", str(out)], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "/camera/rgb" in p.stdout and "/log/decisions" in p.stdout
    got = decoded(out)
    check_export(source(FIXTURE), got)
    assert got["/camera/depth"][0][1].encoding == "32FC1"  # the fixture's depth is float32 metres
    with open(out, "rb") as f:  # the run's metadata comes along
        meta = {r.name: r.metadata for r in make_reader(f).iter_metadata()}
    assert meta["sgtm.run"]["cell"] == "fixture" and meta["sgtm.export"]["cell"] == "fixture"


def by_reference(dst) -> None:
    """The fixture as today's stack records it: sensing's frame with whole-mm uint16 depth and its
    digest, the perception requests referring to it; and, so that more than one of each is
    drawn, a possible knot in the detection and a second trace (two paths) on the same frame."""
    sink = McapSink(str(dst))
    frames: dict[int, m.CameraFrame] = {}
    for r in Recording(str(FIXTURE)):
        msg = codec.decode(r.data, AnyMessage)
        extra = None
        if isinstance(msg, m.CameraFrame):
            mm = np.round(msg.depth_m().astype(np.float64) * 1000) / 1000  # whole millimetres: 16-bit, lossless
            msg = frames[msg.seq] = sensed(msgspec.structs.replace(msg, depth=m.Array.of(mm.astype(np.float32)), depth_unit=0.0,
                                                                   digest=""))
        elif isinstance(msg, (m.DetectRequest, m.TraceRequest, m.CagePinchRequest)):
            msg = msgspec.structs.replace(msg, frame=frames[msg.frame.seq].ref())
            if isinstance(msg, m.TraceRequest):
                extra = msgspec.structs.replace(msg, id=msg.id + "b")
        elif isinstance(msg, m.DetectResult):
            msg = msgspec.structs.replace(msg, possible_knots=[m.Box(cls="knot", box=(10.0, 20.0, 60.0, 90.0), score=0.4)])
        elif isinstance(msg, m.TraceResult):
            extra = msgspec.structs.replace(msg, id=msg.id + "b", status="TRACE_UNCERTAIN",
                                            paths=[msg.paths[0][::-1], msg.paths[0][:3]], best=1)
        sink.write(r.key, codec.encode(msg), r.log_time_ns, r.publish_time_ns)
        if extra is not None:
            sink.write(r.key, codec.encode(extra), r.log_time_ns + 1000, r.publish_time_ns + 1000)
    sink.close()


def test_export_resolves_frame_references_and_keeps_millimetre_depth_as_16UC1(tmp_path):
    src = tmp_path / "by_ref.mcap"
    by_reference(src)
    s = source(src)
    assert any(isinstance(x, m.DetectRequest) and isinstance(x.frame, m.FrameRef) for _, x in s)
    out = tmp_path / "by_ref.foxglove.mcap"
    counts = foxglove.export(str(src), str(out))
    assert counts["unmatched"] == 0
    got = decoded(out)
    check_export(s, got)
    assert [d.encoding for _, d in got["/camera/depth"]] == ["16UC1"]
    assert [len(a.points) for _, a in got["/camera/traces"]] == [1, 3]  # the frame's traces so far
    assert [len(a.points) for _, a in got["/camera/detections"]] == [3]


def test_results_whose_frame_was_not_recorded_are_counted_not_drawn(tmp_path):
    src, out = tmp_path / "late.mcap", tmp_path / "late.foxglove.mcap"
    sink = McapSink(str(src))  # as a recorder started after sensing's reply: requests and results only
    ref = m.FrameRef(seq=7, digest="0" * 32)
    box = m.Box(cls="knot", box=(1.0, 2.0, 3.0, 4.0), score=0.9)
    for i, (k, msg) in enumerate([
            ("detection/req", m.DetectRequest(id="d1", frame=ref)),
            ("detection/rep", m.DetectResult(id="d1", frame_seq=7, boxes=[box], threshold=0.5)),
            ("tracing/rep", m.TraceResult(id="t1", status="TRACE_CERTAIN", paths=[[(1.0, 2.0), (3.0, 4.0)]], best=0,
                                          end_box=(1.0, 2.0, 3.0, 4.0))),
            ("orchestrator/decision", m.PolicyDecision(step=0, branch="certain:cage-pinch", primitive="CagePinchDilation/1"))]):
        sink.write(f"sgtm/late/{k}", codec.encode(msg), 1_000_000_000 + i, 1_000_000_000 + i)
    sink.close()
    counts = foxglove.export(str(src), str(out))
    assert counts["unmatched"] == 2
    got = decoded(out)
    assert set(got) == {"/log/decisions"} and "certain:cage-pinch -> CagePinchDilation/1" in got["/log/decisions"][0][1].message


def run_export(*args) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "sgtm", "replay", "export", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("bad", ["missing", "not_mcap"])
def test_an_unreadable_input_is_one_line_and_exit_2(tmp_path, bad):
    src = tmp_path / "in.mcap"
    if bad == "not_mcap":
        src.write_bytes(b"not an mcap file")
    p = run_export(src, "--foxglove", tmp_path / "out.mcap")
    assert p.returncode == 2 and p.stderr.startswith("sgtm replay export: ") and p.stderr.count("\n") == 1, p.stderr
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.part").exists()


def test_an_existing_output_is_kept_unless_forced(tmp_path):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    p = run_export(FIXTURE, "--foxglove", out)
    assert p.returncode == 2 and "exists" in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert out.read_bytes() == b"keep me"
    p = run_export(FIXTURE, "--foxglove", out, "--force")
    assert p.returncode == 0, p.stderr[-2000:]
    assert len(decoded(out)["/camera/rgb"]) == 1


def test_an_export_that_fails_midway_leaves_no_file(tmp_path, monkeypatch):
    out = tmp_path / "out.mcap"

    def boom(self, service, msg, ns):
        if isinstance(msg, m.DetectResult):
            raise RuntimeError("boom")

    monkeypatch.setattr(foxglove._Writer, "record", boom)
    with pytest.raises(RuntimeError, match="boom"):
        foxglove.export(str(FIXTURE), str(out))
    assert list(tmp_path.iterdir()) == []
