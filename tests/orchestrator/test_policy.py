"""Every branch of the SGTM 2.0 policy and of its ablation, driven by scripted perception
replies on a synthetic overhead frame (a white cable drawn on a dark table, seen straight down
from 1.2 m), so each test knows which branch must be taken and checks the command sent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from msgspec.structs import replace

from orchestrator import pixels
from orchestrator.policy import POLICIES, Policy
from schemas import Array
from schemas import messages as m
from services.robot import reachable

W, H, F, Z = 640, 480, 500.0, 1.2


def world_to_px(x: float, y: float) -> tuple[float, float]:
    return (x * F / Z + W / 2, -y * F / Z + H / 2)


def synthetic_frame(polyline_xy: list[tuple[float, float]], table_edge_y: float | None = None,
                    gripper_xy: tuple[float, float] | None = None) -> m.CameraFrame:
    """A 640x480 frame of a cable along `polyline_xy` (world metres) on the table (z = 0); with
    `table_edge_y`, the table ends there and the floor lies 0.75 m below beyond it; with
    `gripper_xy`, a white gripper 25 cm above the table there."""
    import cv2

    rgb = np.full((H, W, 3), 40, np.uint8)
    depth = np.full((H, W), Z, np.float32)
    if table_edge_y is not None:
        v_edge = int(round(world_to_px(0.0, table_edge_y)[1]))
        rgb[v_edge:], depth[v_edge:] = 20, Z + 0.75
    if polyline_xy:
        pts = np.array([world_to_px(x, y) for x, y in polyline_xy], np.int32)
        cv2.polylines(rgb, [pts], False, (235, 235, 235), 3)
    if gripper_xy is not None:
        u, v = map(int, world_to_px(*gripper_xy))
        rgb[v - 10: v + 10, u - 6: u + 6], depth[v - 10: v + 10, u - 6: u + 6] = 240, Z - 0.25
    pose = np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, Z], [0, 0, 0, 1]], float)
    return m.CameraFrame(seq=1, rgb=Array.of(rgb), depth=Array.of(depth),
                         intrinsics=m.Intrinsics(width=W, height=H, fx=F, fy=F, cx=W / 2, cy=H / 2),
                         camera_pose=pose.tolist())


def box_at(x: float, y: float, cls: str, half_px: float = 8, score: float = 0.999) -> m.Box:
    u, v = world_to_px(x, y)
    return m.Box(cls=cls, box=(u - half_px, v - half_px, u + half_px, v + half_px), score=score)


CABLE = [(-0.3, 0.0), (0.0, 0.05), (0.3, 0.0)]  # fully within reach
OFF_LEFT = [(-0.75, 0.1), (-0.4, 0.05), (0.0, 0.0)]  # leaves the image and the reach on the left
LEFT_END, RIGHT_END, KNOT = box_at(-0.3, 0.0, "endpoint"), box_at(0.3, 0.0, "endpoint"), box_at(0.0, 0.05, "knot", 20)


CABLE_LENGTH = sum(float(np.hypot(b[0] - a[0], b[1] - a[1])) for a, b in zip(CABLE, CABLE[1:]))
READ = dataclasses.replace(POLICIES["sgtm2"], cable_length_m=CABLE_LENGTH)  # CABLE is the whole cable


def whole_cable_traces() -> list[m.TraceResult]:
    """Cable-mode traces along all of CABLE, from the left end and from the right."""
    pts = [world_to_px(*p) for a, b in zip(CABLE, CABLE[1:]) for p in np.linspace(a, b, 30)]
    there = m.TraceResult(id="", status="TRACE_CERTAIN", paths=[pts], best=0, end_box=(0, 0, 1, 1), target=0)
    return [there, replace(there, paths=[pts[::-1]])]


def trace(status="TRACE_CERTAIN", target=0, length=0.35, end=(0.0, 0.05)) -> m.TraceResult:
    path = [world_to_px(-0.3, 0.0), world_to_px(*end)]
    return m.TraceResult(id="", status=status, paths=[path], best=0, end_box=(0, 0, 1, 1), target=target, length_m=length)


class ScriptedCell:
    """Perception replies from scripts; every command and decision kept."""

    def __init__(self, frame, detections, traces=(), cagepinch=None, motion=None):
        self.f = frame
        self.detections = list(detections)  # one list of boxes per detect call
        self.traces = list(traces)
        self.cp = cagepinch
        self.motion = motion or (lambda cmd: m.PrimitiveResult(id="", primitive=cmd.__struct_config__.tag, status="ok"))
        self.commands, self.decisions, self.detect_thresholds, self.cp_members, self.trace_modes = [], [], [], [], []

    def frame(self):
        return self.f

    def detect(self, frame, threshold=None):
        self.detect_thresholds.append(threshold)
        return m.DetectResult(id="", frame_seq=1, boxes=self.detections.pop(0) if self.detections else [], threshold=0.99)

    def trace(self, frame, start, mode, targets, possible_knots=()):
        self.trace_modes.append(mode)
        if mode == "endpoint":  # a grasp point 5 cm down the cable from the endpoint
            u, v = start
            return m.TraceResult(id="", status="TRACE_CERTAIN", paths=[[(u, v), (u + 20 * np.sign(W / 2 - u), v)]],
                                 best=0, end_box=(0, 0, 1, 1))
        return self.traces.pop(0)

    def cagepinch(self, frame, box, tail, members):
        self.cp_members.append(members)
        return self.cp

    def move(self, cmd):
        self.commands.append(cmd)
        return self.motion(cmd)

    def decide(self, d):
        self.decisions.append(d)


def cp_result(status="NETWORK_CERTAIN", cage=(-0.05, 0.05), pinch=(0.05, 0.05)) -> m.CagePinchResult:
    return m.CagePinchResult(id="", status=status, cage=world_to_px(*cage), pinch=world_to_px(*pinch),
                             cage_score=0.9, pinch_score=0.9 if status == "NETWORK_CERTAIN" else 0.2, kappa=0.35)


def step(cell, policy="sgtm2", k=0):
    return Policy(cell, POLICIES[policy], seed=1_000_000).step(k)


def test_no_endpoint_exposes_cable_that_leaves_the_workspace():
    cell = ScriptedCell(synthetic_frame(OFF_LEFT), [[]])
    out = step(cell)
    assert out.decision.branch == "no-endpoint:exposure"
    (cmd,) = cell.commands
    assert isinstance(cmd, m.Exposure)
    g, t = np.array(cmd.grasp), np.array(cmd.target)
    assert reachable(cmd.arm, g) and reachable(cmd.arm, t)
    assert g[0] < -0.3  # on the segment heading off the left edge
    assert np.linalg.norm(t[:2] - [0, 0.05]) < np.linalg.norm(g[:2] - [0, 0.05])  # pulled toward the centre


def test_cable_over_the_table_edge_is_pulled_back_from_the_edge():
    # the cable runs to the near edge of the table and hangs over it, out of view
    # (its other end is farther from the centre, and so is a gripper)
    cell = ScriptedCell(synthetic_frame([(-0.4, 0.3), (0.0, 0.1), (0.1, -0.36)], table_edge_y=-0.36,
                                        gripper_xy=(0.3, -0.3)), [[]])
    assert step(cell).decision.branch == "no-endpoint:exposure"
    (cmd,) = cell.commands
    g, t = np.array(cmd.grasp), np.array(cmd.target)
    assert g[1] < -0.30 and abs(g[0] - 0.1) < 0.03  # where the cable goes over the edge, not the gripper
    assert t[1] - g[1] > 0.4  # pulled far back onto the table, toward the centre and beyond


def test_cable_heaped_on_the_table_is_spread_from_its_rim():
    # all the cable within reach, ends hidden in a heap: pull a strand outward, away from the heap
    a = np.linspace(0, 4 * np.pi, 60)
    heap = [(0.05 * np.cos(t), 0.05 + 0.05 * np.sin(t)) for t in a]
    cell = ScriptedCell(synthetic_frame(heap, gripper_xy=(0.25, -0.3)), [[]])
    assert step(cell).decision.branch == "no-endpoint:exposure"
    (cmd,) = cell.commands
    g, t = np.array(cmd.grasp), np.array(cmd.target)
    assert abs(np.linalg.norm(g[:2] - [0, 0.05]) - 0.05) < 0.01  # on the heap's rim, not the gripper
    assert np.linalg.norm(t[:2] - [0, 0.05]) > np.linalg.norm(g[:2] - [0, 0.05]) + 0.1  # outward


def test_exposure_is_deterministic_per_seed_and_step():
    a, b = ScriptedCell(synthetic_frame(OFF_LEFT), [[]]), ScriptedCell(synthetic_frame(OFF_LEFT), [[]])
    step(a, k=3), step(b, k=3)
    assert a.commands == b.commands


def test_one_endpoint_and_no_knot_exposes():
    cell = ScriptedCell(synthetic_frame(OFF_LEFT), [[RIGHT_END]])
    assert step(cell).decision.branch == "one-endpoint-no-knot:exposure"
    assert isinstance(cell.commands[0], m.Exposure)


def test_two_endpoints_no_knot_verifies_with_views_and_says_done():
    ends = [LEFT_END, RIGHT_END]
    cell = ScriptedCell(synthetic_frame(CABLE), [ends, [], [], [], ends], traces=whole_cable_traces())
    out = Policy(cell, READ, seed=1_000_000).step(0)
    assert out.done and out.decision.branch == "no-knot:done"
    assert "traced topology: 0 knot(s)" in out.decision.uncertainty.observation
    stages = [c for c in cell.commands if isinstance(c, m.IncrementalReidemeisterStage)]
    assert [c.stage for c in stages] == [0, 1, 2, 3]
    assert stages[0].left_grasp[0] < 0 < stages[0].right_grasp[0]
    # a view after every stage (three on the way, one after the lay-out), every knot box asked for
    assert cell.detect_thresholds == [None, 0.02, 0.02, 0.02, 0.02]
    # grasps 5 cm down from each end, then the laid-out cable traced from either end to the other
    assert cell.trace_modes == ["endpoint", "endpoint", "cable", "cable"]


def test_a_verification_without_a_whole_cable_trace_is_done_again_then_the_views_decide():
    cell = ScriptedCell(synthetic_frame(CABLE), [])
    pol = Policy(cell, POLICIES["sgtm2"], seed=1_000_000)
    for k in range(3):  # the last view shows one endpoint: no whole-cable trace
        cell.detections = [[LEFT_END, RIGHT_END], [], [], [], [LEFT_END]]
        out = pol.step(k)
        if k < 2:
            assert not out.done and out.decision.branch == "no-knot:incremental-reidemeister:unproven"
            assert f"verifying again ({k + 1} of 2)" in out.decision.uncertainty.observation
    assert out.done and "no whole-cable trace" in out.decision.uncertainty.observation
    assert len([c for c in cell.commands if isinstance(c, m.IncrementalReidemeisterStage)]) == 12


def test_cable_over_the_table_edge_is_pulled_back_before_verifying():
    # two endpoints, no knot, but the cable's middle goes over the near edge of the table
    over = [(-0.3, 0.0), (0.0, -0.36), (0.3, 0.0)]
    frame = synthetic_frame(over, table_edge_y=-0.36)
    cell = ScriptedCell(frame, [[LEFT_END, RIGHT_END]])
    pol = Policy(cell, POLICIES["sgtm2"], seed=1_000_000)
    out = pol.step(0)
    assert out.decision.branch == "no-knot:cable-over-edge:exposure"
    (cmd,) = cell.commands
    assert isinstance(cmd, m.Exposure) and cmd.grasp[1] < -0.3 and cmd.target[1] > cmd.grasp[1] + 0.3
    # the third pull in a row is the last: then the cable is verified as it lies
    for k in (1, 2):
        cell.detections = [[LEFT_END, RIGHT_END]]
        assert pol.step(k).decision.branch == "no-knot:cable-over-edge:exposure"
    cell.detections = [[LEFT_END, RIGHT_END]]
    assert pol.step(3).decision.branch.startswith("no-knot:incremental-reidemeister")
    # the ablation verifies at once, as the paper's policy does
    cell = ScriptedCell(frame, [[LEFT_END, RIGHT_END]])
    assert step(cell, "sgtm2-u").decision.branch == "no-knot:done"


def test_views_combine_into_the_probability_of_a_knot():
    def verify(scores, cfg=dataclasses.replace(READ, proof_overrides_views=False)):
        views = [[LEFT_END, RIGHT_END] + ([box_at(0.0, 0.05, "knot", 20, score=x)] if x else []) for x in scores]
        cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END], *views], traces=whole_cable_traces())
        return Policy(cell, cfg, seed=1_000_000), cell

    pol, cell = verify([0.0, 0.3, 0.0, 0.0])  # P(knot) 0.3: sure enough
    assert pol.step(0).done
    pol, cell = verify([0.22, 0.22, 0.22, 0.22])  # no view is sure, together they doubt: 1 - 0.78^4 = 0.63
    out = pol.step(0)
    assert not out.done and out.decision.branch == "no-knot:incremental-reidemeister:knot-seen"
    assert "P(knot) 0.63" in out.decision.uncertainty.observation
    # next step: no knot at the operating threshold; the doubtful one is looked for lower, acted on
    cell.detections = [[LEFT_END, RIGHT_END], [box_at(0.0, 0.05, "knot", 20, score=0.22)]]
    cell.traces = [trace(), trace()]
    cell.cp = cp_result()
    out = pol.step(1)
    assert out.decision.branch == "certain:cage-pinch"
    assert cell.detect_thresholds[-2:] == [None, 0.1]
    # the whole-cable trace proves the laid-out cable unknotted: DONE over the doubting views
    pol, cell = verify([0.22, 0.22, 0.22, 0.5], READ)
    out = pol.step(0)
    assert out.done and out.decision.branch == "no-knot:done"
    assert "P(knot) 0.76 >= 0.5" in out.decision.uncertainty.observation
    assert "traced topology: 0 knot(s)" in out.decision.uncertainty.observation


def test_after_an_unproven_verification_a_knot_below_the_threshold_is_acted_on():
    # every view holds a loose knot at 0.14: P(knot) 0.45 < 0.5, and the last view shows one
    # endpoint, so no whole-cable trace proves the cable unknotted
    loose = box_at(0.0, 0.05, "knot", 20, score=0.14)
    views = [[LEFT_END, RIGHT_END, loose]] * 3 + [[LEFT_END, loose]]
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END], *views])
    pol = Policy(cell, POLICIES["sgtm2"], seed=1_000_000)
    out = pol.step(0)
    assert not out.done and out.decision.branch == "no-knot:incremental-reidemeister:unproven"
    # next step: no knot at the operating threshold; the loose one is looked for lower and acted on
    cell.detections = [[LEFT_END, RIGHT_END], [loose]]
    cell.traces = [trace(), trace()]
    cell.cp = cp_result()
    out = pol.step(1)
    assert out.decision.branch == "certain:cage-pinch" and "after a doubtful verification" in out.decision.detail
    assert cell.detect_thresholds[-2:] == [None, 0.1]


def test_ablation_looks_only_after_the_move():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END]])
    out = step(cell, "sgtm2-u")
    assert out.done
    assert cell.detect_thresholds == [None, None]  # the first view and the one after the lay-out
    assert len(cell.commands) == 4


def test_certain_trace_and_network_dilate_at_least_the_traced_length():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]],
                        traces=[trace(length=0.35), trace(length=0.5)], cagepinch=cp_result())
    out = step(cell)
    assert out.decision.branch == "certain:cage-pinch"
    assert out.decision.uncertainty.trace == "TRACE_CERTAIN" and out.decision.uncertainty.network == "NETWORK_CERTAIN"
    (cmd,) = cell.commands
    assert isinstance(cmd, m.CagePinchDilation)
    assert cmd.separation_m == pytest.approx(0.35 + 0.10)  # the shorter trace, plus the margin
    assert cmd.cage[0] == pytest.approx(-0.05, abs=0.01) and cmd.pinch[0] == pytest.approx(0.05, abs=0.01)
    assert cell.cp_members == [0]  # the whole ensemble


def test_refused_separation_is_retried_shorter():
    def motion(cmd):
        ok = cmd.separation_m <= 0.36
        return m.PrimitiveResult(id="", primitive="CagePinchDilation/1", status="ok" if ok else "error",
                                 reason="" if ok else "refused: the grippers cannot stand 0.50 m apart")
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]], traces=[trace(length=0.4), trace(status="TRACE_UNCERTAIN")],
                        cagepinch=cp_result(), motion=motion)
    out = step(cell)
    assert [round(c.separation_m, 2) for c in cell.commands] == [0.5, 0.45, 0.4, 0.35]
    assert out.primitives == ["CagePinchDilation/1"]  # one dilation ran; the refusals did not count


def test_a_refused_command_is_no_action():
    def refuse(cmd):
        return m.PrimitiveResult(id="", primitive=cmd.__struct_config__.tag, status="error", reason="refused: out of reach")
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END]], motion=refuse)
    out = step(cell)
    assert out.primitives == [] and not out.done and "out of reach" in out.decision.detail


def refuse_untangling_for_reach(cmd):
    """Motion whose exact IK refuses every untangling (the reach map said yes) and runs the rest."""
    tag = cmd.__struct_config__.tag
    if tag in ("CagePinchDilation/1", "PartialCagePinchDilation/1", "CageCageDilation/1"):
        return m.PrimitiveResult(id="", primitive=tag, status="error", reason="refused: pinch point [-0.377, 0.012, "
                                 "0.004] out of the right arm's joint limits (nearest tool pose 20 mm off, tilted 1 deg)")
    return m.PrimitiveResult(id="", primitive=tag, status="ok")


def test_an_untangling_refused_as_out_of_reach_drags_the_knot_toward_the_middle_in_the_same_step():
    for status, kind in (("NETWORK_CERTAIN", m.CagePinchDilation), ("NETWORK_UNCERTAIN", m.PartialCagePinchDilation)):
        cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]], traces=[trace(), trace()],
                            cagepinch=cp_result(status), motion=refuse_untangling_for_reach)
        out = step(cell)
        assert [type(c) for c in cell.commands] == [kind, m.Exposure], status
        assert out.primitives == ["Exposure/1"] and out.decision.branch == "knot-out-of-reach:exposure"
        assert "joint limits" in out.decision.detail
        assert [d.branch for d in cell.decisions][0] != "knot-out-of-reach:exposure"  # the refused one is published too
        pull = np.subtract(cell.commands[1].target[:2], cell.commands[1].grasp[:2])
        assert pull[1] < -0.05 and abs(pull[0]) < 0.03  # the knot (y = 0.05) dragged toward the middle (y = -0.05)


def test_an_untangling_refused_otherwise_is_no_action():
    def refuse(cmd):
        return m.PrimitiveResult(id="", primitive=cmd.__struct_config__.tag, status="error", reason="refused: lift 0.3 m outside [0, 0.2] m")
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]], traces=[trace(), trace()],
                        cagepinch=cp_result(), motion=refuse)
    out = step(cell)
    assert len(cell.commands) == 1 and out.primitives == [] and "lift 0.3 m" in out.decision.detail


def test_uncertain_network_partial_dilation_and_ablation_full():
    for policy, kind, members in (("sgtm2", m.PartialCagePinchDilation, 0), ("sgtm2-u", m.CagePinchDilation, 1)):
        cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]], traces=[trace(), trace()],
                            cagepinch=cp_result("NETWORK_UNCERTAIN"))
        out = step(cell, policy)
        assert isinstance(cell.commands[0], kind), policy
        assert cell.cp_members == [members]
        assert out.decision.uncertainty.network == "NETWORK_UNCERTAIN"


def test_uncertain_traces_reidemeister_with_two_endpoints_exposure_with_one():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]],
                        traces=[trace("TRACE_UNCERTAIN"), trace("TRACE_UNCERTAIN")])
    assert step(cell).decision.branch == "trace-uncertain:reidemeister"
    assert isinstance(cell.commands[0], m.ReidemeisterMove)
    cell = ScriptedCell(synthetic_frame(OFF_LEFT), [[box_at(0.0, 0.0, "endpoint"), KNOT]], traces=[trace("TRACE_UNCERTAIN")])
    assert step(cell).decision.branch == "trace-uncertain:exposure"
    assert isinstance(cell.commands[0], m.Exposure)


def test_ablation_acts_on_an_uncertain_trace():
    cell = ScriptedCell(synthetic_frame(CABLE), [[LEFT_END, RIGHT_END, KNOT]],
                        traces=[trace("TRACE_UNCERTAIN"), trace("TRACE_UNCERTAIN")], cagepinch=cp_result())
    out = step(cell, "sgtm2-u")
    assert out.decision.branch == "uncertain-ignored:cage-pinch" and out.decision.uncertainty.trace == "TRACE_UNCERTAIN"
    assert isinstance(cell.commands[0], m.CagePinchDilation)


def test_knot_out_of_reach_is_exposed_toward_the_middle():
    far = [(-0.3, 0.0), (0.2, 0.25), (0.55, 0.33)]
    cell = ScriptedCell(synthetic_frame(far), [[LEFT_END, box_at(0.55, 0.33, "knot", 16)]], traces=[trace(end=(0.55, 0.33))],
                        cagepinch=cp_result(cage=(0.52, 0.33), pinch=(0.58, 0.33)))
    out = step(cell)
    assert out.decision.branch == "knot-out-of-reach:exposure"
    (cmd,) = cell.commands
    assert isinstance(cmd, m.Exposure) and reachable(cmd.arm, cmd.grasp)
    assert np.linalg.norm(np.array(cmd.target[:2]) - [0, -0.05]) < np.linalg.norm(np.array(cmd.grasp[:2]) - [0, -0.05])


def test_nothing_to_act_on_is_a_decision_without_a_command():
    cell = ScriptedCell(synthetic_frame([]), [[]])
    out = step(cell)
    assert out.decision.branch == "no-endpoint:none" and out.decision.primitive == "" and not cell.commands


def test_a_knot_only_the_traced_topology_sees_withholds_done_and_is_acted_on():
    from tests.orchestrator.drawn import drawn_frame, loose_overhand, to_px

    P = loose_overhand()
    uv = to_px(P)
    ends = [m.Box(cls="endpoint", box=(u - 8, v - 8, u + 8, v + 8), score=0.999) for u, v in (uv[0], uv[-1])]
    end_to_end = m.TraceResult(id="", status="TRACE_CERTAIN", paths=[[tuple(map(float, p)) for p in uv]], best=0,
                               end_box=(0, 0, 1, 1), target=0, length_m=1.5)
    back = replace(end_to_end, paths=[end_to_end.paths[0][::-1]])  # traced from the other end
    # the detector sees the endpoints and no knot, in every view; this cable lies 1.5 m long
    cfg = dataclasses.replace(POLICIES["sgtm2"], cable_length_m=1.5)
    cell = ScriptedCell(drawn_frame(P), [ends, [], [], [], ends], traces=[end_to_end, back])
    pol = Policy(cell, cfg, seed=1_000_000)
    out = pol.step(0)
    assert not out.done and out.decision.branch == "no-knot:incremental-reidemeister:knot-traced"
    assert "traced topology: 1 knot(s)" in out.decision.uncertainty.observation
    assert cell.trace_modes[-2:] == ["cable", "cable"]  # from either endpoint to the other
    # next step: still no knot detected; the traced knot is traced to and acted on
    cell.detections = [ends]
    cell.traces = [trace(), trace()]
    cell.cp = cp_result()
    out = pol.step(1)
    assert out.decision.branch == "certain:cage-pinch"
    assert "1 from the traced topology" in out.decision.detail
    # a trace that does not run the cable's whole length proves nothing: the cable is verified
    # again, and then the views stand
    short = replace(end_to_end, paths=[end_to_end.paths[0][:40] + end_to_end.paths[0][-3:]])
    cell = ScriptedCell(drawn_frame(P), [], traces=[short] * 6)
    pol = Policy(cell, cfg, seed=1_000_000)
    for k in range(3):
        cell.detections = [ends, [], [], [], ends]
        out = pol.step(k)
    assert out.done and "no whole-cable trace" in out.decision.uncertainty.observation
    assert [d.branch for d in cell.decisions if d.branch.startswith("no-knot:incremental-reidemeister:")] == \
        ["no-knot:incremental-reidemeister:unproven"] * 2
    # and the ablation has no such check: the same views end in DONE
    cell = ScriptedCell(drawn_frame(P), [ends, ends], traces=[end_to_end])
    assert step(cell, "sgtm2-u").done


@pytest.mark.parametrize("end, why, says", [
    # by the near edge between the arms: the YuMi reaches it on the table, not at the height a
    # Reidemeister move lifts it to (its wrist would fold under the shoulder; the reach map)
    ((0.08, -0.355), "cannot-lift", "the right arm cannot lift its grasp"),
    # past the far edge of the right arm's reach; a pull of some other stretch of cable would leave it there
    ((0.36, 0.34), "out-of-reach", "the right arm cannot reach its grasp"),
])
def test_an_end_its_arm_cannot_use_is_pulled_in_by_the_cable_near_it(end, why, says):
    far_right = [end, (end[0] - 0.08, end[1]), (0.0, 0.1), (-0.3, 0.1)]
    ends = [box_at(*end, "endpoint"), box_at(-0.3, 0.1, "endpoint")]
    for policy in ("sgtm2", "sgtm2-u"):
        cell = ScriptedCell(synthetic_frame(far_right), [ends])
        out = step(cell, policy)
        assert out.decision.branch == f"no-knot:endpoint-{why}:exposure"
        assert says in out.decision.detail
        (cmd,) = cell.commands
        g, t = np.array(cmd.grasp), np.array(cmd.target)
        assert np.linalg.norm(g[:2] - np.array(end)) < 0.12  # by the cable near that end, toward the middle
        assert np.linalg.norm(t[:2] - [0.0, 0.05]) < np.linalg.norm(g[:2] - [0.0, 0.05]) - 0.2


def test_ends_lying_together_are_dragged_apart_before_both_arms_take_one_strand():
    # both ends 1.4 cm apart: the traces down the cable from them end at one point, and a
    # Reidemeister move would take one strand with both arms (a rollout's cable fell off the table)
    a, b = (0.10, 0.05), (0.11, 0.06)
    loop = [a, (-0.2, 0.12), (-0.2, -0.12), b]
    ends = [box_at(*a, "endpoint"), box_at(*b, "endpoint")]
    for policy in ("sgtm2", "sgtm1"):
        cell = ScriptedCell(synthetic_frame(loop), [ends])
        out = step(cell, policy)
        assert out.decision.branch == "no-knot:ends-together:exposure", policy
        assert "the endpoint grasps lie 1 cm apart" in out.decision.detail
        (cmd,) = cell.commands
        g, t = np.array(cmd.grasp), np.array(cmd.target)
        assert min(np.linalg.norm(g[:2] - np.array(p)) for p in (a, b)) < 0.02  # by one end itself
        assert min(np.linalg.norm(t[:2] - np.array(p)) for p in (a, b)) > 0.2  # dragged away from both
        assert reachable(cmd.arm, g) and reachable(cmd.arm, t)


def test_the_lay_out_is_narrowed_to_keep_its_ends_in_the_cameras_view():
    # the synthetic camera, straight down from 1.2 m: 640 px at f 500 see x within +-0.768 m,
    # wide enough for the 0.9 m spread; at f 1000, +-0.384 m: the ends go 0.08 m inside that
    wide = synthetic_frame(CABLE)
    lo, hi = pixels.view_x_range(wide, 0.05, 0.2)
    assert lo == pytest.approx(-0.768, abs=0.003) and hi == pytest.approx(0.766, abs=0.003)
    narrow = replace(wide, intrinsics=replace(wide.intrinsics, fx=1000.0, fy=1000.0))
    pol = Policy(None, POLICIES["sgtm2"], seed=1_000_000)
    assert pol._spread(wide) == 0.9
    assert pol._spread(narrow) == pytest.approx(2 * (0.3835 - 0.08), abs=0.003)
    assert Policy(None, POLICIES["sgtm1"], seed=1_000_000)._spread(narrow) == 0.9  # SGTM 1.0: as set
    ends = [LEFT_END, RIGHT_END]
    cell = ScriptedCell(wide, [ends, [], [], [], ends], traces=whole_cable_traces())
    Policy(cell, READ, seed=1_000_000).step(0)
    assert {c.spread_m for c in cell.commands} == {0.9}


def test_an_exposure_for_the_hidden_end_leaves_the_seen_end_alone():
    # one end seen where the cable leaves the arms' reach (the only cable leaving it), the other
    # hidden in a heap: pulling the cable by the seen end only moves it; the heap is spread
    a = np.linspace(0, 4 * np.pi, 60)
    heap = [(-0.15 + 0.06 * np.cos(t), 0.05 + 0.06 * np.sin(t)) for t in a]
    cable = [(0.78, 0.15), (0.4, 0.1), *heap]
    end = box_at(0.7, 0.15, "endpoint")
    cell = ScriptedCell(synthetic_frame(cable), [[end]])
    assert step(cell).decision.branch == "one-endpoint-no-knot:exposure"
    (cmd,) = cell.commands
    g, t = np.array(cmd.grasp), np.array(cmd.target)
    assert np.linalg.norm(g[:2] - [0.7, 0.15]) > 0.15
    assert np.linalg.norm(g[:2] - [-0.15, 0.05]) < 0.1  # on the heap
    assert np.linalg.norm(t[:2] - [-0.15, 0.05]) > np.linalg.norm(g[:2] - [-0.15, 0.05]) + 0.1  # spread outward
