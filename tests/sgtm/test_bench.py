"""`sgtm bench`: the paper's metrics from rollout results, and a smoke of the whole benchmark
(its own bus, a cell of compose.yaml's services, one short rollout, every output written)."""

from __future__ import annotations

import json
import subprocess

import pytest

from sgtm.metrics import knots_curve, markdown, table_i, verified
from tests.conftest import PY, REPO


def result(tier, policy, kot, done, fm, seed=1_000_000, actions=3):
    return {"tier": tier, "policy": policy, "seed": seed, "knots_over_time": kot, "knots_initial": kot[0][1],
            "done": done, "untangled": kot[-1][1] == 0, "failure_mode": fm, "actions": actions,
            "done_time_s": kot[-1][0] + 20 if done else None, "wall_time_s": 10.0, "state": "done" if done else "timeout"}


def test_table_i_counts_knots_untangled_verification_and_failures():
    rs = [result(2, "sgtm2", [[0, 2], [50, 1], [120, 0]], True, None),
          result(2, "sgtm2", [[0, 2], [80, 1], [900, 1]], False, "A", seed=1_000_001),
          result(2, "sgtm2", [[0, 2], [60, 0]], True, "C", seed=1_000_002),  # DONE, but a knot came back
          result(1, "sgtm2-u", [[0, 1], [40, 0]], True, None)]
    rs[2]["untangled"] = False
    t = table_i(rs)
    row = t["2/sgtm2"]
    assert row["rollouts"] == 3
    assert row["knot_1_success"] == 3 and row["knot_2_success"] == 2
    assert row["knot_1_time_s"]["mean"] == pytest.approx((50 + 80 + 60) / 3, abs=0.1)
    assert row["verified"] == 1 and row["verification_time_s"]["mean"] == 140
    assert row["failures"] == {"A": 1, "B": 0, "C": 1, "D": 0}
    assert t["1/sgtm2-u"]["verified"] == 1
    assert not verified(rs[2]) and verified(rs[0])
    md = markdown(t)
    # columns in (tier, policy) order, each beside the paper's; rates with their Wilson intervals
    assert "| Verification | **1/1 (0.21-1.00)** | - | **1/3 (0.06-0.79)** | 7/12 |" in md


def test_a_second_seed_series_is_pooled_beside_the_shared_one(tmp_path):
    from sgtm.metrics import plot_knots_over_time

    shared = [result(1, p, [[0, 1], [40, 0]], True, None, seed=1_000_000 + i) for p in ("sgtm1", "sgtm2") for i in range(2)]
    more = [result(1, "sgtm2", [[0, 1], [900, 1]], False, "A", seed=2_000_000 + i) for i in range(2)]
    t = table_i(shared + more)
    assert list(t) == ["1/sgtm1", "1/sgtm2", "1/sgtm2 pooled"]
    # the sgtm2 column holds the states sgtm1 saw; the pooled one all four
    assert (t["1/sgtm2"]["rollouts"], t["1/sgtm2"]["verified"], t["1/sgtm2"]["seeds_from"]) == (2, 2, [1_000_000])
    pooled = t["1/sgtm2 pooled"]
    assert (pooled["rollouts"], pooled["verified"], pooled["seeds_from"], pooled["pooled"]) == (4, 2, [1_000_000, 2_000_000], True)
    md = markdown(t)
    assert "Tier 1 sgtm2 pooled | paper" in md and "**2/4 (0.15-0.85)** | 7/12" in md and "seeds from 1,000,000, 2,000,000" in md
    assert "pooled" not in markdown(table_i(shared))
    plot_knots_over_time(shared + more, str(tmp_path / "k.png"))
    assert (tmp_path / "k.png").stat().st_size > 0


def test_wilson_intervals():
    from sgtm.metrics import wilson

    assert wilson(7, 12) == (0.32, 0.807)  # the paper's Tier 1 SGTM 2.0 rate
    assert wilson(12, 12)[1] == 1.0 and wilson(0, 12)[0] == 0.0
    assert wilson(22, 24)[0] > 0.7 and wilson(0, 0) is None


def test_knots_curve_holds_the_last_count():
    r = {"knots_over_time": [[0, 2], [50, 1], [120, 0]]}
    assert knots_curve(r, [0, 49, 50, 119, 120, 900]) == [2, 2, 1, 1, 0, 0]


def test_bench_smoke_writes_table_plot_and_results(tmp_path):
    out = subprocess.run([PY, "-m", "sgtm", "bench", "--tiers", "1", "--rollouts", "1", "--policies", "sgtm2",
                          "--time-limit", "15", "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    (r,) = json.loads((tmp_path / "results.json").read_text())
    assert r["tier"] == 1 and r["seed"] == 1_000_000 and r["policy"] == "sgtm2"
    assert r["state"] in ("timeout", "done", "stuck") and r["failure_mode"] != "D", r
    assert r["robot_time_s"] >= 15 or r["done"] or r["state"] == "stuck"
    assert r["knots_over_time"][0] == [0.0, r["knots_initial"]]
    t = json.loads((tmp_path / "table.json").read_text())
    assert t["1/sgtm2"]["rollouts"] == 1
    assert "Verification" in (tmp_path / "table.md").read_text()
    assert (tmp_path / "knots_over_time.png").stat().st_size > 10_000
    assert (tmp_path / "recordings" / "bench-0.mcap").stat().st_size > 0


def test_bench_refuses_training_seeds(tmp_path):
    out = subprocess.run([PY, "-m", "sgtm", "bench", "--seed", "5", "--out", str(tmp_path)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "1,000,000" in out.stderr
