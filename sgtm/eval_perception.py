"""`sgtm eval perception --n N --seed S [--json]`: the perception services against the world's
ground truth, on freshly generated held-out states (world seeds from 1,000,000 up, never
trained on).

The services run as their own processes on a bus of their own, all at once, and every figure
goes through it: detection precision and recall at the operating threshold (an endpoint is
found when a box centre lies within 25.5 mm of it at the table, a knot at IoU 0.5), the share of boxes
scored 0.99 or more that are true, the tracer's certain share and correctness in both modes,
the cage-pinch pixel errors and certain share, the untie rate of the predicted points executed
in the simulated world beside that of the oracle points on the same knots, and the latency of
each service and of one whole perception step. Evaluation reads the ground truth; the
services never do.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from schemas import messages as m
from sgtm.seeds import EVAL_SEED_START
from services.vision.boxes import iou
from services.robot import pairing_reaches

ENDPOINT_MATCH_MM = 25.5
KNOT_IOU = 0.5
SCENES_DRAW = 2  # how make_scene draws a state from (seed, i); 2: a random stream per state
ENDPOINT_TRACE_OK_MM = 15.3


@dataclass
class Scene:
    tier: int
    seed: int
    frame: m.CameraFrame
    truth: m.GroundTruth
    analysis: object  # services.world.truth.Truth
    centerline_px: np.ndarray
    state: dict
    robot: np.ndarray | None = None  # packed bits (np.packbits) of the pixels the robot's arms and grippers fill


ROBOT_NEAR_MM = 15.0  # a false box whose centre lies this close to the robot is counted on it


_WORKER: dict = {}


def _scene_worker_init(width: int, height: int) -> None:
    from services.world.camera import Camera
    from services.world.world import World

    _WORKER["world"] = World()
    _WORKER["camera"] = Camera(_WORKER["world"], width, height)


def make_scene(args: tuple) -> Scene:
    """Held-out state `i` of the series from `seed`: a pure function of (seed, i), so that
    workers can make the states in any order."""
    from services.motion.primitives import execute
    from services.sensing.frames import frame_message
    from services.world import truth as world_truth
    from sgtm.datagen import random_primitive

    i, seed, during = args
    world, cam = _WORKER["world"], _WORKER["camera"]
    width, height = cam.width, cam.height
    rng = np.random.default_rng([seed, 11, i])
    tier, s = i % 3 + 1, seed + i
    world.reset(tier, s)
    cam.use_rig(s)  # the camera of this world's cell: its pixels are the ground truth's
    if rng.random() < during:
        execute(world, random_primitive(world, world_truth.analyse(world.cable_points()), rng))
    P = world.cable_points()
    tr = world_truth.analyse(P)
    gt = world_truth.ground_truth(P, project=cam.project, image_size=(width, height), truth=tr)
    f = cam.render(seed=s, world_seed=s)
    robot = None
    if f.classes is not None:
        from services.world import phoxi

        robot = np.packbits(f.classes == phoxi.ROBOT)
    return Scene(tier, s, frame_message(i, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "mujoco"),
                 gt, tr, cam.project(P), world.get_state(), robot)


def _made_scenes(tasks: list[tuple], jobs: int, width: int, height: int):
    """make_scene of each task, in order: by `jobs` spawned workers, or here."""
    import multiprocessing as mp

    if jobs > 1:
        with mp.get_context("spawn").Pool(jobs, _scene_worker_init, (width, height)) as pool:  # never fork MuJoCo/GL
            yield from pool.imap(make_scene, tasks)
        return
    _scene_worker_init(width, height)
    try:
        yield from map(make_scene, tasks)
    finally:
        _WORKER.pop("camera").close()
        _WORKER.clear()


def make_scenes(n: int, seed: int, width: int, height: int, during: float = 0.5, jobs: int = 1) -> list[Scene]:
    """`n` held-out states: initial states of every tier and, for a share `during`, the state
    after one random primitive (as met during untangling); made by `jobs` spawned workers."""
    from tqdm import tqdm

    if seed < EVAL_SEED_START:
        raise ValueError(f"evaluation uses world seeds from {EVAL_SEED_START:,} up (below are training seeds)")
    tasks = [(i, seed, during) for i in range(n)]
    return list(tqdm(_made_scenes(tasks, jobs, width, height), total=n, desc="held-out states", unit="state",
                     file=sys.stderr))


@dataclass
class Tally:
    tp: int = 0
    fp: int = 0
    found: int = 0
    truth: int = 0
    hi_true: int = 0  # boxes scored >= 0.99
    hi_all: int = 0

    def precision(self):
        return self.tp / max(1, self.tp + self.fp)

    def recall(self):
        return self.found / max(1, self.truth)


@dataclass
class Results:
    endpoint: Tally = field(default_factory=Tally)
    knot: Tally = field(default_factory=Tally)
    # (certain, reached the first knot from the endpoint, reached the first *detected* knot):
    # the tracer can only stop in a box the detector gave it, so the third judges the tracer alone
    traces: list = field(default_factory=list)
    endpoint_traces: list = field(default_factory=list)
    cage_err: list = field(default_factory=list)
    pinch_err: list = field(default_factory=list)
    cp_certain: list = field(default_factory=list)
    untie_pred: list = field(default_factory=list)
    untie_oracle: list = field(default_factory=list)
    false_on_robot: dict = field(default_factory=lambda: {"endpoint": 0, "knot": 0})  # false boxes at the robot
    latency: dict = field(default_factory=lambda: {"detection": [], "tracing": [], "cagepinch": [], "step": []})


def match_detections(boxes: list[m.Box], sc: Scene, px_mm: float, res: Results):
    from orchestrator.policy import centre
    """Count detections against the truth; return {truth endpoint index: box}, {truth knot index: box}."""
    eps = [(i, p) for i, (p, v) in enumerate(zip(sc.truth.endpoints_px, sc.truth.endpoints_visible)) if v]
    kn = list(enumerate(k.box_px for k in sc.truth.knot_list))
    got_e, got_k = {}, {}
    for b in sorted(boxes, key=lambda b: -b.score):
        if b.cls == "endpoint":
            tally, cands = res.endpoint, [(i, p) for i, p in eps if i not in got_e]
            best = min(cands, key=lambda ip: math.dist(centre(b.box), ip[1]), default=None)
            ok = best is not None and math.dist(centre(b.box), best[1]) <= ENDPOINT_MATCH_MM * px_mm
            if ok:
                got_e[best[0]] = b
        else:
            tally, cands = res.knot, [(i, kb) for i, kb in kn if i not in got_k]
            best = max(cands, key=lambda ik: iou(b.box, ik[1]), default=None)
            ok = best is not None and iou(b.box, best[1]) >= KNOT_IOU
            if ok:
                got_k[best[0]] = b
        tally.tp += ok
        tally.fp += not ok
        if not ok and near_robot(sc, centre(b.box), ROBOT_NEAR_MM * px_mm):
            res.false_on_robot[b.cls] += 1
        if b.score >= 0.99:
            tally.hi_all += 1
            tally.hi_true += ok
    res.endpoint.truth += len(eps)
    res.endpoint.found += len(got_e)
    res.knot.truth += len(kn)
    res.knot.found += len(got_k)
    return got_e, got_k


def near_robot(sc: Scene, uv, radius_px: float) -> bool:
    """Does pixel `uv` lie within `radius_px` of a pixel the robot fills in the scene's frame?"""
    if sc.robot is None:
        return False
    K = sc.frame.intrinsics
    mask = np.unpackbits(sc.robot, count=K.width * K.height).reshape(K.height, K.width)
    r = int(math.ceil(radius_px))
    u, v = int(round(uv[0])), int(round(uv[1]))
    win = mask[max(0, v - r): v + r + 1, max(0, u - r): u + r + 1]
    if not win.any():
        return False
    vv, uu = np.nonzero(win)
    return bool(np.min(np.hypot(uu + max(0, u - r) - u, vv + max(0, v - r) - v)) <= radius_px)


