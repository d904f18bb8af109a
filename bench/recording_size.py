"""A recording's bytes per step: frames by reference, a grey image in one channel and 16-bit
depth (today) against frames carried inline in every perception request, three channels and
float32 depth (before), on the same rollouts at the shipped camera.

    python bench/recording_size.py [--seeds 1000000,1000003] [--tier 1] [--steps 3] [--out DIR]

Each seed runs once through `sgtm run --max-steps N --record` on a bus of its own. The
recording is then written again by the recorder's own writer (services/recorder/mcap_sink.py)
as the stack before sent it: every perception request carrying its frame, three channels of
texture, depth as float32 metres; and once with the frames inline in today's encoding, to
separate the two. So the three
files hold the same rollout, message for message. Prints the files' bytes per action (MCAP with
zstd chunks, as written) and the messages' raw bytes, the ratios against "before", beside the
target of a quarter, and the raw bytes per action by key.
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

import msgspec

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from replay.reader import Recording  # noqa: E402
from schemas import Array, codec, keys  # noqa: E402
from schemas import messages as m  # noqa: E402
from services.bus.ports import free_port  # noqa: E402
from services.recorder.mcap_sink import McapSink  # noqa: E402

MODES = ("before", "inline", "today")  # inline frames as before; inline frames in today's encoding; by reference


def record(seed: int, tier: int, steps: int, out: Path) -> tuple[Path, int]:
    rec = out / f"t{tier}_s{seed}.mcap"
    rec.unlink(missing_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "SGTM_INLINE_FRAMES"} | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "sgtm", "run", "--tier", str(tier), "--seed", str(seed), "--max-steps", str(steps),
           "--record", str(rec), "--bus", f"tcp/127.0.0.1:{free_port()}", "--cell", f"size{seed}", "--json"]
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return rec, json.loads(p.stdout.strip().splitlines()[-1])["actions"]


def as_before(f: m.CameraFrame) -> m.CameraFrame:
    """The frame as sensing sent it before: three channels of uint8, float32 depth in metres."""
    return msgspec.structs.replace(f, rgb=Array.of(f.image()), depth=Array.of(f.depth_m()), depth_unit=0.0)


def rewrite(src: Path, dst: Path, mode: str) -> None:
    """`src` as the stack in `mode` would have recorded it: the same messages, the frames inline
    in every request that refers to one (and, before, every frame as three channels and float32
    depth)."""
    frames: dict[tuple[int, str], m.CameraFrame] = {}
    sink = McapSink(str(dst), metadata={"bench": mode})
    for r in Recording(str(src)):
        data = r.data
        msg = codec.decode(data, m.AnyMessage)
        if isinstance(msg, m.CameraFrame):
            frames[(msg.seq, msg.digest)] = as_before(msg) if mode == "before" else msg
            data = codec.encode(frames[(msg.seq, msg.digest)])
        elif isinstance(getattr(msg, "frame", None), m.FrameRef):
            data = codec.encode(msgspec.structs.replace(msg, frame=frames[(msg.frame.seq, msg.frame.digest)]))
        sink.write(r.key, data, r.log_time_ns, r.publish_time_ns)
    sink.close()


def sizes(path: Path, actions: int) -> dict:
    by_key: Counter = Counter()
    for r in Recording(str(path)):
        k = keys.parse(r.key)
        by_key[f"{k[1]}/{k[2]}" if k else r.key] += len(r.data)
    n = max(1, actions)
    return {"file": path.stat().st_size / n, "raw": sum(by_key.values()) / n, "by_key": {k: v / n for k, v in by_key.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1000000,1000003")
    ap.add_argument("--tier", type=int, default=1)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--out", default=None, help="keep the recordings here (default: a temporary folder)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="sgtm-size-"))
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list[dict]] = {mode: [] for mode in MODES}
    for seed in map(int, args.seeds.split(",")):
        rec, actions = record(seed, args.tier, args.steps, out)
        rows["today"].append(sizes(rec, actions))
        for mode in ("before", "inline"):
            dst = out / f"{rec.stem}_{mode}.mcap"
            rewrite(rec, dst, mode)
            rows[mode].append(sizes(dst, actions))
        print(f"seed {seed}: {actions} actions; " + ", ".join(f"{mode} {rows[mode][-1]['file'] / 1e6:.1f} MB"
                                                           for mode in MODES) + " a step", file=sys.stderr)
    med = {mode: {k: statistics.median(r[k] for r in rs) for k in ("file", "raw")} for mode, rs in rows.items()}
    label = {"before": "inline, 3 channels, float32 depth (before)", "inline": "inline, grey in 1 channel, 16-bit depth",
             "today": "by reference, grey in 1 channel, 16-bit depth (today)"}
    print(f"recording bytes per action, tier {args.tier}, seeds {args.seeds}, {args.steps} steps each "
          f"(median over seeds)\n")
    print("| frames | file MB / action | raw MB / action | file vs before | target |")
    print("|---|---|---|---|---|")
    for mode in MODES:
        ratio = med[mode]["file"] / med["before"]["file"]
        print(f"| {label[mode]} | {med[mode]['file'] / 1e6:.2f} | {med[mode]['raw'] / 1e6:.2f} | {ratio:.3f} | "
              f"{'<= 0.25' if mode == 'today' else ''} |")
    print("\nraw MB per action by key (median over seeds)\n")
    print("| key | " + " | ".join(label[mode] for mode in MODES) + " |")
    print("|---" * (len(MODES) + 1) + "|")
    for k in sorted({k for rs in rows.values() for r in rs for k in r["by_key"]}):
        vals = [statistics.median(r["by_key"].get(k, 0.0) for r in rows[mode]) / 1e6 for mode in MODES]
        if max(vals) >= 0.005:
            print(f"| {k} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
