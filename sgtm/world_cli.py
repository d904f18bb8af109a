"""`sgtm world sample | render`: build an initial state, print its ground truth, render it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("world", help="sample and render initial states of the simulated world")
    ws = p.add_subparsers(dest="world_cmd", required=True)
    for name, what in (("sample", "build the initial state of (tier, seed) and print its ground truth"),
                       ("render", "write the RGB and depth images of the initial state of (tier, seed)")):
        q = ws.add_parser(name, help=what)
        q.add_argument("--tier", type=int, required=True, choices=[1, 2, 3])
        q.add_argument("--seed", type=int, required=True)
        q.add_argument("--camera", choices=("phoxi", "legacy"), default="phoxi", help="the simulated camera (default phoxi)")
        q.add_argument("--width", type=int, default=None, help="frame width (default: the camera's own)")
        q.add_argument("--height", type=int, default=None, help="frame height (default: the camera's own)")
        if name == "sample":
            q.add_argument("--png", default=None, help="also write the rendered RGB frame here")
            q.add_argument("--json", action="store_true", help="one JSON object: knots, knot_types, centerline, endpoints")
        else:
            q.add_argument("--out", required=True, help="file prefix: writes PREFIX_rgb.png, PREFIX_depth.png (mm, 16 bit), "
                           "PREFIX_depth.npy (m) and PREFIX_camera.json (the intrinsics and the calibrated pose the frame carries)")


def _truth_dict(world) -> dict:
    from services.topology import count_knots, knot_arcs

    pts = world.cable_points()
    kc = count_knots(pts)
    return {
        "knots": kc.count,
        "knots_agreed": kc.agreed,
        "knot_types": [t for _, _, t in knot_arcs(pts)] if kc.count else [],
        "knot_arcs": [[int(a), int(b)] for a, b, _ in knot_arcs(pts)] if kc.count else [],
        "endpoints": np.round(pts[[0, -1]], 5).tolist(),
        "centerline": np.round(pts, 5).tolist(),
    }


def _render(world, width: int | None, height: int | None, seed: int, camera: str):
    from services.world.camera import Camera

    cam = Camera(world, width, height, kind=camera)
    try:
        return cam.render(seed=seed, world_seed=seed)
    finally:
        cam.close()


def run(args: argparse.Namespace) -> int:
    import cv2

    from services.world.world import World

    if args.seed < 0:
        print("sgtm world: --seed must be >= 0", file=sys.stderr)
        return 2
    world = World()
    info = world.reset(args.tier, args.seed)
    if args.world_cmd == "sample":
        d = _truth_dict(world) | {"tier": args.tier, "seed": args.seed,
                                  "layout": [getattr(k, "__dict__", str(k)) for k in info.knots]}
        if args.png:
            f = _render(world, args.width, args.height, args.seed, args.camera)
            cv2.imwrite(args.png, cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
        if args.json:
            print(json.dumps(d, default=str))
        else:
            print(f"tier {args.tier} seed {args.seed}: {d['knots']} knot(s) {d['knot_types']} "
                  f"{'(closures agree)' if d['knots_agreed'] else '(closures DISAGREE)'}")
            print(f"  arcs (vertex ranges): {d['knot_arcs']}")
            print(f"  endpoints (m): {d['endpoints']}")
            print(f"  layout: {d['layout']}")
            if args.png:
                print(f"  frame: {args.png}")
        return 0
    f = _render(world, args.width, args.height, args.seed, args.camera)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(f"{out}_rgb.png", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(f"{out}_depth.png", np.clip(f.depth * 1000.0, 0, 65535).astype(np.uint16))
    np.save(f"{out}_depth.npy", f.depth)
    fx, fy, cx, cy = f.intrinsics
    Path(f"{out}_camera.json").write_text(json.dumps({"fx": fx, "fy": fy, "cx": cx, "cy": cy,
                                                      "world_from_camera": np.asarray(f.world_from_camera).tolist()}))
    print(f"wrote {out}_rgb.png, {out}_depth.png, {out}_depth.npy, {out}_camera.json")
    return 0
