"""The policy's traced topology (orchestrator/traced_topology.py): the knots of a traced path,
with over and under read from the depth. Frames are drawn from 3D centre lines with a
z-buffer, so the depth shows the upper strand at every crossing as a real camera would."""

from __future__ import annotations

import numpy as np

from orchestrator import pixels, traced_topology
from schemas import messages as m
from services import topology
from services.vision.scale import metres_per_pixel

from tests.orchestrator.drawn import F, Z, drawn_frame, loose_overhand, to_px  # noqa: F401


def same_picture_no_knot(P: np.ndarray) -> np.ndarray:
    """The same projection with each strand above every earlier one: always unknotted."""
    Q = P.copy()
    Q[:, 2] = 0.005 + 0.04 * np.linspace(0, 1, len(P))
    return Q


def test_a_traced_overhand_is_one_knot_with_its_box():
    P = loose_overhand()
    assert topology.count_knots(P).count == 1
    uv = to_px(P)
    t = traced_topology.read(drawn_frame(P), uv)
    assert t.knots == 1 and t.agreed and t.crossings >= 3 and t.ambiguous == 0
    (box,) = t.knot_boxes
    _, ((i0, i1),) = topology.knotted_cable(("overhand",), sizes=[0.13], length=1.6)
    body = uv[i0: i1 + 1]  # the knot's module, its loops with some lead-in either side
    bx0, by0, bx1, by1 = body[:, 0].min(), body[:, 1].min(), body[:, 0].max(), body[:, 1].max()
    assert bx0 - 10 <= box[0] and by0 - 10 <= box[1] and box[2] <= bx1 + 10 and box[3] <= by1 + 10
    assert (box[2] - box[0]) * (box[3] - box[1]) >= 0.5 * (bx1 - bx0) * (by1 - by0)


def test_the_same_picture_with_other_crossings_is_no_knot():
    # only the depth tells the two apart: the count follows the over/under it reads
    Q = same_picture_no_knot(loose_overhand())
    assert topology.count_knots(Q).count == 0
    t = traced_topology.read(drawn_frame(Q), to_px(Q))
    assert t.knots == 0 and t.crossings >= 3 and t.knot_boxes == []


def test_a_path_without_crossings_is_no_knot():
    P = np.column_stack([np.linspace(-0.3, 0.3, 50), 0.05 * np.sin(np.linspace(0, 3, 50)), np.full(50, 0.0035)])
    t = traced_topology.read(drawn_frame(P), to_px(P))
    assert (t.knots, t.crossings) == (0, 0)


def test_both_ways_round_must_read_a_knot():
    P = loose_overhand()
    frame, uv = drawn_frame(P), to_px(P)
    length = traced_topology.path_length_m(uv, metres_per_pixel(frame.depth_m(), F))
    a, b = uv[0], uv[-1]
    ends = [(a[0] - 8, a[1] - 8, a[0] + 8, a[1] + 8), (b[0] - 8, b[1] - 8, b[0] + 8, b[1] + 8)]
    # a path of the same length that crosses nothing: out to an apex beside the cable and back
    mid, d = (a + b) / 2, np.linalg.norm(b - a)
    half_px = length / (Z / F) / 2
    apex = mid + np.array([0.0, 1.0]) * np.sqrt(half_px**2 - (d / 2) ** 2)
    detour = [tuple(b), tuple(apex), tuple(a)]
    through = [tuple(p) for p in uv]

    def trace(paths_by_start):
        return lambda start, box: [paths_by_start[int(start[0] > (a[0] + b[0]) / 2)]]

    t = traced_topology.between_endpoints(frame, ends, trace([through, through[::-1]]), length)
    assert t is not None and t.knots == 1
    t = traced_topology.between_endpoints(frame, ends, trace([through, detour]), length)
    assert t is not None and t.knots == 0
    # but the two disagree: that proves nothing either way
    assert not t.proves_unknotted and t.readings_disagree
    # a path far from the cable's length is no reading at all
    assert traced_topology.between_endpoints(frame, ends, trace([through, through[::-1]]), 1.5 * length) is None


