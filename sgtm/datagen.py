"""`sgtm datagen --n N --seed S --out DIR`: labelled frames of the simulated world.

Each world seed gives a chain of states: the initial state of its tier, then the states after
a few random primitives (aimed with the ground truth's oracle points plus noise, so they look
like the states met during untangling). Each state is rendered with its own lighting and noise
by the camera of its world's cell (`--camera`, the PhoXi by default), resampled to the scale the
perception services work at (services/vision/scale.py: the frames are what the networks see),
and labelled from the ground truth, projected through the camera's true pose:

    DIR/images/000000.png        RGB (at the working scale)
    DIR/depth/000000.png         depth in mm, uint16
    DIR/annotations.json         COCO: endpoint and knot boxes
    DIR/labels.jsonl             per frame: endpoints (pixel, visible), knots (box, the box round
                                 its arc and the box round its own crossings, kind, cage
                                 and pinch pixels and points, endpoint it is adjacent to, tail
                                 length), the ordered centre-line pixels with the over/under of
                                 each crossing, the cable's centre line (m, so labels can be
                                 derived again), the camera, tier, seed, state
    DIR/meta.json                how it was made
    DIR/options.json             the options it was made with (checked by --resume)

With `--during SHARE` each world seed gives one state instead, made as `sgtm eval perception`
makes its held-out states: the initial state or, for that share of the seeds, the state after
one random primitive executed once, refused or not (a chain retries a refused one, so its
states hold more loosened knots). Such frames, on training seeds, calibrate scores for the
states the evaluation meets.

Each knot's `box`, the one the trainers learn, is drawn round its whole arc; `--relabel DIR
--knot-boxes crossings` makes it the box round the knot's own crossings in every frame (the
frame's `knot_boxes` says which), and the trainers record which in their weights.

World seeds are S, S+1, ... and must stay below 1,000,000 (seeds from 1,000,000 up are kept
for evaluation). The same arguments give the same data.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from sgtm.seeds import EVAL_SEED_START

ENDPOINT_BOX_MM = 51.0  # endpoint boxes' side at the table (20 px of the 2.55 mm frames they were first drawn in)
STATES_PER_SEED = 3  # the initial state and two after random primitives
RENDERS_PER_STATE = 4  # frames of each state, under other lighting and noise (rendering is cheap)


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))


def random_primitive(world, truth, rng: np.random.Generator):
    """A plausible primitive for the state: aimed at the oracle points (noised) or the ends."""
    from schemas import messages as m

    P = world.cable_points()
    knots = [k for k in truth.knot_list if k.oracle is not None]
    r = rng.random()
    noise = lambda s: tuple(float(x) for x in (np.asarray(s) + np.r_[rng.normal(0, 0.003, 2), 0.0]))  # noqa: E731
    if knots and r < 0.55:
        k = knots[int(rng.integers(len(knots)))]
        if rng.random() < 0.5:
            return m.CagePinchDilation(id="gen", cage=noise(k.oracle.cage), pinch=noise(k.oracle.pinch),
                                       separation_m=float(rng.uniform(0.15, 0.6)))
        return m.PartialCagePinchDilation(id="gen", cage=noise(k.oracle.cage), pinch=noise(k.oracle.pinch))
    if r < 0.8:
        a, b = P[int(rng.integers(3, 10))], P[-int(rng.integers(4, 11))]
        left, right = (a, b) if a[0] <= b[0] else (b, a)
        return m.ReidemeisterMove(id="gen", left_grasp=noise(left), right_grasp=noise(right),
                                  lift_m=float(rng.uniform(0.15, 0.4)), spread_m=float(rng.uniform(0.5, 0.95)))
    g = P[int(rng.integers(0, len(P)))]
    return m.Exposure(id="gen", grasp=noise(g), target=(float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.05, 0.2)), 0.0))


def pinhole(intrinsics, world_from_camera):
    """world points (K, 3) -> pixels (K, 2) of a frame's camera (as recorded in labels)."""
    fx, fy, cx, cy = intrinsics
    T = np.linalg.inv(np.asarray(world_from_camera, float))

    def project(points):
        c = np.atleast_2d(np.asarray(points, float)) @ T[:3, :3].T + T[:3, 3]
        return np.stack([fx * c[:, 0] / c[:, 2] + cx, fy * c[:, 1] / c[:, 2] + cy], 1)

    return project


