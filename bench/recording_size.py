"""A recording's bytes per step, perception requests carrying the frame (inline) against
referring to sensing's reply (the default), on the same rollouts at the shipped camera.

    python bench/recording_size.py [--seeds 1000000,1000003] [--tier 1] [--steps 4] [--out DIR]

Each seed runs twice through `sgtm run --max-steps N --record`, once with SGTM_INLINE_FRAMES=1
(the orchestrator's `--inline-frames`), once without, on a bus of its own; the two rollouts are
the same step for step (the replies do not depend on how the frame travelled). Prints, per
mode, the file's bytes per step (MCAP, zstd chunks, as written), the messages' raw bytes per
step by key, and the ratio against inline, beside the target of a quarter.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from replay.reader import Recording  # noqa: E402
from schemas import keys  # noqa: E402
from services.bus.ports import free_port  # noqa: E402


def run(seed: int, tier: int, steps: int, inline: bool, out: Path) -> dict:
    rec = out / f"t{tier}_s{seed}_{'inline' if inline else 'ref'}.mcap"
    env = {k: v for k, v in os.environ.items() if k != "SGTM_INLINE_FRAMES"} | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    if inline:
        env["SGTM_INLINE_FRAMES"] = "1"
    cmd = [sys.executable, "-m", "sgtm", "run", "--tier", str(tier), "--seed", str(seed), "--max-steps", str(steps),
           "--record", str(rec), "--bus", f"tcp/127.0.0.1:{free_port()}", "--cell", f"size{seed}", "--json"]
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    report = json.loads(p.stdout.strip().splitlines()[-1])
    by_key: Counter = Counter()
    for r in Recording(str(rec)):
        k = keys.parse(r.key)
        by_key[f"{k[1]}/{k[2]}" if k else r.key] += len(r.data)
    n = max(1, report["actions"])
    return {"file": rec.stat().st_size / n, "raw": sum(by_key.values()) / n, "by_key": {k: v / n for k, v in by_key.items()},
            "actions": report["actions"], "steps": [s["branch"] for s in report.get("steps", [])]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1000000,1000003")
    ap.add_argument("--tier", type=int, default=1)
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--out", default=None, help="keep the recordings here (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="sgtm-size-"))
    out.mkdir(parents=True, exist_ok=True)
    rows = {"inline": [], "ref": []}
    for seed in map(int, args.seeds.split(",")):
        for mode in ("inline", "ref"):
            rows[mode].append(run(seed, args.tier, args.steps, mode == "inline", out))
            print(f"seed {seed} {mode}: {rows[mode][-1]['actions']} actions, {rows[mode][-1]['file'] / 1e6:.1f} MB a step",
                  file=sys.stderr)
        if rows["inline"][-1]["steps"] != rows["ref"][-1]["steps"]:
            print(f"note: seed {seed}'s two rollouts took different branches", file=sys.stderr)
    med = {mode: {"file": statistics.median(r["file"] for r in rs), "raw": statistics.median(r["raw"] for r in rs)}
           for mode, rs in rows.items()}
    print(f"recording bytes per step, tier {args.tier}, seeds {args.seeds}, {args.steps} steps each (median over seeds)\n")
    print("| frames | file MB / step | raw MB / step | file vs inline | target |")
    print("|---|---|---|---|---|")
    for mode in ("inline", "ref"):
        ratio = med[mode]["file"] / med["inline"]["file"]
        print(f"| {'inline (before)' if mode == 'inline' else 'by reference'} | {med[mode]['file'] / 1e6:.2f} | "
              f"{med[mode]['raw'] / 1e6:.2f} | {ratio:.3f} | {'' if mode == 'inline' else '<= 0.25'} |")
    print("\nraw MB per step by key (median over seeds)\n")
    keys_ = sorted({k for rs in rows.values() for r in rs for k in r["by_key"]})
    print("| key | inline | by reference |")
    print("|---|---|---|")
    for k in keys_:
        vals = [statistics.median(r["by_key"].get(k, 0.0) for r in rows[mode]) / 1e6 for mode in ("inline", "ref")]
        if max(vals) >= 0.005:
            print(f"| {k} | {vals[0]:.2f} | {vals[1]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