def first_knot_from(sc: Scene, endpoint: int, among=None) -> int | None:
    """The truth knot met first along the cable from an endpoint (of `among` indices, if given)."""
    ks = sc.truth.knot_list
    idx = [i for i in range(len(ks)) if among is None or i in among]
    if not idx:
        return None
    return min(idx, key=lambda i: ks[i].arc[0]) if endpoint == 0 else max(idx, key=lambda i: ks[i].arc[1])


def untie(state: dict, cage, pinch, separation: float) -> bool:
    """Execute one cage-pinch dilation from `state` in the simulated world: did a knot go?"""
    from services.motion.primitives import execute
    from services.topology import count_knots

    w = _world()
    w.set_state(state)
    before = count_knots(w.cable_points()).count
    sep = min(separation, 1.05)
    while True:  # as the policy does: shorter separations where the arms cannot stand so far apart
        r = execute(w, m.CagePinchDilation(id="eval", cage=cage, pinch=pinch, separation_m=round(sep, 3)))
        if r.status == "ok" or "stand" not in r.reason or sep - 0.05 < 0.25:
            break
        sep -= 0.05
    return r.status == "ok" and count_knots(w.cable_points()).count < before


_W = None


def _world():
    global _W
    if _W is None:
        from services.world.world import World

        _W = World()
    return _W


