"""bench/loops.py on the replay fixture (a real tier-1 rollout of `sgtm2`): its decisions are
read as one rollout, named by the tier, seed and policy its status told, and the worst window
counts only actions aimed at a knot."""

from __future__ import annotations

import json

from tests.conftest import REPO, load_bench

FIXTURE = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"


def test_the_fixtures_rollout_is_named_and_its_window_counted(capsys):
    loops = load_bench("loops")
    (ro,) = loops.rollouts(str(FIXTURE))
    assert (ro["tier"], ro["seed"], ro["policy"]) == (1, 1000003, "sgtm2")
    actions = [d for d in ro["decisions"] if d.primitive]
    worst, at = loops.worst_window(actions, 10)
    on_knot = sum(d.knot_box is not None for d in actions)
    assert (len(actions), on_knot, worst, at) == (1, 1, 1, 0)  # one cage-pinch, on the knot, at step 0
    assert loops.main([str(FIXTURE), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["seed"] == 1000003 and row["worst_in_window"] == worst and row["actions"] == len(actions)
    assert loops.main([str(FIXTURE)]) == 0
    assert " 1000003 sgtm2 " in capsys.readouterr().out