def label(points: np.ndarray, project, width: int, height: int, mm_per_px: float,
          knot_boxes: str = "arc") -> tuple[dict, object]:
    """Everything a frame's labels need, from the ground truth of the cable's centre line
    (`project`: world points to the frame's pixels, `mm_per_px` its scale at the table). Each
    knot has both boxes (services/world/truth.py KNOT_BOXES: `box_arc`, `box_crossings`) and
    `box`, the one of the kind `knot_boxes` that the trainers learn."""
    from services.world import truth as world_truth

    P = np.asarray(points, float)
    tr = world_truth.analyse(P)
    size = (width, height)
    gt = world_truth.ground_truth(P, project=project, image_size=size, truth=tr, knot_boxes=knot_boxes)
    cl = world_truth.centerline_labels(P, project, size)
    uv = np.asarray(project(P), float)
    eps = []
    for px, vis in zip(gt.endpoints_px, gt.endpoints_visible):
        h = ENDPOINT_BOX_MM / mm_per_px / 2
        eps.append({"px": list(px), "visible": bool(vis), "box": [px[0] - h, px[1] - h, px[0] + h, px[1] + h]})
    knots = []
    for ki, kt in zip(tr.knot_list, gt.knot_list):
        knots.append({"box": list(kt.box_px), **{f"box_{kind}": list(world_truth.knot_box_of(uv, ki, kind))
                                                  for kind in world_truth.KNOT_BOXES},
                      "arc": [int(ki.arc[0]), int(ki.arc[1])], "kind": kt.kind,
                      "cage_px": list(kt.cage_px), "pinch_px": list(kt.pinch_px),
                      "cage": list(kt.cage), "pinch": list(kt.pinch), "endpoint": ki.endpoint,
                      "adjacent": list(ki.adjacent), "tail_length_m": ki.tail_length_m,
                      "oracle": ki.oracle is not None})
    return {"knots": knots, "knot_boxes": knot_boxes, "endpoints": eps, "n_knots": gt.knots, "knots_agreed": gt.knots_agreed,
            "outside_workspace": gt.outside_workspace,
            "centerline": np.round(cl["pixels"], 2).tolist(), "centerline_visible": cl["visible"].tolist(),
            "crossings": cl["crossings"]}, tr


def relabel(folder: str, progress: bool = True, knot_boxes: str | None = None) -> int:
    """Derive every label of a datagen folder again from its stored centre lines and cameras
    (after the ground truth's rules change), rewriting labels.jsonl and annotations.json; with
    `knot_boxes` (services/world/truth.py KNOT_BOXES), each knot's `box` is of that kind, else
    of the kind each frame had (arc for frames labelled before there was a choice)."""
    from services.world.truth import KNOT_BOXES

    if knot_boxes is not None and knot_boxes not in KNOT_BOXES:
        raise ValueError(f"knot boxes are {' or '.join(KNOT_BOXES)}, not {knot_boxes!r}")
    root = Path(folder)
    lines = (root / "labels.jsonl").read_text().splitlines()
    coco = empty_coco()
    out = []
    it = lines
    if progress:
        from tqdm import tqdm

        it = tqdm(lines, desc="relabel", unit="frame", file=sys.stderr)
    for line in it:
        s = json.loads(line)
        lab, _ = label(np.asarray(s["cable"]), pinhole(s["intrinsics"], s["camera_pose"]), s["width"], s["height"],
                       s.get("mm_per_px", 2.55), knot_boxes or s.get("knot_boxes", "arc"))
        s |= lab
        out.append(json.dumps(s, default=_jsonable))
        _add_coco(coco, s)
    (root / "labels.jsonl").write_text("\n".join(out) + "\n")
    (root / "annotations.json").write_text(json.dumps(coco))
    return len(out)


def empty_coco() -> dict:
    return {"images": [], "annotations": [], "categories": [{"id": 1, "name": "endpoint"}, {"id": 2, "name": "knot"}]}