def published(bus, frame: m.CameraFrame) -> m.FrameRef:
    """The frame published on sensing/rep, as the sensing service replies it in a rollout, and
    the reference the requests then carry."""
    from services.sensing.frames import sensed

    f = sensed(frame)
    bus.publish("sensing", "rep", f)
    return f.ref()


def evaluate(scenes: list[Scene], bus, untie_n: int, margin: float = 0.1, inline: bool = False) -> Results:
    from tqdm import tqdm

    from orchestrator.pixels import grasp_point, px_per_mm  # the grasp targets exactly as the policy makes them
    from orchestrator.policy import centre, snap_radius_px
    from services.sensing.frames import sensed

    res = Results()
    untie_jobs = []
    for sc in tqdm(scenes, desc="perception", unit="frame", file=sys.stderr):
        # the requests refer to the frame, as the orchestrator's do (inline: carry it)
        frame = sensed(sc.frame) if inline else published(bus, sc.frame)
        t_step, not_step = time.perf_counter(), 0.0
        t = time.perf_counter()
        det = bus.call("detection", m.DetectRequest(id="", frame=frame), timeout=60)
        res.latency["detection"].append((time.perf_counter() - t) * 1e3)
        px_mm = px_per_mm(sc.frame)
        got_e, got_k = match_detections(det.boxes, sc, px_mm, res)
        knots = [b for b in det.boxes if b.cls == "knot"]
        step_done = False
        for e, eb in got_e.items():
            # endpoint-grasp trace: ends on the cable about 5 cm down from the end
            t = time.perf_counter()
            tr = bus.call("tracing", m.TraceRequest(id="", frame=frame, start=centre(eb.box), mode="endpoint"), timeout=60)
            res.latency["tracing"].append((time.perf_counter() - t) * 1e3)
            not_step += time.perf_counter() - t  # a Reidemeister grasp's trace, not part of the knot step
            if tr.status != "TRACE_OFF_CABLE":
                ok = False
                if tr.status == "TRACE_CERTAIN" and tr.paths:
                    end = np.asarray(tr.paths[tr.best][-1])
                    ok = bool(np.min(np.linalg.norm(sc.centerline_px - end, axis=1)) <= ENDPOINT_TRACE_OK_MM * px_mm)
                res.endpoint_traces.append((tr.status == "TRACE_CERTAIN", ok))
            if not knots:
                continue
            t = time.perf_counter()
            tr = bus.call("tracing", m.TraceRequest(id="", frame=frame, start=centre(eb.box), mode="knot", targets=knots,
                                                     possible_knots=det.possible_knots), timeout=60)
            res.latency["tracing"].append((time.perf_counter() - t) * 1e3)
            want = first_knot_from(sc, e)
            hit = knots[tr.target] if tr.target >= 0 else None
            right = hit is not None and want is not None and iou(hit.box, sc.truth.knot_list[want].box_px) >= KNOT_IOU
            want_seen = first_knot_from(sc, e, among=got_k)
            right_seen = hit is not None and want_seen is not None and hit is got_k[want_seen]
            res.traces.append((tr.status == "TRACE_CERTAIN", right, right_seen))
            if tr.status != "TRACE_CERTAIN" or not right:
                continue
            tail = tr.paths[tr.best][-12:]
            t = time.perf_counter()
            cp = bus.call("cagepinch", m.CagePinchRequest(id="", frame=frame, crop_box=hit.box, trace_tail=tail), timeout=60)
            res.latency["cagepinch"].append((time.perf_counter() - t) * 1e3)
            if not step_done:
                res.latency["step"].append((time.perf_counter() - t_step - not_step) * 1e3)
                step_done = True
            kt = sc.truth.knot_list[want]
            res.cage_err.append(math.dist(cp.cage, kt.cage_px))
            res.pinch_err.append(math.dist(cp.pinch, kt.pinch_px))
            res.cp_certain.append(cp.status == "NETWORK_CERTAIN")
            ki = sc.analysis.knot_list[want]
            # only knots the arms can untie where they lie (an exposure first is the policy's business)
            if ki.oracle is not None and len(untie_jobs) < untie_n and pairing_reaches(ki.oracle.cage, ki.oracle.pinch):
                sep = min(1.05, tr.length_m + margin)
                snap = snap_radius_px(sc.frame)  # the grasp targets exactly as the policy makes them
                untie_jobs.append((sc.state, grasp_point(sc.frame, cp.cage, snap), grasp_point(sc.frame, cp.pinch, snap),
                                   tuple(ki.oracle.cage), tuple(ki.oracle.pinch), sep, min(1.05, ki.oracle.tail_length_m + margin)))
    for state, c, p, oc, op, sep, osep in tqdm(untie_jobs, desc="untie in sim", unit="knot", file=sys.stderr):
        res.untie_pred.append(untie(state, c, p, sep))
        res.untie_oracle.append(untie(state, oc, op, osep))
    return res


