"""bench/cable_speeds.py on the replay fixture (a real tier-1 rollout): every published state is
restored and read, a reset starts a new rollout, the cable is at rest after its commands, and
`--over` counts the states above it."""

from __future__ import annotations

from tests.conftest import REPO, load_bench

FIXTURE = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"


def bench():
    return load_bench("cable_speeds")


def test_each_reset_starts_a_rollout_and_the_cable_is_at_rest_between_commands(capsys):
    from services.world.world import World

    cs = bench()
    rows = cs.rollout_speeds(str(FIXTURE), World())
    # the fixture holds the state of an earlier reset (seed 1000000), then its rollout's
    assert [(r["tier"], r["seed"]) for r in rows] == [(1, 1000000), (1, 1000003)]
    times = [t for t, _ in rows[1]["speeds"]]
    assert len(times) >= 2 and times == sorted(times) and times[0] == 0.0
    assert max(v for r in rows for _, v in r["speeds"]) < 2.0  # nothing left physics
    assert cs.main([str(FIXTURE), "--all"]) == 0
    out = capsys.readouterr().out
    assert "| rollout_tier1_seed1000003.mcap | 1 | 1000003 |" in out and "0 of 2 rollouts" in out
    assert cs.main([str(FIXTURE), "--over", "0"]) == 0  # every state moves a little: counted
    assert "2 of 2 rollouts have a state over 0 m/s" in capsys.readouterr().out
