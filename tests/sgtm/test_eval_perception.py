"""`sgtm eval perception` end to end on a few held-out states: the services on their own bus,
the figures as JSON, the states it made kept and equal to the same states made again here."""

from __future__ import annotations

import json
import os
import pickle
import subprocess

import numpy as np

from sgtm import eval_perception
from tests.conftest import PY, REPO

KEYS = ("endpoint_precision", "endpoint_recall", "knot_precision", "knot_recall", "trace_certain_share",
        "trace_certain_correct", "endpoint_trace_certain_share", "endpoint_trace_correct", "cage_px_error",
        "pinch_px_error", "cagepinch_certain_share", "false_endpoints_on_robot", "false_knots_on_robot", "cagepinch_untie_rate", "oracle_untie_rate", "latency_ms")


def test_eval_perception_smoke_and_states_are_a_pure_function_of_seed_and_index(tmp_path):
    cache = tmp_path / "states.pkl"
    out = subprocess.run([PY, "-m", "sgtm", "eval", "perception", "--n", "2", "--untie", "1", "--jobs", "2",
                          "--scenes", str(cache), "--json"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    d = json.loads(out.stdout.strip().splitlines()[-1])
    assert all(k in d for k in KEYS), sorted(set(KEYS) - set(d))
    assert set(d["latency_ms"]) == {"detection", "tracing", "cagepinch", "step"}
    assert all(v > 0 for v in d["latency_ms"].values())
    kept = pickle.loads(cache.read_bytes())["scenes"]
    assert [(s.tier, s.seed) for s in kept] == [(1, 1_000_000), (2, 1_000_001)]
    # every visible endpoint and every true knot of both states was counted
    assert d["counts"]["endpoints"] == sum(sum(s.truth.endpoints_visible) for s in kept)
    assert d["counts"]["knots"] == sum(len(s.truth.knot_list) for s in kept) >= 1
    # both states made again here, one after the other in one world, are the ones the workers made
    eval_perception._scene_worker_init(None, None)  # the camera's own size, as the command's workers
    try:
        again = [eval_perception.make_scene((i, 1_000_000, 0.5)) for i in range(2)]
    finally:
        eval_perception._WORKER.pop("camera").close()
        eval_perception._WORKER.clear()
    for a, k in zip(again, kept):
        assert np.array_equal(a.centerline_px, k.centerline_px)
        assert bytes(a.frame.rgb.data) == bytes(k.frame.rgb.data)


def test_eval_perception_refuses_training_seeds():
    out = subprocess.run([PY, "-m", "sgtm", "eval", "perception", "--n", "2", "--seed", "5"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "1,000,000" in out.stderr



def _state(pid: int) -> tuple[str, int] | None:
    """(state letter, parent PID) of a process, None when it is gone."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[1])


def _services_of(pid: int) -> list[int]:
    """PIDs of the live router and services whose parent is `pid` (not the workers that make
    the states)."""
    def is_service(d: str) -> bool:
        try:
            cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
        except OSError:
            return False
        return any(c.startswith(b"services.") for c in cmd) or b"bus" in cmd

    return [int(d) for d in os.listdir("/proc")
            if d.isdigit() and (st := _state(int(d))) and st[1] == pid and st[0] != "Z" and is_service(d)]


def test_sigterm_to_eval_perception_stops_the_services_it_started(tmp_path):
    """A `kill` of the evaluation (a job scheduler's stop) must not leave its router and
    services running on their bus."""
    import signal
    import time

    from tests.conftest import spawn, stop

    ev = spawn([PY, "-m", "sgtm", "eval", "perception", "--n", "3", "--untie", "1", "--jobs", "2",
                "--scenes", str(tmp_path / "states.pkl")], env={"SGTM_TORCH_THREADS": "1"})
    t0 = time.monotonic()
    while len(_services_of(ev.pid)) < 4 and time.monotonic() - t0 < 300:  # the router and three services
        assert ev.poll() is None, stop(ev)[-3000:]
        time.sleep(0.1)
    started = _services_of(ev.pid)
    assert len(started) >= 4, "the evaluation started no services"
    out = stop(ev, signal.SIGTERM, timeout=120)
    assert ev.returncode == 130 and "interrupted" in out, out[-3000:]
    alive = lambda: [p for p in started if (st := _state(p)) and st[0] != "Z"]  # noqa: E731
    t0 = time.monotonic()
    while alive() and time.monotonic() - t0 < 30:
        time.sleep(0.2)
    assert not alive(), "services left running after SIGTERM"