def summary(res: Results) -> dict:
    share = lambda xs: round(sum(xs) / len(xs), 4) if xs else None  # noqa: E731
    med = lambda xs: round(statistics.median(xs), 2) if xs else None  # noqa: E731
    certain = [c for c, _, _ in res.traces]
    ecertain = [c for c, _ in res.endpoint_traces]
    return {
        "endpoint_precision": round(res.endpoint.precision(), 4), "endpoint_recall": round(res.endpoint.recall(), 4),
        "knot_precision": round(res.knot.precision(), 4), "knot_recall": round(res.knot.recall(), 4),
        "endpoint_precision_at_0.99": round(res.endpoint.hi_true / max(1, res.endpoint.hi_all), 4),
        "knot_precision_at_0.99": round(res.knot.hi_true / max(1, res.knot.hi_all), 4),
        "false_endpoints_on_robot": res.false_on_robot["endpoint"], "false_knots_on_robot": res.false_on_robot["knot"],
        "trace_certain_share": share(certain), "trace_certain_correct": share([r for c, r, _ in res.traces if c]),
        "trace_certain_correct_of_detected": share([r for c, _, r in res.traces if c]),
        "endpoint_trace_certain_share": share(ecertain),
        "endpoint_trace_correct": share([r for c, r in res.endpoint_traces if c]),
        "cage_px_error": med(res.cage_err), "pinch_px_error": med(res.pinch_err),
        "cagepinch_certain_share": share(res.cp_certain),
        "cagepinch_untie_rate": share(res.untie_pred), "oracle_untie_rate": share(res.untie_oracle),
        "untie_knots": len(res.untie_pred),
        "latency_ms": {k: med(v) for k, v in res.latency.items()},
        "counts": {"endpoints": res.endpoint.truth, "knots": res.knot.truth, "knot_traces": len(res.traces),
                   "endpoint_traces": len(res.endpoint_traces), "cagepinch": len(res.cp_certain)},
    }


