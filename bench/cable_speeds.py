"""The cable's fastest vertex in each recorded world state, per rollout: a cable at rest after
a command moves at millimetres a second, one being swung or dropped at a metre or two, and one
moving faster has left physics (SIM-NOTES: strands at tens of m/s tunnel through each other).
The world raises `Unstable` only above 100 m/s (services/world/world.py, MAX_SANE_SPEED);
this reads what came before.

    python bench/cable_speeds.py DIR/recordings/*.mcap [--over 2] [--all]

Each state the motion service published (`motion/state`) is restored and its fastest cable
vertex read; a rollout is the run of states of one (tier, seed) from a reset on. Prints the
rollouts with a state over `--over` m/s (all of them with `--all`) and a summary line.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from replay.reader import Recording  # noqa: E402
from schemas import codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.world.world import World  # noqa: E402


def rollout_speeds(path: str, world: World) -> list[dict]:
    """Per rollout in the recording: tier, seed and each state's (sim time, fastest vertex m/s)."""
    out: list[dict] = []
    cur = None
    for r in Recording(path):
        p = keys.parse(r.key)
        if not p or p[1:] != ("motion", "state"):
            continue
        s = codec.decode(r.data, m.SimState)
        if cur is None or (s.tier, s.seed) != (cur["tier"], cur["seed"]) or s.sim_time_s < cur["speeds"][-1][0]:
            cur = {"recording": Path(path).name, "tier": s.tier, "seed": s.seed, "speeds": []}
            out.append(cur)
        world.set_state({k: a.numpy() for k, a in s.state.items()})
        cur["speeds"].append((float(s.sim_time_s), float(world.max_speed())))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+")
    ap.add_argument("--over", type=float, default=2.0, help="m/s above which a state is counted (default 2)")
    ap.add_argument("--all", action="store_true", help="every rollout, not only those with a state over --over")
    args = ap.parse_args(argv)
    world = World()
    rows = [r for p in args.recordings for r in rollout_speeds(p, world)]
    print(f"| recording | tier | seed | states | fastest, m/s | at sim time, s | states over {args.over:g} m/s |")
    print("|---|---|---|---|---|---|---|")
    flagged = 0
    for r in rows:
        t, v = max(r["speeds"], key=lambda x: x[1])
        over = sum(s > args.over for _, s in r["speeds"])
        flagged += over > 0
        if over or args.all:
            print(f"| {r['recording']} | {r['tier']} | {r['seed']} | {len(r['speeds'])} | {v:.2f} | {t:.2f} | {over} |")
    print(f"\n{flagged} of {len(rows)} rollouts have a state over {args.over:g} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
