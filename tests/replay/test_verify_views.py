"""bench/verify_views.py on a recording as today's stack writes it: the verification's views are
found, and the frame of the last one through its reference (the perception requests refer to
sensing's frames), so the traced-topology check runs on it."""

from __future__ import annotations

import msgspec

from schemas import codec
from schemas import messages as m
from services.recorder.mcap_sink import McapSink
from services.sensing.frames import sensed
from tests.conftest import load_bench
from tests.orchestrator.test_policy import CABLE, LEFT_END, RIGHT_END, box_at, synthetic_frame


def bench():
    return load_bench("verify_views")


def recorded_verification(path, scores, dones=(("", 0),)) -> None:
    """A recording of one cell: a verification with these views' knot scores for each DONE of
    `dones` (its decision's detail, the true knot count then)."""
    sink, t = McapSink(str(path)), [0]

    def put(key: str, msg) -> None:
        t[0] += 1_000_000
        sink.write(f"sgtm/c/{key}", codec.encode(msg), t[0], t[0])

    put("orchestrator/status", m.RolloutStatus(cell="c", tier=1, seed=1_000_000, policy="sgtm2", state="running"))
    for step, (detail, knots) in enumerate(dones):
        put("motion/truth", m.GroundTruth(seq=1, sim_time_s=0.0, knots=knots, knots_agreed=True, knot_list=[],
                                          endpoints=[(-0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], untangled=not knots))
        put("orchestrator/decision", m.PolicyDecision(step=step, branch="no-knot:incremental-reidemeister",
                                                      primitive="IncrementalReidemeisterStage/1"))
        for k, score in enumerate(scores):
            f = sensed(msgspec.structs.replace(synthetic_frame(CABLE), seq=k + 1))
            put("sensing/rep", f)
            put("detection/req", m.DetectRequest(id=f"d{k}", frame=f.ref(), threshold=0.02))
            put("detection/rep", m.DetectResult(id=f"d{k}", frame_seq=f.seq, threshold=0.02,
                                                boxes=[LEFT_END, RIGHT_END, box_at(0.0, 0.05, "knot", 20, score=score)]))
        put("orchestrator/decision", m.PolicyDecision(step=step, branch="no-knot:done", primitive="", detail=detail))
    sink.close()


def test_the_views_and_the_last_views_frame_are_read_from_frame_references(tmp_path):
    rec = tmp_path / "verification.mcap"
    recorded_verification(rec, [0.1, 0.2, 0.05, 0.3])
    vv = bench()
    (v,) = vv.verifications(str(rec))
    assert v["views"] == [0.1, 0.2, 0.05, 0.3] and v["knots"] == 0 and v["branch"] == "no-knot:done"
    (v,) = vv.verifications(str(rec), topology_check=True)
    # the last view's frame was found: the check ran (CABLE is 0.6 m, no whole-cable trace of 2.7 m)
    assert "traced_knots" in v and v["traced_knots"] is None and v["traced_proof"] is False


def test_the_table_says_how_far_a_trace_may_run_along_its_own_trail(tmp_path, monkeypatch, capsys):
    import sys

    rec = tmp_path / "verification.mcap"
    recorded_verification(rec, [0.1, 0.2, 0.05, 0.3])
    vv = bench()
    for mm, says in ((None, "trail run 60 mm"), ("0", "trail run 0 mm")):
        monkeypatch.setattr(sys, "argv", ["verify_views", str(rec), "--traced-topology"] + (["--trail-run-mm", mm] if mm else []))
        assert vv.main() == 0
        out = capsys.readouterr().out
        assert says in out and "| whole-cable trace read, all verifications | 0/0 | 0/1 |" in out


def test_the_dones_said_are_counted_by_what_the_traced_topology_said_then(tmp_path, monkeypatch, capsys):
    import json
    import sys

    rec = tmp_path / "dones.mcap"
    views = "P(knot) 0.10 < 0.5 over 4 view(s) (max knot scores 0.02, 0.02, 0.05, 0.02)"
    recorded_verification(rec, [0.02, 0.02, 0.05, 0.02], dones=(
        (f"{views}; traced topology: 0 knot(s) over 7 crossing(s), 2 ambiguous", 0),  # proved, right
        (f"{views}; traced topology: 0 knot(s) over 7 crossing(s), 4 ambiguous", 1),  # a false proof
        (f"{views}; no whole-cable trace", 1),
        (f"{views}; no whole-cable trace", 0),
        (f"{views}; traced topology: 0 knot(s) over 9 crossing(s), 3 ambiguous, the other way round unproven", 2)))
    vv = bench()
    assert [v["decided_by"] for v in vv.verifications(str(rec))] == [
        "proved unknotted", "proved unknotted", "no whole-cable trace", "no whole-cable trace", "trace proved nothing"]
    monkeypatch.setattr(sys, "argv", ["verify_views", str(rec), "--json"])
    assert vv.main() == 0
    rows = {r["traced topology"]: (r["policy"], r["done"], r["over a knot"]) for r in json.loads(capsys.readouterr().out)["done_by"]}
    assert rows == {"proved unknotted": ("sgtm2", 2, 1), "no whole-cable trace": ("sgtm2", 2, 1),
                    "trace proved nothing": ("sgtm2", 1, 1)}
    assert vv.recorded_check("P(knot) 0.00 < 0.5 over 1 view(s) (max knot scores 0.00)") == "no traced topology"


def test_physical_traces_are_counted_by_the_truth_when_they_were_sent(tmp_path, monkeypatch, capsys):
    import json
    import sys

    rec = tmp_path / "traces.mcap"
    sink, t = McapSink(str(rec)), [0]

    def put(key: str, msg) -> None:
        t[0] += 1_000_000
        sink.write(f"sgtm/c/{key}", codec.encode(msg), t[0], t[0])

    for i, (knots, stopped, end) in enumerate(((1, True, False), (1, False, False), (0, False, True), (1, False, True))):
        put("motion/truth", m.GroundTruth(seq=i, sim_time_s=0.0, knots=knots, knots_agreed=True, knot_list=[],
                                          endpoints=[(-0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], untangled=not knots))
        put("motion/req", m.PhysicalTrace(id=f"p{i}", hold=(0.2, 0.0, 0.01), cage=(0.13, 0.0, 0.01)))
        put("motion/truth", m.GroundTruth(seq=i, sim_time_s=1.0, knots=0, knots_agreed=True, knot_list=[],
                                          endpoints=[(-0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], untangled=True))
        put("motion/rep", m.PrimitiveResult(id=f"p{i}", primitive="PhysicalTrace/1", status="ok",
                                            slide=m.SlideOutcome(length_m=1.0, stopped=stopped, reached_end=end,
                                                                 point=(0.13, 0.0, 0.04))))
    put("motion/req", m.PhysicalTrace(id="refused", hold=(0.2, 0.0, 0.01), cage=(0.13, 0.0, 0.01)))
    put("motion/rep", m.PrimitiveResult(id="refused", primitive="PhysicalTrace/1", status="error", reason="refused: no room"))
    sink.close()
    vv = bench()
    assert [(x["knots"], x["ended"]) for x in vv.physical_traces(str(rec))] == [
        (1, "stopped"), (1, "neither"), (0, "end"), (1, "end")]  # the truth when sent, not after
    monkeypatch.setattr(sys, "argv", ["verify_views", str(rec), "--physical-traces", "--json"])
    assert vv.main() == 0
    rows = {r["cable"]: (r["stopped"], r["end"], r["neither"]) for r in json.loads(capsys.readouterr().out)["table"]}
    assert rows == {"knotted": (1, 1, 1), "untangled": (0, 1, 0)}
