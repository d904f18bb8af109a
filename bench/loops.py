"""Loops without progress in recorded rollouts: how often one unchanged knot was acted on.

    python bench/loops.py RECORDING.mcap [...] [--window 10] [--json]

For each rollout in the recordings (the orchestrator's decisions of one cell, from step 0 on),
the actions (decisions that sent a primitive) and, within every `--window` consecutive
actions, the most that acted on one unchanged knot: boxes at IoU 0.5 or more, as many knots
seen, the box not shrunk below half its area (orchestrator/progress.py's test, the one the
policy's loop rule uses). Issue 27's target: no rollout above 6 within 10. Decisions recorded
before the policy told its knot box (older recordings) count as acting on no knot.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from orchestrator.progress import unchanged  # noqa: E402
from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402


def rollouts(path: str) -> list[dict]:
    """The decisions of each rollout in a recording, per cell in order, with the tier, seed and
    policy of the cell's last rollout status before them (None where none was recorded)."""
    out, current, told = [], {}, {}
    for r in Recording(path):
        p = keys.parse(r.key)
        if p is not None and p[1:] == ("orchestrator", "status"):
            s = codec.decode(r.data, m.RolloutStatus)
            told[p[0]] = (s.tier, s.seed, s.policy)
            continue
        if p is None or p[1:] != ("orchestrator", "decision"):
            continue
        d = codec.decode(r.data, m.PolicyDecision)
        cell = p[0]
        if cell not in current or d.step < current[cell]["decisions"][-1].step:
            tier, seed, policy = told.get(cell, (None, None, None))
            current[cell] = {"recording": path, "cell": cell, "tier": tier, "seed": seed, "policy": policy,
                             "decisions": []}
            out.append(current[cell])
        current[cell]["decisions"].append(d)
    return out


def same_unchanged(a: m.PolicyDecision, b: m.PolicyDecision) -> bool:
    """b acted on a's knot, unchanged since (b's box the later one)."""
    return unchanged(a.knot_box, a.knots_seen, b.knot_box, b.knots_seen)


def worst_window(actions: list[m.PolicyDecision], window: int) -> tuple[int, int]:
    """The most actions on one unchanged knot within `window` consecutive actions, and the
    step where that window starts."""
    best, at = 0, -1
    for i in range(max(1, len(actions) - window + 1)):
        w = actions[i:i + window]
        for a in w:
            n = sum(1 for b in w if b is a or same_unchanged(a, b))
            if a.knot_box is not None and n > best:
                best, at = n, w[0].step
    return best, at


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+")
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for path in args.recordings:
        for ro in rollouts(path):
            actions = [d for d in ro["decisions"] if d.primitive]
            worst, at = worst_window(actions, args.window)
            rows.append({"recording": Path(path).name, "cell": ro["cell"], "tier": ro["tier"], "seed": ro["seed"],
                         "policy": ro["policy"], "actions": len(actions),
                         "on_a_knot": sum(d.knot_box is not None for d in actions),
                         "loop_breaks": sum(d.branch.startswith("loop:") for d in ro["decisions"]),
                         "worst_in_window": worst, "window_from_step": at})
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"{'recording':<28} {'cell':<10} {'tier':>4} {'seed':>8} {'policy':<8} {'actions':>7} {'on knot':>7} "
              f"{'loop breaks':>11} {'most on one unchanged knot in ' + str(args.window):>34} {'from step':>9}")
        for r in rows:
            print(f"{r['recording']:<28} {r['cell']:<10} {r['tier'] or '-':>4} {r['seed'] or '-':>8} {r['policy'] or '-':<8} "
                  f"{r['actions']:>7} {r['on_a_knot']:>7} {r['loop_breaks']:>11} {r['worst_in_window']:>34} "
                  f"{r['window_from_step']:>9}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
