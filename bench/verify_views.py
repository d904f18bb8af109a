"""How sure is DONE? The verification views of recorded rollouts against the world's truth.

    python bench/verify_views.py DIR/recordings/*.mcap [--json] [--traced-topology [--shallow-crossing-deg DEG] [--trail-run-mm MM]]
    python bench/verify_views.py DIR/recordings/*.mcap --physical-traces [--json]

For every incremental Reidemeister move in the recordings (the policy's verification), the
highest calibrated knot score of each view, their combination P(knot) = 1 - prod(1 - p_i),
and the ground-truth knot count at the time. Prints, for candidate `done_below` settings, how
often DONE would be said over a knotted cable (false termination) and how often it would be
withheld from an untangled one. Tune on `sgtm bench --calibration` rollouts (training seeds),
never on evaluation seeds.

It also counts the DONEs the policy said, by what its traced topology said at the time (as
recorded in the decision): proved the cable unknotted, proved nothing (no whole-cable trace, or
a reading that a knot could hide in), or was not run (`sgtm2-u`), each right or over a knot.

--physical-traces counts SGTM 1.0's termination check instead: each PhysicalTrace in the
recordings by the true knot count when it was sent and how it ended (a knot caught at the
cage, the far end through it, or neither).

--traced-topology also runs the policy's second check on the last view of each verification
(orchestrator/traced_topology.py, with the tracing service's code in process) and counts,
at the policy's `done_below`, the false DONEs it withholds and the untangled cables it calls
knotted, and over all verifications how often it reads, finds knotted and proves unknotted a
knotted or an untangled cable. `--shallow-crossing-deg` reads crossings whose passes meet at
less than that as ambiguous (default: the policy's `shallow_crossing_deg`, 30); `--trail-run-mm`
sets how far a whole-cable trace may run along its own trail (default: the tracer's
`trail_run_mm`; 0 as it was before shallow self-crossings were let through).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from schemas.messages import AnyMessage  # noqa: E402


def verifications(path: str, topology_check: bool = False, shallow_deg: float = 0.0, tracer=None) -> list[dict]:
    out, views, truth, active, frames, last, seen, policy = [], [], None, False, {}, None, {}, None
    for r in Recording(path):
        p = keys.parse(r.key)
        if p is None:
            continue
        x = codec.decode(r.data, AnyMessage)
        if isinstance(x, m.GroundTruth):
            truth = x
        elif isinstance(x, m.RolloutStatus):
            policy = x.policy
        elif isinstance(x, m.CameraFrame) and topology_check:
            seen = {(x.seq, x.digest): x}  # the latest frame sensing sent: what a FrameRef refers to
        elif isinstance(x, m.DetectRequest) and active and topology_check:
            f = x.frame if isinstance(x.frame, m.CameraFrame) else seen.get((x.frame.seq, x.frame.digest))
            frames = {x.id: f} if f is not None else {}  # only the latest view's frame is kept
        elif isinstance(x, m.PolicyDecision):
            if x.branch == "no-knot:incremental-reidemeister":
                active, views = True, []
            elif active and x.branch.startswith("no-knot:"):
                v = {"views": views, "knots": truth.knots if truth else None, "branch": x.branch, "policy": policy,
                     "decided_by": recorded_check(x.detail) if x.branch == "no-knot:done" else None}
                if topology_check and last is not None and last.id in frames:
                    t = traced(frames[last.id], last, shallow_deg, tracer)
                    v["traced_knots"] = None if t is None else t.knots
                    v["traced_proof"] = t is not None and t.proves_unknotted
                out.append(v)
                active = False
        elif active and isinstance(x, m.DetectResult):
            views.append(max((b.score for b in x.boxes if b.cls == "knot"), default=0.0))
            last = x
    return out


def physical_traces(path: str) -> list[dict]:
    """Each PhysicalTrace of a recording: the true knot count when it was sent (None before any
    ground truth) and how it ended, "stopped" (a knot caught at the cage), "end" (the far end
    through the cage) or "neither"; refused ones are left out."""
    out, truth, sent = [], None, {}
    for r in Recording(path):
        p = keys.parse(r.key)
        if p is None or p[1] != "motion":
            continue
        x = codec.decode(r.data, AnyMessage)
        if isinstance(x, m.GroundTruth):
            truth = x
        elif isinstance(x, m.PhysicalTrace):
            sent[x.id] = truth.knots if truth else None
        elif isinstance(x, m.PrimitiveResult) and x.id in sent and x.slide is not None:
            how = "stopped" if x.slide.stopped else "end" if x.slide.reached_end else "neither"
            out.append({"knots": sent.pop(x.id), "ended": how})
    return out


def main_physical(files: list[str], as_json: bool) -> int:
    ts = [t for f in files for t in physical_traces(f)]
    rows = [{"cable": c, **{how: sum(1 for t in ts if (bool(t["knots"]) == (c == "knotted")) and t["ended"] == how)
                            for how in ("stopped", "end", "neither")}}
            for c in ("knotted", "untangled")]
    if as_json:
        print(json.dumps({"physical_traces": ts, "table": rows}))
        return 0
    print(f"{len(ts)} physical traces, by the true knots when each was sent:")
    print("| cable | a knot caught at the cage | the far end through (DONE) | neither |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r['cable']} | {r['stopped']} | {r['end']} | {r['neither']} |")
    return 0


RECORDED_CHECKS = ("proved unknotted", "no whole-cable trace", "trace proved nothing", "no traced topology")


def recorded_check(detail: str) -> str:
    """What the traced topology said when the policy said DONE, from its decision's detail
    (orchestrator/policy.py `_verify`, orchestrator/traced_topology.py `summary`): one of
    RECORDED_CHECKS."""
    if "no whole-cable trace" in detail:
        return "no whole-cable trace"
    if "traced topology:" not in detail:
        return "no traced topology"
    doubts = ("closures disagree", "the other way round unproven", "a knot if they go the other way")
    if " 0 knot(s)" in detail and not any(d in detail for d in doubts):
        return "proved unknotted"
    return "trace proved nothing"


def traced(frame: m.CameraFrame, det: m.DetectResult, shallow_deg: float = 0.0, tracer=None):
    """The policy's traced-topology check on one view, the tracing service's code in process
    (at its working scale, `tracer` or the service's): its reading, None when no whole-cable
    trace was read."""
    from orchestrator import traced_topology
    from orchestrator.policy import POLICIES
    from services.tracing.service import LastFrame, trace as service_trace
    from services.tracing.tracer import Tracer

    tracer, maps = tracer or Tracer(), LastFrame()

    def trace(start, target_box):
        req = m.TraceRequest(id="", frame=frame, start=tuple(start), mode="cable",
                             targets=[m.Box(cls="endpoint", box=tuple(target_box), score=1.0)])
        return service_trace(tracer, req, last=maps).paths

    return traced_topology.of_detection(frame, det, trace, POLICIES["sgtm2"].cable_length_m, shallow_deg)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--traced-topology", action="store_true", help="also run the traced-topology check (slower)")
    ap.add_argument("--physical-traces", action="store_true", help="instead: count SGTM 1.0's physical traces by the truth")
    from orchestrator.policy import POLICIES, knot_probability

    ap.add_argument("--shallow-crossing-deg", type=float, default=POLICIES["sgtm2"].shallow_crossing_deg, metavar="DEG",
                    help="with --traced-topology: passes meeting at less than DEG make an ambiguous crossing "
                         f"(default: the policy's, {POLICIES['sgtm2'].shallow_crossing_deg:g}; 0: off)")
    from services.tracing.tracer import Tracer, TracerConfig

    ap.add_argument("--trail-run-mm", type=float, default=TracerConfig().trail_run_mm, metavar="MM",
                    help="with --traced-topology: how far a whole-cable trace may run along its own trail "
                         f"(default: the tracer's, {TracerConfig().trail_run_mm:g}; 0: as before)")
    a = ap.parse_args()
    if a.physical_traces:
        return main_physical(a.files, a.json)
    tracer = Tracer(TracerConfig(trail_run_mm=a.trail_run_mm))
    every = [v for f in a.files for v in verifications(f, a.traced_topology, a.shallow_crossing_deg, tracer)]
    vs = [v for v in every if len(v["views"]) > 1]
    for v in vs:
        v["p_knot"] = knot_probability(v["views"])
    knotted = [v for v in vs if v["knots"]]
    clean = [v for v in vs if v["knots"] == 0]
    rows = []
    for thr in (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        rows.append({"done_below": thr,
                     "false_done": sum(v["p_knot"] < thr for v in knotted), "knotted": len(knotted),
                     "withheld": sum(v["p_knot"] >= thr for v in clean), "untangled": len(clean)})
    said = [v for v in every if v["decided_by"]]
    done_by = []
    for pol in sorted({str(v["policy"]) for v in said}):
        for c in RECORDED_CHECKS:
            these = [v for v in said if str(v["policy"]) == pol and v["decided_by"] == c]
            if these:
                done_by.append({"policy": pol, "traced topology": c, "done": len(these),
                                "over a knot": sum(bool(v["knots"]) for v in these)})
    topo = None
    if a.traced_topology:
        from orchestrator.policy import POLICIES
        thr = POLICIES["sgtm2"].done_below
        would = [v for v in vs if v["p_knot"] < thr]
        topo = {"done_below": thr,
                "false_done": sum(1 for v in would if v["knots"]),
                "false_done_withheld": sum(1 for v in would if v["knots"] and v.get("traced_knots")),
                "untangled_done": sum(1 for v in would if v["knots"] == 0),
                "untangled_called_knotted": sum(1 for v in would if v["knots"] == 0 and v.get("traced_knots")),
                "read_knotted": sum(1 for v in knotted if v.get("traced_knots") is not None),
                "found_knotted": sum(1 for v in knotted if v.get("traced_knots")),
                "read_untangled": sum(1 for v in clean if v.get("traced_knots") is not None),
                "found_untangled": sum(1 for v in clean if v.get("traced_knots")),
                "proved_knotted": sum(1 for v in knotted if v.get("traced_proof")),
                "proved_untangled": sum(1 for v in clean if v.get("traced_proof")),
                "shallow_crossing_deg": a.shallow_crossing_deg, "trail_run_mm": a.trail_run_mm}
    if a.json:
        print(json.dumps({"verifications": vs, "table": rows, "done_by": done_by, "traced_topology": topo}))
        return 0
    print(f"{len(vs)} verifications: {len(knotted)} over a knotted cable, {len(clean)} over an untangled one")
    print("| done_below | DONE over knots (false termination) | DONE withheld from untangled |\n|---|---|---|")
    for r in rows:
        print(f"| {r['done_below']} | {r['false_done']}/{r['knotted']} | {r['withheld']}/{r['untangled']} |")
    print(f"\nthe {len(said)} DONEs said, by what the traced topology said then (as recorded):")
    print("| policy | traced topology | DONE | right | over a knot (C) |\n|---|---|---|---|---|")
    for r in done_by:
        print(f"| {r['policy']} | {r['traced topology']} | {r['done']} | {r['done'] - r['over a knot']} | {r['over a knot']} |")
    if topo:
        t = topo
        print(f"\ntraced topology on the last view of each verification (done_below {t['done_below']}; "
              f"crossings under {t['shallow_crossing_deg']} degrees ambiguous; trail run {t['trail_run_mm']:g} mm):")
        print("| | knotted cable | untangled cable |\n|---|---|---|")
        print(f"| DONE by the views, withheld by the check | {t['false_done_withheld']}/{t['false_done']} | "
              f"{t['untangled_called_knotted']}/{t['untangled_done']} |")
        print(f"| whole-cable trace read, all verifications | {t['read_knotted']}/{len(knotted)} | {t['read_untangled']}/{len(clean)} |")
        print(f"| read as knotted | {t['found_knotted']}/{len(knotted)} | {t['found_untangled']}/{len(clean)} |")
        print(f"| proven unknotted | {t['proved_knotted']}/{len(knotted)} (false proofs) | {t['proved_untangled']}/{len(clean)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