def make_folders(root: Path) -> None:
    """A datagen folder's image and depth folders."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)


def _add_coco(coco: dict, s: dict) -> None:
    coco["images"].append({"id": s["id"], "file_name": s["image"], "width": s["width"], "height": s["height"]})
    boxes = [(1, e["box"]) for e in s["endpoints"] if e["visible"]] + [(2, k["box"]) for k in s["knots"]]
    for cat, (x0, y0, x1, y1) in boxes:
        coco["annotations"].append({"id": len(coco["annotations"]) + 1, "image_id": s["id"], "category_id": cat,
                                    "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0), "iscrowd": 0})


def decoys_of(tier: int, seed: int, share: float) -> tuple[int, ...]:
    """Which knots of (tier, seed) are laid as decoys: each with probability `share`, drawn
    from the seed alone."""
    r = np.random.default_rng([seed, 11]).random(tier)
    return tuple(int(i) for i in np.flatnonzero(r < share))


def make_chain(args: tuple) -> list[dict]:
    """All frames of one world seed: (tier, seed, states, renders, width, height, decoy share,
    during) -> samples. `during` None: a chain of states; else one state (states is 1), as the
    evaluation's."""
    from services.motion.primitives import execute
    from services.world import truth as world_truth
    from services.world.camera import Camera
    from services.world.world import World

    tier, seed, states, renders, width, height, decoy_share, during, camera = args
    world = World()
    cam = Camera(world, width, height, kind=camera)
    rng = np.random.default_rng([seed, 7])
    decoys = decoys_of(tier, seed, decoy_share)
    world.reset(tier, seed, decoys=decoys)
    out = []
    after = "initial"
    if during is not None and rng.random() < during:  # executed once, refused or not, as the evaluation does
        cmd = random_primitive(world, world_truth.analyse(world.cable_points()), rng)
        after = f"{cmd.__struct_config__.tag}:{execute(world, cmd).status}"
    for k in range(states):
        samples, tr = render_samples(world, cam, rng, renders, tier=tier, seed=seed, state=k, after=after,
                                     decoys=list(decoys))
        out += samples
        if k + 1 < states:
            for _ in range(6):  # a refused command moves nothing: draw another
                cmd = random_primitive(world, tr, rng)
                res = execute(world, cmd)
                if res.status == "ok":
                    break
            after = f"{cmd.__struct_config__.tag}:{res.status}"
    cam.close()
    return out


def kept_chains(root: Path, per_chain: int, coco: dict) -> int:
    """For a resumed run: how many world seeds' frames labels.jsonl holds whole (a seed's
    `per_chain` frames, each a complete line); the rest of the file is cut off, the kept frames
    go into `coco`."""
    path = root / "labels.jsonl"
    lines = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                lines.append(json.loads(line))
            except json.JSONDecodeError:  # the line a kill cut short
                break
    chains = len(lines) // per_chain
    kept = lines[: chains * per_chain]
    path.write_text("".join(json.dumps(s) + "\n" for s in kept))
    for s in kept:
        _add_coco(coco, s)
    return chains


def write_samples(root: Path, chains, n: int, coco: dict, bar=None, start: int = 0) -> int:
    """Write the samples of `chains` (lists of samples) as frames `start`, `start` + 1, ... up
    to `n` (after the `start` frames labels.jsonl already holds)."""
    written = start
    with open(root / "labels.jsonl", "a" if start else "w") as lf:
        for chain in chains:
            for s in chain:
                if written >= n:
                    return written
                name = f"{written:06d}.png"
                (root / "images" / name).write_bytes(s.pop("rgb_png"))
                (root / "depth" / name).write_bytes(s.pop("depth_png"))
                s |= {"id": written, "image": f"images/{name}", "depth": f"depth/{name}", "width": s.pop("width_px"),
                      "height": s.pop("height_px")}
                lf.write(json.dumps(s, default=_jsonable) + "\n")
                _add_coco(coco, s)
                written += 1
                if bar is not None:
                    bar.update(1)
    return written


def render_samples(world, cam, rng, renders: int, **info) -> tuple[list[dict], object]:
    """The world's current state under `renders` lightings and noises, each frame resampled to
    the working scale as the perception services see it (every frame of the state at the
    first one's scale), labelled in its pixels; and the state's truth. The labels project
    through the camera's true pose (`cam.use_rig` placed it); `camera_pose` records it, and
    `reported_pose` the calibrated pose the frame carries."""
    import cv2

    from services.vision.scale import WORKING_MM_PER_PX, scaled_intrinsics, table_mm_per_pixel, working

    out, lab, tr, s = [], None, None, None
    cam.use_rig(info["seed"])
    true_pose = np.eye(4)
    true_pose[:3, :3], true_pose[:3, 3] = cam.R, cam.pos
    for _ in range(renders):  # the same state under other lighting, shade and noise
        render_seed = int(rng.integers(1 << 31))
        f = cam.render(seed=render_seed, world_seed=info["seed"])
        w = working(f.rgb, f.depth, f.intrinsics[0], WORKING_MM_PER_PX, s)
        K = scaled_intrinsics(*f.intrinsics, w.s)
        height_px, width_px = w.depth.shape
        if lab is None:
            s = w.s
            mm = table_mm_per_pixel(w.depth, K[0])
            lab, tr = label(world.cable_points(), pinhole(K, true_pose), width_px, height_px, mm)
            lab["mm_per_px"] = round(mm, 4)
        _, png = cv2.imencode(".png", cv2.cvtColor(w.rgb, cv2.COLOR_RGB2BGR))
        _, dpng = cv2.imencode(".png", np.clip(w.depth * 1000.0, 0, 65535).astype(np.uint16))
        out.append({**info, "render_seed": render_seed, "rgb_png": png.tobytes(), "depth_png": dpng.tobytes(),
                    "intrinsics": list(K), "camera_pose": true_pose.tolist(),
                    "reported_pose": np.asarray(f.world_from_camera).tolist(),
                    "cable": np.round(world.cable_points(), 6).tolist(), "width_px": width_px, "height_px": height_px,
                    **lab})
    return out, tr


