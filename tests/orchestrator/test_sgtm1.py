"""SGTM 1.0's flow (orchestrator/sgtm1.py) on scripted perception replies and motion results:
cage-cage untangling on whatever the network says, the low Reidemeister move, the physical
trace's three endings, shaking when progress is difficult."""

from __future__ import annotations

import numpy as np
from msgspec.structs import replace

from orchestrator.config import POLICIES, policy_config
from orchestrator.rollout import make_policy
from orchestrator.sgtm1 import Sgtm1Policy
from schemas import messages as m
from tests.orchestrator.test_policy import CABLE, KNOT, LEFT_END, RIGHT_END, ScriptedCell, cp_result, refuse_untangling_for_reach, \
    synthetic_frame, trace, whole_cable_traces


def slide_motion(**outcome):
    """Motion that runs every command and ends a physical trace as told."""
    def motion(cmd):
        tag = cmd.__struct_config__.tag
        slide = m.SlideOutcome(point=tuple(cmd.cage[:2]) + (0.04,), **outcome) if tag == "PhysicalTrace/1" else None
        return m.PrimitiveResult(id="", primitive=tag, status="ok", slide=slide)
    return motion


def policy(cell, **settings) -> Sgtm1Policy:
    p = make_policy(cell, "sgtm1", 1_000_000, settings)
    assert isinstance(p, Sgtm1Policy)
    return p


def test_a_knot_is_untangled_cage_cage_whatever_the_trace_and_network_say():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]],
                        traces=[trace("TRACE_UNCERTAIN", length=0.4), trace("TRACE_UNCERTAIN", length=0.6)],
                        cagepinch=cp_result("NETWORK_UNCERTAIN"))
    out = policy(cell).step(0)
    assert out.decision.branch == "knot:cage-cage"
    (cmd,) = cell.commands
    assert isinstance(cmd, m.CageCageDilation)
    assert cmd.separation_m >= 0.4 + POLICIES["sgtm1"].separation_margin_m - 1e-9  # the shorter trace's length
    assert cell.cp_members == [0]  # one network, its points not gated
    assert out.decision.knot_box == KNOT.box and out.decision.knots_seen == 1


def test_a_cage_cage_refused_as_out_of_reach_drags_the_knot_toward_the_middle():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]], traces=[trace(), trace()],
                        cagepinch=cp_result(), motion=refuse_untangling_for_reach)
    out = policy(cell).step(0)
    assert [type(c) for c in cell.commands] == [m.CageCageDilation, m.Exposure]
    assert out.primitives == ["Exposure/1"] and out.decision.branch == "knot-out-of-reach:exposure"


def test_no_knot_lays_out_low_then_traces_physically_and_the_end_through_is_done():
    ends = [LEFT_END, RIGHT_END]
    cell = ScriptedCell(synthetic_frame(CABLE), [ends, ends], traces=whole_cable_traces(),
                        motion=slide_motion(length_m=2.5, stopped=False, reached_end=True))
    pol = policy(cell)
    first = pol.step(0)
    assert first.decision.branch == "no-knot:reidemeister" and not first.done
    (rm,) = cell.commands
    assert isinstance(rm, m.ReidemeisterMove) and not rm.layout and rm.lift_m == 0.02
    out = pol.step(1)
    assert out.done and out.decision.branch == "no-knot:physical-trace:done"
    pt = cell.commands[-1]
    assert isinstance(pt, m.PhysicalTrace)
    hold, cage = np.array(pt.hold), np.array(pt.cage)
    # held by an end, caged a little further along the cable
    assert abs(abs(hold[0]) - 0.3) < 0.06
    assert 0.05 < np.linalg.norm(cage[:2] - hold[:2]) < 0.09


def test_a_knot_that_stops_the_trace_is_untangled_where_it_stopped():
    ends = [LEFT_END, RIGHT_END]
    cell = ScriptedCell(synthetic_frame(CABLE), [ends, ends, ends], traces=whole_cable_traces() + [trace(), trace()],
                        cagepinch=cp_result(), motion=slide_motion(length_m=0.8, stopped=True, reached_end=False))
    pol = policy(cell)
    pol.step(0)
    out = pol.step(1)
    assert not out.done and out.decision.branch == "no-knot:physical-trace:knot"
    stop = np.array(cell.commands[-1].cage[:2])
    out = pol.step(2)  # the detector sees no knot, but the slide stopped at one
    assert out.decision.branch == "knot:cage-cage" and "where the physical trace stopped" in out.decision.detail
    assert isinstance(cell.commands[-1], m.CageCageDilation)
    from orchestrator import pixels
    u, v = pixels.to_pixel(cell.f, np.array([*stop, 0.0]))
    b = out.decision.knot_box
    assert b[0] < u < b[2] and b[1] < v < b[3]


def test_an_inconclusive_trace_lays_the_cable_out_again():
    ends = [LEFT_END, RIGHT_END]
    cell = ScriptedCell(synthetic_frame(CABLE), [ends, ends, ends], traces=whole_cable_traces(),
                        motion=slide_motion(length_m=0.3, stopped=False, reached_end=False))
    pol = policy(cell)
    pol.step(0)
    out = pol.step(1)
    assert not out.done and "inconclusive" in out.decision.detail
    assert pol.step(2).decision.branch == "no-knot:reidemeister"


def test_untangling_without_fewer_knots_shakes_after_shake_after_actions():
    cell = ScriptedCell(synthetic_frame(CABLE), [], cagepinch=cp_result())
    pol = policy(cell, shake_after=2)
    branches = []
    for k in range(3):
        cell.detections, cell.traces = [[LEFT_END, RIGHT_END, KNOT]], [trace(), trace()]
        branches.append(pol.step(k).decision.branch)
    assert branches == ["knot:cage-cage", "knot:cage-cage", "no-progress:shake"]
    shake = cell.commands[-1]
    assert isinstance(shake, m.Shake) and shake.amplitude_m == POLICIES["sgtm1"].shake_amplitude_m
    # the same seed shakes the same way
    again = ScriptedCell(synthetic_frame(CABLE), [], cagepinch=cp_result())
    pol2 = policy(again, shake_after=2)
    for k in range(3):
        again.detections, again.traces = [[LEFT_END, RIGHT_END, KNOT]], [trace(), trace()]
        pol2.step(k)
    assert again.commands[-1] == shake


def test_sgtm1_settings_are_checked():
    import pytest

    assert policy_config("sgtm1", {"shake_after": 5}).shake_after == 5
    with pytest.raises(ValueError, match="no setting"):
        policy_config("sgtm2", {"shake_after": 5})  # SGTM 2.0 does not shake
    assert replace(m.PhysicalTrace(id="", hold=(0, 0, 0), cage=(0.1, 0, 0)), stroke_m=0.2).stroke_m == 0.2
