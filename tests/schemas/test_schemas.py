"""The codec: typed round trips, plain-msgpack maps, clear errors, JSON Schemas, keys."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

import schemas as s
from schemas import keys
from schemas.jsonschema import schema_bytes


def frame(h=48, w=64, seq=7) -> s.CameraFrame:
    rng = np.random.default_rng(0)
    return s.CameraFrame(
        seq=seq,
        rgb=s.Array.of(rng.integers(0, 255, (h, w, 3), dtype=np.uint8)),
        depth=s.Array.of(rng.random((h, w), dtype=np.float32)),
        intrinsics=s.Intrinsics(width=w, height=h, fx=500.0, fy=500.0, cx=w / 2, cy=h / 2),
        camera_pose=np.eye(4).tolist(),
        source="test",
    )


EXAMPLES = [
    frame(),
    s.FrameRequest(id="a:1"),
    s.DetectRequest(id="a:2", frame=frame()),
    s.FrameRef(seq=7, digest="0f" * 16),
    s.DetectRequest(id="a:2b", frame=s.FrameRef(seq=7, digest="0f" * 16)),
    s.DetectResult(id="a:2", frame_seq=7, boxes=[s.Box(cls="knot", box=(1, 2, 30, 40), score=0.995)], threshold=0.99,
                   possible_knots=[s.Box(cls="knot", box=(50, 2, 80, 40), score=0.7)]),
    s.TraceRequest(id="a:3", frame=frame(), start=(3.0, 4.0), mode="knot", targets=[s.Box("knot", (1, 2, 3, 4), 0.99)],
                   possible_knots=[s.Box("knot", (5, 6, 7, 8), 0.6)]),
    s.TraceResult(id="a:3", status="TRACE_CERTAIN", paths=[[(1.0, 2.0), (3.0, 4.0)]], best=0, end_box=(3, 4, 3, 4)),
    s.CagePinchRequest(id="a:4", frame=frame(), crop_box=(0, 0, 32, 32), trace_tail=[(0.0, 1.0)]),
    s.CagePinchResult(id="a:4", status="NETWORK_UNCERTAIN", cage=(1, 2), pinch=(3, 4), cage_score=0.4,
                      pinch_score=0.5, kappa=0.35, heatmaps=s.Array.of(np.zeros((2, 8, 8), np.float32))),
    s.CagePinchDilation(id="a:5", cage=(0.1, 0.0, 0.0), pinch=(0.0, 0.1, 0.0), separation_m=0.4),
    s.PartialCagePinchDilation(id="a:6", cage=(0.1, 0.0, 0.0), pinch=(0.0, 0.1, 0.0)),
    s.ReidemeisterMove(id="a:7", left_grasp=(-0.3, 0, 0), right_grasp=(0.3, 0, 0)),
    s.IncrementalReidemeisterStage(id="a:8", left_grasp=(-0.3, 0, 0), right_grasp=(0.3, 0, 0), stage=1),
    s.Exposure(id="a:9", grasp=(0.55, 0.3, 0), target=(0, 0, 0)),
    s.CageCageDilation(id="a:14", a=(0.1, 0.0, 0.0), b=(0.0, 0.1, 0.0), separation_m=0.5),
    s.Shake(id="a:15", grasp=(0.1, 0.0, 0.0), place=(0.0, -0.05, 0.02), seed=3),
    s.PhysicalTrace(id="a:16", hold=(0.2, 0.0, 0.0), cage=(0.13, 0.0, 0.0)),
    s.PrimitiveResult(id="a:16", primitive="PhysicalTrace/1", status="ok", robot_time_s=40.0,
                      slide=s.SlideOutcome(length_m=0.8, stopped=True, reached_end=False, point=(0.13, 0.0, 0.04))),
    s.ResetWorld(id="a:10", tier=2, seed=1_000_001),
    s.EmergencyStop(stamp_ns=5, reason="operator", sender="stop"),
    s.ResetPending(id="o:3", tier=1, seed=1_000_000, timeout_s=600.0),
    s.ResetConfirmed(id="o:3", confirmed=True, sender="client"),
    s.MotionHalted(stop_stamp_ns=5, halted_ns=9, halted=True, during_motion=True, backend="mujoco"),
    s.PrimitiveResult(id="a:10", primitive="ResetWorld/1", status="ok", robot_time_s=0.0),
    s.SimState(seq=1, sim_time_s=2.5, tier=1, seed=3, cable=s.Array.of(np.zeros((141, 3))),
               state={"qpos": s.Array.of(np.zeros(10)), "mocap_pos": s.Array.of(np.zeros((2, 3)))}),
    s.RobotState(seq=1, time_s=2.5, joint_names=[f"j{k}" for k in range(14)], joints=[0.1] * 14, joints_valid=(True, False),
                 gripper_width_m=(0.024, 0.008), gripper_mode=("open", "pinch"), tool_pos=((-0.2, 0.0, 0.1), (0.2, 0.0, 0.1)),
                 tool_quat=((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))),
    s.GroundTruth(seq=1, sim_time_s=2.5, knots=1, knots_agreed=True,
                  knot_list=[s.KnotTruth(kind="overhand", arc=(10, 40), cage=(0, 0, 0), pinch=(0, 0, 0))],
                  endpoints=[(0, 0, 0), (1, 0, 0)]),
    s.PolicyDecision(step=3, branch="knots:trace-certain:network-certain", primitive="CagePinchDilation/1",
                     uncertainty=s.Uncertainty(trace="TRACE_CERTAIN", network="NETWORK_CERTAIN")),
    s.RolloutStatus(cell="c", tier=1, seed=1, policy="sgtm2", state="running"),
    s.RunRollout(id="a:13", tier=2, seed=1_000_002, policy="sgtm2-u", max_steps=3),
    s.RolloutReport(id="a:13", cell="c", tier=2, seed=1_000_002, policy="sgtm2-u", state="done", untangled=True,
                    done=True, knots_initial=2, knots_over_time=[(0.0, 2), (40.5, 1), (90.0, 0)], robot_time_s=120.0,
                    wall_time_s=70.0, actions=4, done_time_s=120.0,
                    steps=[s.StepRecord(step=0, branch="certain:cage-pinch", primitives=["CagePinchDilation/1"],
                                        robot_time_s=12.0, wall_time_s=6.0)],
                    calls={"detection": 5}),
    s.ErrorReply(id="a:11", service="detection", reason="boom"),
    s.Ping(id="a:12"),
    s.Pong(id="a:12", service="detection"),
]


def test_a_frame_travels_inline_or_by_reference_and_its_depth_as_uint16():
    from services.sensing.frames import digest, frame_message

    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    K = (500.0, 500.0, 32.0, 24.0)
    mm = (rng.integers(0, 3000, (48, 64)) * 0.001).astype(np.float32)  # a RealSense: whole millimetres
    f = frame_message(3, rgb, mm, K, np.eye(4), "test")
    assert f.depth.dtype == "<u2" and f.depth_unit == 0.001
    assert np.abs(f.depth_m() - mm).max() <= 1e-6  # nothing lost but float32's own rounding
    sub = (1.0 + rng.normal(0, 0.004, (48, 64))).astype(np.float32)  # sub-millimetre depth (the PhoXi)
    g = frame_message(3, rgb, sub, K, np.eye(4), "test")
    assert g.depth.dtype == "<u2" and g.depth_unit == 0.0001 and np.abs(g.depth_m() - sub).max() <= 0.5e-4 + 1e-6
    far = np.full((48, 64), 7.0, np.float32)  # past 6.55 m: float32 metres
    assert frame_message(3, rgb, far, K, np.eye(4), "test").depth.dtype == "<f4"
    assert f.digest == digest(f) and len(f.digest) == 32 and f.digest != g.digest
    assert frame_message(4, rgb, mm, K, np.eye(4), "test").digest != f.digest  # the seq counts
    for fr in (f, f.ref()):
        back = s.decode(s.encode(s.DetectRequest(id="x", frame=fr)), s.DetectRequest).frame
        assert type(back) is type(fr) and (back.seq, back.digest) == (3, f.digest)
    with pytest.raises(ValueError, match="no digest"):
        frame().ref()


def test_a_grey_image_travels_as_one_channel_and_comes_back_as_three():
    from services.sensing.frames import frame_message

    rng = np.random.default_rng(2)
    grey = rng.integers(0, 255, (48, 64, 1), dtype=np.uint8)
    depth = np.ones((48, 64), np.float32)
    K = (500.0, 500.0, 32.0, 24.0)
    f = frame_message(1, np.repeat(grey, 3, axis=2), depth, K, np.eye(4), "test")  # a PhoXi: grey in three channels
    assert f.rgb.shape == [48, 64, 1] and np.array_equal(f.image(), np.repeat(grey, 3, axis=2))
    colour = np.repeat(grey, 3, axis=2)
    colour[0, 0, 1] ^= 1  # one pixel not grey: all three channels travel
    g = frame_message(1, colour, depth, K, np.eye(4), "test")
    assert g.rgb.shape == [48, 64, 3] and np.array_equal(g.image(), colour) and g.digest != f.digest


def test_every_type_has_an_example():
    assert {type(m) for m in EXAMPLES} == set(s.ALL_MESSAGES)


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_and_plain_msgpack_map(msg):
    data = s.encode(msg)
    assert s.decode(data, type(msg)) == msg
    plain = msgpack.unpackb(data)
    # the documented map: the type tag, then exactly the declared fields
    assert plain["type"] == type(msg).__struct_config__.tag
    assert set(plain) == {"type", *type(msg).__struct_fields__}
    # every field is described by the type's JSON Schema
    schema = json.loads(schema_bytes(type(msg)))
    props = schema["$defs"][type(msg).__name__]["properties"]
    assert set(props) == set(plain)


def test_arrays_are_raw_bytes_with_dtype_and_shape():
    f = frame(h=4, w=5)
    plain = msgpack.unpackb(s.encode(f))
    assert plain["depth"]["dtype"] == "<f4" and plain["depth"]["shape"] == [4, 5]
    assert isinstance(plain["depth"]["data"], bytes) and len(plain["depth"]["data"]) == 4 * 5 * 4
    back = np.frombuffer(plain["rgb"]["data"], dtype=plain["rgb"]["dtype"]).reshape(plain["rgb"]["shape"])
    np.testing.assert_array_equal(back, f.image())


def test_big_endian_arrays_are_stored_little_endian():
    a = np.arange(6, dtype=">f4").reshape(2, 3)
    arr = s.Array.of(a)
    assert arr.dtype == "<f4"
    np.testing.assert_array_equal(arr.numpy(), a)


@pytest.mark.parametrize(
    "payload, field, words",
    [
        ({"type": "DetectResult/1", "id": "x", "frame_seq": "seven", "boxes": [], "threshold": 0.99}, "frame_seq", "int"),
        ({"type": "DetectResult/1", "id": "x", "frame_seq": 1, "boxes": [{"cls": "plug", "box": [0, 0, 1, 1], "score": 1}],
          "threshold": 0.99}, "boxes[0].cls", "plug"),
        ({"type": "DetectResult/1", "id": "x", "boxes": [], "threshold": 0.99}, "", "frame_seq"),
        ({"type": "PolicyDecision/1", "step": 1, "branch": "b", "primitive": ""}, "type", "PolicyDecision/1"),
        ({"type": "DetectResult/1", "id": "x", "frame_seq": 1, "boxes": [], "threshold": 0.99, "extra": 1}, "", "extra"),
    ],
)
def test_bad_payload_raises_one_clear_error_naming_type_and_field(payload, field, words):
    with pytest.raises(s.SchemaError) as e:
        s.decode(msgpack.packb(payload), s.DetectResult)
    assert e.value.type_name == "DetectResult"
    assert e.value.field == field
    assert words in str(e.value) and "DetectResult" in str(e.value)


def test_array_with_wrong_byte_count_is_rejected():
    bad = msgpack.unpackb(s.encode(frame(h=2, w=2)))
    bad["depth"]["data"] = bad["depth"]["data"][:-1]
    with pytest.raises(s.SchemaError) as e:
        s.decode(msgpack.packb(bad), s.CameraFrame)
    assert e.value.field == "depth" and "bytes" in e.value.problem


def test_garbage_is_a_schema_error_not_a_crash():
    with pytest.raises(s.SchemaError) as e:
        s.decode(b"\xc1\x00garbage", s.FrameRequest)
    assert "FrameRequest" in str(e.value) and "MessagePack" in str(e.value)
    assert s.peek(b"\xc1garbage") == s.codec.Header()


def test_peek_reads_header_without_the_rest():
    h = s.peek(s.encode(s.DetectRequest(id="q:1", frame=frame(), stamp_ns=42)))
    assert (h.type, h.id, h.stamp_ns) == ("DetectRequest/1", "q:1", 42)


def test_keys_are_built_in_one_place():
    assert keys.key("cell0", "detection", "req") == "sgtm/cell0/detection/req"
    assert keys.parse("sgtm/cell0/detection/rep") == ("cell0", "detection", "rep")
    assert keys.parse("other/x") is None
    assert keys.with_cell("sgtm/a/motion/state", "b") == "sgtm/b/motion/state"
    assert keys.type_of("sgtm/a/motion/state") is s.SimState
    assert keys.type_of("sgtm/a/nothing/here") is None
    for bad in ["", "a/b", "*", "**", "a b", "$x"]:
        with pytest.raises(ValueError):
            keys.key(bad, "detection", "req")


def test_every_declared_key_type_has_a_json_schema():
    for service, topics in keys.TOPICS.items():
        for topic, t in topics.items():
            schema = json.loads(schema_bytes(t))
            assert schema["$schema"].startswith("https://json-schema.org/")
            assert "$defs" in schema, (service, topic)
