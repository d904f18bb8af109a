"""Soak bench: many short rollouts on one `sgtm up` (the real compose.yaml, every service a
real process), each service's resident memory and open file descriptors read after each.

    python bench/soak.py [--rollouts 50] [--steps 3] [--tier 1] [--seed 1000000] [--out DIR]

Rollout k runs tier `--tier`, seed `--seed + k`, cut at `--steps` steps. After each rollout the
bench reads, for every process `sgtm up` started, its resident memory less shared memory (as
bench/fuzz.py) and its count of open file descriptors (/proc/PID/fd). Prints a table per
process: at the 5th rollout and at the last, the growth in percent (target: under 10%), file
descriptors at both (target: no growth), and the restarts seen (a process whose pid changed).
One reading is noisy: sensing's swings by ~15% from one rollout to the next (the renderer's
memory moves with what it renders, up and down: bench/render_memory.py), so the
growth is also given between the medians of five readings at each end (rollouts 3-7 and the
last five), which is what the target is checked on. Writes DIR/soak.json with every reading.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.fuzz import rss_mb  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.bus import Bus  # noqa: E402
from tests.conftest import free_port  # noqa: E402
from tests.up import Up  # noqa: E402

CELL = "soak"
NEEDED = ["motion", "sensing", "detection", "tracing", "cagepinch", "orchestrator"]


def fds(pid: int) -> int:
    return len(list(Path(f"/proc/{pid}/fd").iterdir()))


def reading(pids: dict[str, int]) -> dict[str, dict]:
    out = {}
    for name, pid in pids.items():
        try:
            out[name] = {"pid": pid, "rss_mb": round(rss_mb(pid), 1), "fds": fds(pid)}
        except OSError:
            out[name] = {"pid": pid, "rss_mb": None, "fds": None}
    return out


def window_median(rows: list[dict], name: str) -> float | None:
    """The median resident memory of `name` over these rollouts' readings (None if it has none)."""
    xs = [r["procs"][name]["rss_mb"] for r in rows if r["procs"].get(name, {}).get("rss_mb")]
    return float(statistics.median(xs)) if xs else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=50)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--tier", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--out", default=None, help="folder for soak.json and the recording (default: a temporary one)")
    args = ap.parse_args()
    from tqdm import tqdm

    out = Path(args.out or tempfile.mkdtemp(prefix="soak-"))
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = Up(endpoint, str(out / "soak.mcap"), cell=CELL, env={"SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"})
    rows: list[dict] = []
    t0 = time.monotonic()
    try:
        up.wait_ready(timeout=300)
        with Bus(endpoint, cell=CELL, name="soak") as bus:
            bus.wait_for(NEEDED, timeout=120)
            for k in tqdm(range(args.rollouts), desc="soak", unit="rollout", file=sys.stderr):
                req = m.RunRollout(id="", tier=args.tier, seed=args.seed + k, max_steps=args.steps)
                r = bus.call("orchestrator", req, timeout=1800, watch_s=5.0)
                rows.append({"rollout": k + 1, "seed": args.seed + k, "state": r.state, "actions": r.actions,
                             "wall_s": r.wall_time_s, "procs": reading(up.pids())})
                (out / "soak.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))  # so far
    finally:
        if up.p.poll() is None:
            up.stop()
    (out / "soak.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))

    first = rows[min(4, len(rows) - 1)]["procs"]
    last = rows[-1]["procs"]
    states = {}
    for r in rows:
        states[r["state"]] = states.get(r["state"], 0) + 1
    print(f"soak: {len(rows)} rollouts ({', '.join(f'{v} {k}' for k, v in sorted(states.items()))}) in "
          f"{time.monotonic() - t0:.0f} s; readings at rollout {rows[min(4, len(rows) - 1)]['rollout']} and {rows[-1]['rollout']}")
    print("| process | RSS at 5th (MB) | RSS at last (MB) | growth | median 3rd-7th (MB) | median last 5 (MB) | growth "
          "of medians | fds at 5th | fds at last | restarts |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    worst = 0.0
    for name in sorted(last):
        a, b = first.get(name, {}), last[name]
        restarts = len({r["procs"][name]["pid"] for r in rows if name in r["procs"]}) - 1
        ma, mb = window_median(rows[2:7], name), window_median(rows[-5:], name)
        if a.get("rss_mb") and b.get("rss_mb") and ma and mb:
            g, gm = 100 * (b["rss_mb"] - a["rss_mb"]) / a["rss_mb"], 100 * (mb - ma) / ma
            worst = max(worst, gm)
            print(f"| {name} | {a['rss_mb']:.1f} | {b['rss_mb']:.1f} | {g:+.1f}% | {ma:.1f} | {mb:.1f} | {gm:+.1f}% | "
                  f"{a['fds']} | {b['fds']} | {restarts} |")
        else:
            print(f"| {name} | - | - | - | - | - | - | - | - | {restarts} |")
    print(f"worst growth of the medians {worst:+.1f}% (target < 10%); results in {out / 'soak.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