def print_table(d: dict) -> None:
    rows = [("endpoints: precision / recall", f"{d['endpoint_precision']:.3f} / {d['endpoint_recall']:.3f}", "0.97 / 0.99"),
            ("knots: precision / recall", f"{d['knot_precision']:.3f} / {d['knot_recall']:.3f}", "0.95 / 0.97"),
            ("share true of boxes >= 0.99 (endpoint, knot)", f"{d['endpoint_precision_at_0.99']:.3f}, {d['knot_precision_at_0.99']:.3f}", "0.99"),
            ("false boxes at the robot (endpoints, knots)", f"{d['false_endpoints_on_robot']}, {d['false_knots_on_robot']}", "0, 0"),
            ("knot traces: certain share / certain correct", f"{d['trace_certain_share']} / {d['trace_certain_correct']}", "- / 0.98"),
            ("  certain correct, of the knots detected", f"{d['trace_certain_correct_of_detected']}", "0.98"),
            ("endpoint traces: certain share / correct", f"{d['endpoint_trace_certain_share']} / {d['endpoint_trace_correct']}", ""),
            ("cage / pinch error (median px)", f"{d['cage_px_error']} / {d['pinch_px_error']}", ""),
            ("cage-pinch certain share", f"{d['cagepinch_certain_share']}", ""),
            (f"untie rate: predicted vs oracle ({d['untie_knots']} knots)", f"{d['cagepinch_untie_rate']} vs {d['oracle_untie_rate']}", ""),
            ("latency ms: detection / tracing / cagepinch / step",
             " / ".join(str(d["latency_ms"][k]) for k in ("detection", "tracing", "cagepinch", "step")), "60 / 60 / 60 / 150")]
    w = max(len(r[0]) for r in rows)
    print(f"| {'measure':<{w}} | value | target |\n|{'-' * (w + 2)}|---|---|")
    for r in rows:
        print(f"| {r[0]:<{w}} | {r[1]} | {r[2]} |")


def start_services(endpoint: str, cell: str, extra: dict[str, list[str]]) -> list[subprocess.Popen]:
    """A router and the three perception services (with `extra` arguments each) on a bus of their own."""
    env = os.environ | {"SGTM_BUS": endpoint, "SGTM_CELL": cell, "PYTHONUNBUFFERED": "1", "SGTM_TORCH_THREADS": "1"}
    cmds = [[sys.executable, "-m", "sgtm", "bus", "--bus", endpoint]]
    cmds += [[sys.executable, "-m", f"services.{name}", *extra.get(name, [])] for name in ("detection", "tracing", "cagepinch")]
    procs: list[subprocess.Popen] = []
    try:
        for cmd in cmds:
            procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    except BaseException:  # interrupted half way: leave none of them running
        stop_services(procs)
        raise
    return procs


def stop_services(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):
        p.terminate()
        p.wait(30)


def world_version() -> str:
    """A digest of the code that makes the states and their ground truth (the world package, the
    primitives the states are moved by, and the knot invariant): states cached by other code
    are other states."""
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "services"
    h = hashlib.sha1()
    for f in sorted((root / "world").glob("*.py")) + sorted((root / "motion").glob("*.py")) + [root / "topology.py"]:
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:12]


def detector_knot_boxes(weights: str | None) -> str:
    """What the detector's knot boxes are drawn round (its training frames' kind,
    services/world/truth.py KNOT_BOXES); "arc" for weights trained before there was a choice."""
    from pathlib import Path

    from services.detection import model as detection_model

    _, _, meta = detection_model.load(Path(weights) if weights else detection_model.WEIGHTS)
    return meta.get("knot_boxes", "arc")


def with_knot_boxes(scenes: list[Scene], kind: str) -> list[Scene]:
    """The scenes with their true knot boxes of `kind`, from their centre lines' pixels (the
    scenes are made with the arc's)."""
    import dataclasses

    from msgspec.structs import replace

    from services.world.truth import knot_box_of

    if kind == "arc":
        return scenes
    out = []
    for sc in scenes:
        knots = [replace(k, box_px=knot_box_of(sc.centerline_px, ki, kind))
                 for k, ki in zip(sc.truth.knot_list, sc.analysis.knot_list)]
        out.append(dataclasses.replace(sc, truth=replace(sc.truth, knot_list=knots)))
    return out