def recorded_states(paths: list[str]):
    """(tier, seed, seq, state) of every world state in rollout recordings, training seeds only;
    also counts those skipped for being evaluation seeds."""
    from replay.reader import Recording
    from schemas import codec
    from schemas import messages as m

    skipped = 0
    for path in paths:
        for r in Recording(path):
            if not r.key.endswith("/motion/state"):
                continue
            st = codec.decode(r.data, m.SimState)
            if st.seed >= EVAL_SEED_START:
                skipped += 1
                continue
            yield st.tier, st.seed, st.seq, {k: a.numpy() for k, a in st.state.items()}
    if skipped:
        print(f"datagen: skipped {skipped} states of evaluation seeds (>= {EVAL_SEED_START:,})", file=sys.stderr)


def generate_from_recordings(paths: list[str], out: str, renders_per_state: int = 2, width: int | None = None,
                             height: int | None = None, n: int | None = None, progress: bool = True,
                             camera: str = "phoxi") -> dict:
    """Frames of the states met in recorded rollouts (the paper's data gathered during
    rollouts, as in DAgger): each state restored exactly, labelled from its truth, rendered."""
    from services.world.camera import Camera
    from services.world.world import World

    root = Path(out)
    make_folders(root)
    world = World()
    cam = Camera(world, width, height, kind=camera)
    coco = empty_coco()
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(unit="frame", desc="datagen from recordings", file=sys.stderr)

    def chains():
        for tier, seed, seq, state in recorded_states(paths):
            world.set_state(state)
            rng = np.random.default_rng([seed, seq, 11])
            yield render_samples(world, cam, rng, renders_per_state, tier=tier, seed=seed, state=seq, after="rollout")[0]

    try:
        written = write_samples(root, chains(), n or 10**9, coco, bar)
    finally:
        cam.close()
        if bar is not None:
            bar.close()
    (root / "annotations.json").write_text(json.dumps(coco))
    meta = {"n": written, "from_recordings": [str(p) for p in paths], "renders_per_state": renders_per_state,
            "camera": camera, "width": width, "height": height, "seconds": round(time.time() - t0, 1)}
    (root / "meta.json").write_text(json.dumps(meta, indent=2))
    return meta


