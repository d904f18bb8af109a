"""Sensing's resident memory against what it renders: why bench/soak.py reads medians.

    python bench/render_memory.py [--renders 12] [--scenes 10] [--seed 1000000]

In this one process, as the sensing service renders (services/world/camera.py, the PhoXi):
first one scene `--renders` times (the same state, the same rig), then `--scenes` other scenes
(a reset to another world seed each, a render of it), handing the heap's free memory back after
each render as the services do (services/bus/service.py `release_free_memory`). Prints the
resident memory less shared memory after each render and, per phase, its range. A flat first
phase and a wide second one say the memory follows the scene, not time.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MUJOCO_GL", "egl")

from bench.fuzz import rss_mb  # noqa: E402
from services.bus.service import release_free_memory  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--renders", type=int, default=12, help="renders of the one scene")
    ap.add_argument("--scenes", type=int, default=10, help="other scenes, one render each")
    ap.add_argument("--seed", type=int, default=1_000_000)
    args = ap.parse_args(argv)
    from services.world.camera import Camera
    from services.world.world import World

    world = World()
    world.reset(1, args.seed)
    cam = Camera(world, None, None, kind="phoxi")
    cam.render(seed=0, world_seed=args.seed)  # the renderer's buffers made before the first reading
    release_free_memory()
    phases: dict[str, list[float]] = {"one scene again": [], "other scenes": []}
    for k in range(args.renders):
        cam.render(seed=0, world_seed=args.seed)
        release_free_memory()
        phases["one scene again"].append(rss_mb(os.getpid()))
        print(f"one scene, render {k + 1}: {phases['one scene again'][-1]:.1f} MB", flush=True)
    for k in range(args.scenes):
        s = args.seed + 1 + k
        world.reset(1, s)
        cam.render(seed=k, world_seed=s)
        release_free_memory()
        phases["other scenes"].append(rss_mb(os.getpid()))
        print(f"scene of seed {s}: {phases['other scenes'][-1]:.1f} MB", flush=True)
    print(f"{'phase':<18} {'n':>3} {'min MB':>8} {'max MB':>8} {'range MB':>9}")
    for name, xs in phases.items():
        print(f"{name:<18} {len(xs):>3} {min(xs):>8.1f} {max(xs):>8.1f} {max(xs) - min(xs):>9.1f}")
    sys.stdout.flush()
    os._exit(0)  # the GL context's finaliser fails at interpreter exit (mujoco's egl module is gone by then)


if __name__ == "__main__":
    raise SystemExit(main())