def test_the_check_of_a_detection_traces_between_its_two_best_endpoints():
    P = loose_overhand()
    frame, uv = drawn_frame(P), to_px(P)
    length = traced_topology.path_length_m(uv, metres_per_pixel(frame.depth_m(), F))
    a, b = uv[0], uv[-1]
    box = lambda p: (float(p[0] - 8), float(p[1] - 8), float(p[0] + 8), float(p[1] + 8))  # noqa: E731
    centre = lambda bx: ((bx[0] + bx[2]) / 2, (bx[1] + bx[3]) / 2)  # noqa: E731
    decoy = (300.0, 20.0, 316.0, 36.0)  # a third, weaker endpoint box: never a start
    det = m.DetectResult(id="d", frame_seq=0, threshold=0.99, boxes=[
        m.Box(cls="endpoint", box=box(a), score=0.999), m.Box(cls="knot", box=decoy, score=0.999),
        m.Box(cls="endpoint", box=decoy, score=0.991), m.Box(cls="endpoint", box=box(b), score=0.995)])
    starts = []

    def trace(start, target_box):
        starts.append(start)
        return [[tuple(p) for p in (uv if start == centre(box(a)) else uv[::-1])]]

    t = traced_topology.of_detection(frame, det, trace, length)
    assert t is not None and t.knots == 1
    assert sorted(starts) == sorted([centre(box(a)), centre(box(b))])
    one = m.DetectResult(id="d", frame_seq=0, threshold=0.99, boxes=det.boxes[:2])
    assert traced_topology.of_detection(frame, one, trace, length) is None


def test_the_tracer_in_cable_mode_runs_the_whole_loose_knot():
    from services.tracing.tracer import Tracer

    P = loose_overhand()
    frame, uv = drawn_frame(P), to_px(P)
    length = traced_topology.path_length_m(uv, metres_per_pixel(frame.depth_m(), F))
    end = (uv[-1][0] - 8, uv[-1][1] - 8, uv[-1][0] + 8, uv[-1][1] + 8)
    out = Tracer().trace(frame.image(), tuple(uv[0]), "cable", [end], Z / F)
    path = traced_topology.whole_cable_path(frame, [p.points for p in out.paths], end, length)
    assert path is not None
    t = traced_topology.read(frame, path)
    assert t.knots == 1


def test_the_tracer_in_cable_mode_goes_on_past_the_other_end():
    from services.tracing.tracer import Tracer

    # the cable runs past its own far end (2.5 cm beside it), loops round, and comes back to it
    th = np.radians(np.linspace(-90, 180, 90))
    P = np.vstack([np.column_stack([np.linspace(-0.3, 0.1, 60), np.zeros(60)]),
                   np.column_stack([0.1 + 0.15 * np.cos(th), 0.15 + 0.15 * np.sin(th)])[1:],
                   np.column_stack([np.linspace(-0.05, -0.1, 20), np.linspace(0.15, 0.025, 20)])[1:]])
    P = np.column_stack([P, np.full(len(P), 0.0035)])
    frame, uv = drawn_frame(P), to_px(P)
    mpp = metres_per_pixel(frame.depth_m(), F)
    length = traced_topology.path_length_m(uv, mpp)
    end = (uv[-1][0] - 12, uv[-1][1] - 12, uv[-1][0] + 12, uv[-1][1] + 12)
    assert any(traced_topology.path_length_m(uv[:i], mpp) < 0.5 * length and end[0] <= u <= end[2] and end[1] <= v <= end[3]
               for i, (u, v) in enumerate(uv[1:], 2))  # the first pass goes through the end's box
    out = Tracer().trace(frame.image(), tuple(uv[0]), "cable", [end], Z / F)
    path = traced_topology.whole_cable_path(frame, [p.points for p in out.paths], end, length)
    assert path is not None
    assert traced_topology.read(frame, path).knots == 0