def generate(n: int, seed: int, out: str, jobs: int = 1, width: int | None = None, height: int | None = None,
             states_per_seed: int = STATES_PER_SEED, renders_per_state: int = RENDERS_PER_STATE,
             allow_eval_seeds: bool = False, progress: bool = True, decoys: float = 0.0,
             during: float | None = None, camera: str = "phoxi", resume: bool = False) -> dict:
    """`n` frames of world seeds `seed`, `seed` + 1, ... into `out`. With `resume`, the world
    seeds whose frames an interrupted run already wrote whole are kept and the rest made (each
    seed's frames are a pure function of the seed: the folder is the one a single run makes)."""
    if during is not None:
        if not 0.0 <= during <= 1.0:
            raise ValueError(f"--during is a share of the seeds, from 0 to 1 (got {during})")
        states_per_seed = 1
    n_chains = -(-n // (states_per_seed * renders_per_state))
    if seed < 0:
        raise ValueError("--seed must be >= 0")
    if not allow_eval_seeds and seed + n_chains > EVAL_SEED_START:
        raise ValueError(f"training data uses world seeds below {EVAL_SEED_START:,}: seeds {seed}..{seed + n_chains - 1} "
                         f"cross it (seeds from {EVAL_SEED_START:,} up are for evaluation)")
    root = Path(out)
    make_folders(root)
    if not 0.0 <= decoys <= 1.0:
        raise ValueError(f"--decoys is a share of the knots, from 0 to 1 (got {decoys})")
    tasks = [((i % 3) + 1, seed + i, states_per_seed, renders_per_state, width, height, decoys, during, camera)
             for i in range(n_chains)]
    coco = empty_coco()
    options = {"seed": seed, "states_per_seed": states_per_seed, "renders_per_state": renders_per_state, "camera": camera,
               "width": width, "height": height, "decoys": decoys, "during": during}
    if resume and (root / "options.json").exists() and json.loads((root / "options.json").read_text()) != options:
        raise ValueError(f"--resume: {root} was made with other options ({(root / 'options.json').read_text().strip()})")
    (root / "options.json").write_text(json.dumps(options))
    done = kept_chains(root, states_per_seed * renders_per_state, coco) if resume else 0
    tasks = tasks[done:]
    t0 = time.time()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="frame", desc="datagen", file=sys.stderr, initial=min(n, len(coco["images"])))
    ctx = mp.get_context("spawn")  # never fork: a forked MuJoCo/GL or Zenoh state hangs
    pool = ctx.Pool(jobs) if jobs > 1 and tasks else None
    try:
        written = write_samples(root, pool.imap(make_chain, tasks) if pool else map(make_chain, tasks), n, coco, bar,
                                start=len(coco["images"]))
    finally:
        if pool:
            pool.terminate()
        if bar is not None:
            bar.close()
    (root / "annotations.json").write_text(json.dumps(coco))
    meta = {"n": written, "seed": seed, "seeds": [seed, seed + n_chains - 1], "states_per_seed": states_per_seed,
            "renders_per_state": renders_per_state, "camera": camera, "width": width, "height": height,
            "decoys": decoys, "during": during, "seconds": round(time.time() - t0, 1)}
    (root / "meta.json").write_text(json.dumps(meta, indent=2))
    return meta


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("datagen", help="render labelled frames of the simulated world (training data)")
    p.add_argument("--n", type=int, help="number of frames")
    p.add_argument("--seed", type=int, help="first world seed (all seeds stay below 1,000,000)")
    p.add_argument("--out", help="output folder")
    p.add_argument("--knot-boxes", choices=("arc", "crossings"), default=None,
                   help="with --relabel: each knot's training box round its whole arc or round its own crossings "
                        "(every label holds both; default: as the folder was labelled, arc when made)")
    p.add_argument("--relabel", metavar="DIR", default=None,
                   help="instead: derive the labels of an existing folder again from its stored centre lines")
    p.add_argument("--from-recordings", nargs="+", metavar="MCAP", default=None,
                   help="instead: frames of the world states in these rollout recordings (training seeds only)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (spawned)")
    p.add_argument("--resume", action="store_true",
                   help="keep the world seeds an interrupted run with the same options wrote whole, make the rest")
    p.add_argument("--camera", choices=("phoxi", "legacy"), default="phoxi", help="the simulated camera (default phoxi)")
    p.add_argument("--width", type=int, default=None, help="rendered frame width (default: the camera's own)")
    p.add_argument("--height", type=int, default=None, help="rendered frame height (default: the camera's own)")
    p.add_argument("--states-per-seed", type=int, default=STATES_PER_SEED)
    p.add_argument("--renders-per-state", type=int, default=RENDERS_PER_STATE)
    p.add_argument("--decoys", type=float, default=0.0, metavar="SHARE",
                   help="lay this share of the knots as decoys: unknots that look like them from above "
                        "(hard negatives for the knot verifier)")
    p.add_argument("--during", type=float, default=None, metavar="SHARE",
                   help="one state per seed, as `sgtm eval perception` makes them: the initial state or, for this "
                        "share of the seeds, the state after one random primitive executed once (calibration sets)")


def run(args: argparse.Namespace) -> int:
    if args.relabel:
        print(json.dumps({"relabelled": relabel(args.relabel, knot_boxes=args.knot_boxes)}))
        return 0
    if args.knot_boxes:
        print("sgtm datagen: --knot-boxes goes with --relabel DIR (frames are made with both boxes, `box` the arc's)",
              file=sys.stderr)
        return 2
    if args.from_recordings:
        if not args.out:
            print("sgtm datagen --from-recordings: --out is required", file=sys.stderr)
            return 2
        print(json.dumps(generate_from_recordings(args.from_recordings, args.out, args.renders_per_state, args.width,
                                                  args.height, args.n, camera=args.camera)))
        return 0
    if args.n is None or args.seed is None or not args.out:
        print("sgtm datagen: --n, --seed and --out are required (or --relabel DIR)", file=sys.stderr)
        return 2
    try:
        meta = generate(args.n, args.seed, args.out, args.jobs, args.width, args.height, args.states_per_seed,
                        args.renders_per_state, decoys=args.decoys, during=args.during, camera=args.camera,
                        resume=args.resume)
    except ValueError as e:
        print(f"sgtm datagen: {e}", file=sys.stderr)
        return 2
    print(json.dumps(meta))
    return 0
