"""The committed rollout fixture regression-tests perception: its recorded perception requests
re-run through today's services (started from this tree, on a bus of their own) must give the
recorded replies, and the fixture must export to a rerun file that rerun itself verifies."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import msgspec

from replay.regress import cases, diff
from tests.conftest import PY, REPO

FIXTURE = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"
RERUN = Path(PY).parent / "rerun"


def test_fixture_holds_requests_of_every_perception_service_with_their_replies():
    cs = cases(str(FIXTURE))
    assert {c.service for c in cs} == {"detection", "tracing", "cagepinch"}
    assert all(c.recorded is not None for c in cs)


def test_diff_names_the_fields_that_changed():
    c = next(c for c in cases(str(FIXTURE)) if c.service == "cagepinch")
    r = c.recorded
    assert diff(r, r) == []
    assert diff(r, msgspec.structs.replace(r, cage=(r.cage[0] + 1, r.cage[1]))) == ["cage"]
    h = r.heatmaps.numpy().copy()
    h[0, 0, 0] += 1e-3
    from schemas import Array

    assert diff(r, msgspec.structs.replace(r, heatmaps=Array.of(h))) == ["heatmaps"]


def test_replay_regress_of_the_fixture_shows_no_difference():
    out = subprocess.run([PY, "-m", "sgtm", "replay", "regress", str(FIXTURE), "--json"], cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    d = json.loads(out.stdout)
    assert d["differences"] == 0 and d["requests"] >= 3 and set(d["per_service"]) == {"detection", "tracing", "cagepinch"}, d


def test_rerun_view_of_the_fixture_verifies(tmp_path):
    rrd = tmp_path / "fixture.rrd"
    out = subprocess.run([PY, "-m", "sgtm", "replay", "view", str(FIXTURE), "--out", str(rrd)], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "CameraFrame" in out.stdout and "PolicyDecision" in out.stdout
    v = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