def test_a_reading_with_ambiguous_crossings_proves_no_knot_only_if_every_way_is_unknotted():
    # the overhand's picture with every strand at one height: the depth tells no crossing apart
    P = loose_overhand()
    flat = P.copy()
    flat[:, 2] = 0.0035
    t = traced_topology.read(drawn_frame(flat), to_px(flat))
    assert t.ambiguous == t.crossings >= 3
    assert not t.proves_unknotted  # read the other way, its crossings make the overhand
    # a single curl, flat: one ambiguous crossing, unknotted whichever way it goes
    a = np.linspace(0, 2 * np.pi, 60)
    curl = np.vstack([np.column_stack([np.linspace(-0.3, 0.0, 30), np.zeros(30)]),
                      np.column_stack([0.1 * np.sin(a), 0.1 - 0.1 * np.cos(a)])[1:],
                      np.column_stack([np.linspace(0.0, 0.3, 30), np.linspace(0.0, -0.1, 30)])[1:]])
    curl = np.column_stack([curl, np.full(len(curl), 0.0035)])
    t = traced_topology.read(drawn_frame(curl), to_px(curl))
    assert t.crossings >= 1 and t.ambiguous >= 1 and t.knots == 0
    assert t.proves_unknotted
    # and the untangled picture read from the depth proves it
    Q = same_picture_no_knot(P)
    assert traced_topology.read(drawn_frame(Q), to_px(Q)).proves_unknotted


def crossing_strands(deg: float) -> np.ndarray:
    """Two straight strands crossing at `deg` degrees, the second 7 mm above the first, joined
    by a turn: out along one, back along the other."""
    s = np.linspace(-0.2, 0.2, 80)
    a = np.radians(deg)
    low = np.column_stack([s, np.zeros_like(s), np.full_like(s, 0.0035)])
    high = np.column_stack([s * np.cos(a), s * np.sin(a), np.full_like(s, 0.0105)])
    turn = np.column_stack([np.full(20, 0.2), np.linspace(0.0, 0.2 * np.sin(a), 20), np.full(20, 0.007)])
    return np.vstack([low, turn[1:-1], high[::-1]])


def test_passes_that_meet_at_a_shallow_angle_make_an_ambiguous_crossing():
    half = round(traced_topology.TANGENT_MM / traced_topology.STEP_MM)  # as `read` takes it
    for deg in (20, 60):
        P = crossing_strands(deg)
        q = traced_topology.resample(to_px(P), traced_topology.STEP_MM * pixels.px_per_mm(drawn_frame(P)))
        cr = topology.crossings(np.column_stack([q, np.zeros(len(q))]))
        assert len(cr) == 1
        assert abs(traced_topology.crossing_angle_deg(q, cr.s_i[0], cr.s_j[0], half) - deg) < 2
    # at 60 degrees the depth tells the passes apart; a minimum angle above it makes the crossing ambiguous
    frame, uv = drawn_frame(crossing_strands(60)), to_px(crossing_strands(60))
    assert [traced_topology.read(frame, uv, min_angle_deg=a).ambiguous for a in (0, 50, 70)] == [0, 0, 1]
    # at 20 degrees the upper strand covers the lower one along both passes: the depth alone cannot tell
    assert traced_topology.read(drawn_frame(crossing_strands(20)), to_px(crossing_strands(20))).ambiguous == 1
    # every crossing of the overhand's picture ambiguous: it no longer proves the cable unknotted
    Q = same_picture_no_knot(loose_overhand())
    assert traced_topology.read(drawn_frame(Q), to_px(Q)).proves_unknotted
    t = traced_topology.read(drawn_frame(Q), to_px(Q), min_angle_deg=90)
    assert t.ambiguous == t.crossings >= 3 and not t.proves_unknotted
