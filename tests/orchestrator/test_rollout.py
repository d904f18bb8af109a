"""Rollouts end to end over the real services: each a process on a real Zenoh router, the sim
motion and sensing on real MuJoCo physics, the perception services with the shipped weights.
Rollouts are cut to a few steps; the metrics must come from the world's ground truth, as
recorded, and a service that dies must end the rollout with a system error, not a hang."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import msgspec
import pytest

from tests.conftest import PY, REPO, free_port, processes_on, spawn, stop, wait_router, wait_services
from replay.reader import Recording
from schemas import codec, keys
from schemas import messages as m
from schemas.messages import AnyMessage

SERVICES = ["motion", "sensing", "detection", "tracing", "cagepinch", "orchestrator"]
TIER, SEED, STEPS = 1, 1_000_003, 2  # the first step of this seed calls every service (at the PhoXi camera)
RERUN = Path(PY).parent / "rerun"  # the viewer's command line, installed with rerun-sdk


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    from services.bus import Bus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"SGTM_CELL": "default", "SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"}
    procs = [spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint], endpoint, env)]
    wait_router(endpoint)
    args = {"orchestrator": [PY, "-m", "orchestrator", "--retries", "1", "--revive-s", "2"]}
    procs += {name: spawn(args.get(name, [PY, "-m", f"services.{name}"]), endpoint, env) for name in SERVICES}.values()
    bus = Bus(endpoint, cell="default", name="test")
    try:
        wait_services(bus, SERVICES, procs)
        yield endpoint, bus, procs, tmp_path_factory.mktemp("rollouts")
    finally:
        bus.close()
        for p in reversed(procs):
            stop(p)


def sgtm_run(endpoint: str, record, *extra) -> dict:
    out = subprocess.run([PY, "-m", "sgtm", "run", "--tier", str(TIER), "--seed", str(SEED), "--max-steps",
                          str(STEPS), "--bus", endpoint, "--record", str(record), "--json", *extra],
                         cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def messages(path, topic_of=None) -> list[tuple[str, object]]:
    out = []
    for r in Recording(str(path)):
        p = keys.parse(r.key)
        if p and (topic_of is None or (p[1], p[2]) in topic_of):
            out.append((f"{p[1]}/{p[2]}", codec.decode(r.data, AnyMessage)))
    return out


@pytest.fixture(scope="module")
def first(cell):
    endpoint, _, _, tmp = cell
    rec = tmp / "a.mcap"
    return sgtm_run(endpoint, rec, "--rerun", str(tmp / "a.rrd")), rec


def test_rollout_calls_every_service_records_every_decision_and_measures_from_truth(first):
    res, rec = first
    for k in ("untangled", "done", "knots_over_time", "robot_time_s", "wall_time_s", "actions", "failure_mode"):
        assert k in res
    assert res["state"] in ("cut", "done") and res["tier"] == TIER and res["seed"] == SEED
    assert set(res["calls"]) == {"motion", "sensing", "detection", "tracing", "cagepinch"}
    assert all(n >= 1 for n in res["calls"].values())
    msgs = messages(rec)
    decisions = [x for k, x in msgs if k == "orchestrator/decision"]
    assert len(decisions) >= len(res["steps"]) and {d.step for d in decisions} == {s["step"] for s in res["steps"]}
    assert [s["branch"] for s in res["steps"]] == [[d for d in decisions if d.step == s["step"]][-1].branch for s in res["steps"]]
    # the knots over time are the ground truth published after each motion, in order
    results = [x for k, x in msgs if k == "motion/rep" and isinstance(x, m.PrimitiveResult)]
    truth = {x.seq: x for k, x in msgs if k == "motion/truth"}
    assert [k for _, k in res["knots_over_time"]] == [truth[r.state_seq].knots for r in results]
    times = [t for t, _ in res["knots_over_time"]]
    assert times[0] == 0.0 and times == sorted(times)
    # robot time: the motions plus one charge per perception call
    charges = sum(n for s, n in res["calls"].items() if s != "motion")
    motion_s = sum(r.robot_time_s for r in results[1:])  # the reset does not count
    assert res["robot_time_s"] == pytest.approx(motion_s + charges, abs=0.01)
    assert res["actions"] == sum(1 for s in res["steps"] if s["primitives"])


def test_the_report_and_the_recording_say_what_ran(first):
    """Provenance: tier, seed, policy and settings, each process's version and commit, the
    weights' sha256, in the report and the recording's metadata; `sgtm replay info` shows them."""
    import hashlib

    from services.cagepinch.model import WEIGHTS as CAGEPINCH
    from services.detection.model import WEIGHTS as DETECTOR

    res, rec = first
    prov = res["provenance"]
    assert set(prov) == {"orchestrator", "motion", "sensing", "detection", "tracing", "cagepinch"}
    assert all(p.get("version") for p in prov.values()), prov
    assert prov["detection"]["sha256:weights"] == hashlib.sha256(DETECTOR.read_bytes()).hexdigest()
    assert prov["cagepinch"]["sha256:weights"] == hashlib.sha256(CAGEPINCH.read_bytes()).hexdigest()
    meta = Recording(str(rec)).read_metadata()
    (name,) = [n for n in meta if n.startswith("sgtm.rollout/") and not n.endswith("/report")]
    assert meta[name]["tier"] == str(TIER) and meta[name]["seed"] == str(SEED) and meta[name]["policy"] == "sgtm2"
    report = meta[name + "/report"]
    assert json.loads(report["provenance/detection"]) == prov["detection"] and report["state"] == res["state"]
    out = subprocess.run([PY, "-m", "sgtm", "replay", "info", str(rec)], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and f"seed={SEED}" in out.stdout and "sha256:weights=" in out.stdout, out.stdout[-2000:]


def test_same_tier_and_seed_give_the_same_rollout(cell, first):
    endpoint, _, _, tmp = cell
    res_a, rec_a = first
    rec_b = tmp / "b.mcap"
    res_b = sgtm_run(endpoint, rec_b)
    assert res_b["knots_over_time"] == res_a["knots_over_time"]
    assert res_b["steps"] == [s | {"wall_time_s": t["wall_time_s"]} for s, t in zip(res_a["steps"], res_b["steps"])]

    def comparable(path):
        """Decisions and replies without what counts across rollouts of one process (request
        ids, the world-state and frame counters) or is a clock (stamps)."""
        keep = {("orchestrator", "decision")} | {(s, "rep") for s in ("detection", "tracing", "cagepinch", "motion")}
        counters = ("id", "state_seq", "frame_seq")
        return [(k, msgspec.structs.replace(x, stamp_ns=0, **{c: type(getattr(x, c))() for c in counters if hasattr(x, c)}))
                for k, x in messages(path, keep)]

    a, b = comparable(rec_a), comparable(rec_b)
    assert len(a) == len(b) > 10
    assert [k for k, _ in a] == [k for k, _ in b]
    for (k, x), (_, y) in zip(a, b):
        assert x == y, k


def test_replay_regress_of_a_fresh_recording_shows_no_difference(cell, first):
    endpoint, *_ = cell
    report, rec = first
    out = subprocess.run([PY, "-m", "sgtm", "replay", "regress", str(rec), "--bus", endpoint, "--json"],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    d = json.loads(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]
    # every perception call of the rollout re-run (their frames by reference, resolved from the recording)
    assert d["differences"] == 0 and d["missing_replies"] == 0
    assert d["per_service"] == {s: report["calls"][s] for s in ("detection", "tracing", "cagepinch")}


def test_rerun_export_verifies(cell, first):
    _, _, _, tmp = cell
    rrd = tmp / "a.rrd"
    assert rrd.stat().st_size > 100_000
    out = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


SGTM1_BRANCHES = ("knot:cage-cage", "knot-out-of-reach:exposure", "no-endpoint:exposure", "one-endpoint-no-knot:exposure",
                  "no-knot:reidemeister", "no-knot:physical-trace", "no-progress:shake")


@pytest.mark.slow  # slow: sgtm1's flow has fast tests of its own (tests/orchestrator/test_sgtm1.py)
def test_sgtm1_runs_over_the_cell_with_its_settings_changed(cell):
    endpoint, _, _, tmp = cell
    res = sgtm_run(endpoint, tmp / "sgtm1.mcap", "--policy", "sgtm1", "--set", "shake_after=2")
    assert res["policy"] == "sgtm1" and res["settings"] == {"shake_after": 2}
    assert res["steps"] and all(s["branch"].startswith(SGTM1_BRANCHES) for s in res["steps"]), res["steps"]
    assert res["actions"] >= 1
    decisions = [x for k, x in messages(tmp / "sgtm1.mcap") if k == "orchestrator/decision"]
    assert all(d.knots_seen >= 0 for d in decisions)


def test_an_unknown_setting_is_refused_before_anything_runs(cell):
    endpoint, *_ = cell
    out = subprocess.run([PY, "-m", "sgtm", "run", "--policy", "sgtm2", "--set", "shake_after=2", "--bus", endpoint],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "shake_after" in out.stderr


def test_two_clients_at_once_one_is_served_and_the_other_told_busy(cell, tmp_path):
    """A second `sgtm run` while a rollout runs is told at once that the cell is busy, by
    whom; it is never queued, and each client's report and progress are its own."""
    endpoint, bus, _, _ = cell
    statuses: list = []
    bus.subscribe_typed("orchestrator", "status", statuses.append)

    def run(tier, seed, name):
        return spawn([PY, "-m", "sgtm", "run", "--tier", str(tier), "--seed", str(seed), "--max-steps", "2",
                      "--bus", endpoint, "--record", str(tmp_path / f"{name}.mcap"), "--json"], stdout=subprocess.PIPE,
                     stderr=subprocess.PIPE)

    first = run(TIER, SEED, "first")
    wait_until_running = time.monotonic() + 120
    while not any(st.seed == SEED and st.state == "starting" for st in statuses):
        assert time.monotonic() < wait_until_running and first.poll() is None, "the first rollout did not start"
        time.sleep(0.05)
    t0 = time.monotonic()
    second = run(2, 1_000_022, "second")
    out2, err2 = second.communicate(timeout=120)
    told_s = time.monotonic() - t0
    assert first.poll() is None, "the second client was only answered once the first rollout ended"
    out1, err1 = first.communicate(timeout=600)
    assert first.returncode == 0, err1.decode()[-3000:]
    r1 = json.loads(out1.decode().strip().splitlines()[-1])
    assert (r1["tier"], r1["seed"]) == (TIER, SEED) and r1["state"] in ("cut", "done")
    err2 = err2.decode()
    assert second.returncode != 0 and not out2.strip(), err2[-3000:]
    assert "busy" in err2 and r1["id"] in err2 and f"tier {TIER}, seed {SEED}, policy sgtm2" in err2, err2[-3000:]
    assert told_s < 60
    # the first rollout's statuses carry its id; the second's request never ran
    assert {st.id for st in statuses if st.seed == SEED} == {r1["id"]}
    assert not [st for st in statuses if st.seed == 1_000_022]
    assert bus.call("orchestrator", m.Ping(id=""), timeout=10).text == "idle"


