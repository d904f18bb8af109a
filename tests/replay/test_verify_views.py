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


def recorded_verification(path, scores) -> None:
    sink, t = McapSink(str(path)), [0]

    def put(key: str, msg) -> None:
        t[0] += 1_000_000
        sink.write(f"sgtm/c/{key}", codec.encode(msg), t[0], t[0])

    put("motion/truth", m.GroundTruth(seq=1, sim_time_s=0.0, knots=0, knots_agreed=True, knot_list=[],
                                      endpoints=[(-0.3, 0.0, 0.0), (0.3, 0.0, 0.0)], untangled=True))
    put("orchestrator/decision", m.PolicyDecision(step=0, branch="no-knot:incremental-reidemeister",
                                                  primitive="IncrementalReidemeisterStage/1"))
    for k, score in enumerate(scores):
        f = sensed(msgspec.structs.replace(synthetic_frame(CABLE), seq=k + 1))
        put("sensing/rep", f)
        put("detection/req", m.DetectRequest(id=f"d{k}", frame=f.ref(), threshold=0.02))
        put("detection/rep", m.DetectResult(id=f"d{k}", frame_seq=f.seq, threshold=0.02,
                                            boxes=[LEFT_END, RIGHT_END, box_at(0.0, 0.05, "knot", 20, score=score)]))
    put("orchestrator/decision", m.PolicyDecision(step=0, branch="no-knot:done", primitive=""))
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