def cached_scenes(path: str | None, n: int, seed: int, width: int, height: int, jobs: int = 1) -> list[Scene]:
    """make_scenes, kept in `path` (a pickle this command wrote) and read back when it was made
    with the same n, seed and frame size by the same world code."""
    import pickle

    key = {"n": n, "seed": seed, "width": width, "height": height, "world": world_version(), "draw": SCENES_DRAW}
    if path and os.path.exists(path):
        with open(path, "rb") as f:
            kept = pickle.load(f)
        if kept.get("key") == key:
            print(f"eval: {n} held-out states read from {path}", file=sys.stderr)
            return kept["scenes"]
        print(f"eval: {path} holds other states ({kept.get('key')}); making them again", file=sys.stderr)
    scenes = make_scenes(n, seed, width, height, jobs=jobs)
    if path:
        tmp = f"{path}.tmp"
        with open(tmp, "wb") as f:
            pickle.dump({"key": key, "scenes": scenes}, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    return scenes


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate against the simulated world's ground truth")
    es = p.add_subparsers(dest="eval_what", required=True)
    q = es.add_parser("perception", help="the perception services on held-out states")
    q.add_argument("--n", type=int, default=200, help="held-out states (at least 200 for the issue's figures)")
    q.add_argument("--seed", type=int, default=EVAL_SEED_START, help="first world seed (>= 1,000,000)")
    q.add_argument("--untie", type=int, default=30, help="knots whose predicted and oracle points are executed")
    q.add_argument("--json", action="store_true")
    q.add_argument("--detection-weights", default=None)
    q.add_argument("--verifier", action="store_true", help="the detection service scores knot boxes by the knot verifier")
    q.add_argument("--possible-floor", type=float, default=None, metavar="SCORE",
                   help="the detection service's possible-knot floor: a knot trace through a possible knot is uncertain")
    q.add_argument("--knot-boxes", choices=("arc", "crossings"), default=None,
                   help="true knot boxes round the knot's whole arc or its own crossings (default: what the "
                        "detector's weights learned)")
    q.add_argument("--cagepinch-weights", default=None)
    q.add_argument("--kappa", type=float, default=None)
    q.add_argument("--scenes", default=None, metavar="FILE",
                   help="keep the held-out states in FILE and reuse them when n, seed and size match "
                        "(they do not depend on the weights, and making them is most of the time)")
    q.add_argument("--jobs", type=int, default=1, help="spawned workers that make the held-out states (each state is "
                   "a pure function of seed and index, so the states do not depend on it)")
    q.add_argument("--width", type=int, default=None, help="frame width (default: the camera's own)")
    q.add_argument("--height", type=int, default=None, help="frame height (default: the camera's own)")
    q.add_argument("--inline-frames", action="store_true",
                   help="perception requests carry the frame instead of referring to it (the latency of tools and old recordings)")


def run(args) -> int:
    from services.bus import Bus
    from services.bus.ports import free_endpoint
    from sgtm.stack import interrupt_on_sigterm

    interrupt_on_sigterm()  # a `kill` stops the services this starts too, as Ctrl-C does
    try:
        scenes = cached_scenes(args.scenes, args.n, args.seed, args.width, args.height, args.jobs)
        knot_boxes = args.knot_boxes or detector_knot_boxes(args.detection_weights)
        scenes = with_knot_boxes(scenes, knot_boxes)
    except (ValueError, OSError) as e:
        print(f"sgtm eval perception: {e}", file=sys.stderr)
        return 2
    endpoint = free_endpoint()
    extra = {"detection": (["--weights", args.detection_weights] if args.detection_weights else [])
             + (["--verifier"] if args.verifier else [])
             + (["--possible-floor", str(args.possible_floor)] if args.possible_floor is not None else []),
             "cagepinch": (["--weights", args.cagepinch_weights] if args.cagepinch_weights else [])
             + (["--kappa", str(args.kappa)] if args.kappa is not None else [])}
    procs: list[subprocess.Popen] = []
    try:
        procs = start_services(endpoint, "eval", extra)
        with Bus(endpoint, cell="eval", name="eval", connect_timeout=30) as bus:
            bus.wait_for(["detection", "tracing", "cagepinch"], timeout=120)
            d = summary(evaluate(scenes, bus, args.untie, inline=args.inline_frames))
    except KeyboardInterrupt:
        print("sgtm eval perception: interrupted; the services it started are stopped", file=sys.stderr)
        return 130
    finally:
        stop_services(procs)
    d |= {"n": args.n, "seed": args.seed, "knot_boxes": knot_boxes}
    print(json.dumps(d)) if args.json else print_table(d)
    return 0