def test_progress_follows_only_its_own_rollout():
    from sgtm.run import Progress

    p = Progress(900, "run:aa:1")
    for rid, t in (("run:aa:1", 10.0), ("run:bb:1", 500.0)):
        p(m.RolloutStatus(id=rid, cell="default", tier=1, seed=1, policy="sgtm2", state="running", step=1,
                          robot_time_s=t, detail="x"))
    assert p.bar.n == 10
    p.close()


@pytest.mark.slow  # slow: restarts motion twice; tests/sgtm/test_run.py sees a report without ground truth on fakes
def test_a_rollout_without_ground_truth_reports_it_unknown(cell, tmp_path):
    """As on the real cell, nothing publishes motion/truth: the rollout runs, its knots and
    untangled are unknown, its failure mode only what the policy saw. (The cell's motion
    service is replaced by one started with --no-truth, and restored.)"""
    endpoint, bus, procs, _ = cell
    i = SERVICES.index("motion") + 1  # procs[0] is the router
    env = {"SGTM_CELL": "default", "SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"}
    stop(procs[i])
    procs[i] = spawn([PY, "-m", "services.motion", "--no-truth"], endpoint, env)
    try:
        wait_services(bus, ["motion"], [procs[i]])
        res = sgtm_run(endpoint, tmp_path / "no_truth.mcap")
        assert res["ground_truth"] is False and res["untangled"] is None
        assert res["knots_over_time"] == [] and res["knots_initial"] == -1
        assert res["state"] == "cut" and res["failure_mode"] is None and res["actions"] >= 1
        assert not [x for k, x in messages(tmp_path / "no_truth.mcap") if k == "motion/truth"]
        import io

        from sgtm.run import print_report

        text = io.StringIO()
        fields = {k: v for k, v in res.items() if k in m.RolloutReport.__struct_fields__}
        print_report(msgspec.convert(fields, m.RolloutReport), out=text)
        assert "untangled unknown (no ground truth)" in text.getvalue() and "knots over time" not in text.getvalue()
    finally:
        stop(procs[i])
        procs[i] = spawn([PY, "-m", "services.motion"], endpoint, env)
        wait_services(bus, ["motion"], [procs[i]])


def test_a_dead_service_ends_the_rollout_with_a_system_error(cell):
    endpoint, bus, procs, _ = cell
    detection = procs[1 + SERVICES.index("detection")]
    got: list = []
    bus.subscribe_typed("detection", "rep", got.append)
    t0 = time.monotonic()
    done: list = []
    threading.Thread(target=lambda: done.append(bus.call("orchestrator", m.RunRollout(id="", tier=1, seed=SEED, max_steps=5),
                                                          timeout=300, watch_s=2.0)), daemon=True).start()
    while not got and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    assert got, "no detection reply seen"
    detection.send_signal(signal.SIGKILL)
    while not done and time.monotonic() - t0 < 240:
        time.sleep(0.1)
    assert done, "the rollout hung after detection died"
    r = done[0]
    assert r.state == "error" and r.failure_mode == "D"
    assert "detection" in r.detail


@pytest.mark.slow  # slow: a whole stack of its own; tests/sgtm/test_run.py checks the same stop on fakes
def test_sigterm_to_sgtm_run_stops_the_services_it_started(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    record = tmp_path / "r.mcap"
    run = spawn([PY, "-m", "sgtm", "run", "--tier", "1", "--seed", str(SEED), "--bus", endpoint,
                 "--record", str(record)], env={"MUJOCO_GL": "egl", "SGTM_TORCH_THREADS": "1"})
    log = record.with_suffix(".log")
    t0 = time.monotonic()
    while not (log.exists() and "services alive" in log.read_text()) and time.monotonic() - t0 < 240:
        assert run.poll() is None, stop(run)
        time.sleep(0.2)
    assert processes_on(endpoint), "sgtm run started no services"
    out = stop(run, signal.SIGTERM, timeout=120)
    assert run.returncode == 130, out[-2000:]
    assert "interrupted" in out
    t0 = time.monotonic()
    while processes_on(endpoint) and time.monotonic() - t0 < 30:
        time.sleep(0.2)
    assert not processes_on(endpoint), "services left running after SIGTERM"


def test_failure_modes_follow_the_paper():
    from msgspec.structs import replace

    from orchestrator.rollout import failure_mode
    from schemas import messages as m

    spread = m.GroundTruth(seq=0, sim_time_s=0.0, knots=0, knots_agreed=True, untangled=True,
                           endpoints=[(0.0, 0.0, 0.0)] * 2, outside_workspace=0.8, knot_list=[])
    assert failure_mode("done", True, True, True, spread) is None  # verified in time
    assert failure_mode("done", True, False, True, spread) == "C"  # DONE over a knot
    assert failure_mode("done", True, True, False, spread) == "A"  # verified after the limit: a timeout, not B
    assert failure_mode("timeout", False, True, False, spread) == "B"  # the cable left the workspace
    assert failure_mode("timeout", False, False, False, replace(spread, outside_workspace=0.0)) == "A"
    assert failure_mode("error", False, None, False, None) == "D"
    assert failure_mode("timeout", False, None, False, None) == "A"  # no ground truth: what the policy saw
