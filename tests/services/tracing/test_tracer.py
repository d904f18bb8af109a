"""The analytic tracer on frames rendered at test time, in process and over the bus."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

import schemas as s
from services.tracing.tracer import Tracer
from services.tracing.service import trace as trace_request
from tests.conftest import PY, spawn, stop, wait_services


@pytest.fixture(scope="module")
def scenes(heldout_scenes):
    return heldout_scenes[:3]


def _request(frame, start, mode, boxes):
    return s.TraceRequest(id="t:1", frame=frame, start=start, mode=mode,
                          targets=[s.Box(cls="knot", box=tuple(b), score=1.0) for b in boxes])


def test_certain_traces_reach_the_knot_nearest_the_endpoint(scenes):
    tracer = Tracer()
    certain = 0
    for frame, gt, px in scenes:
        boxes = [k.box_px for k in gt.knot_list]
        # the true first knot from each end: the knot whose arc is nearest that end
        first = [min(range(len(gt.knot_list)), key=lambda i: gt.knot_list[i].arc[0]),
                 max(range(len(gt.knot_list)), key=lambda i: gt.knot_list[i].arc[1])]
        for e, (uv, vis) in enumerate(zip(gt.endpoints_px, gt.endpoints_visible)):
            if not vis:
                continue
            r = trace_request(tracer, _request(frame, uv, "knot", boxes))
            assert r.status in ("TRACE_CERTAIN", "TRACE_UNCERTAIN")
            if r.status == "TRACE_CERTAIN":
                certain += 1
                assert r.target == first[e], (e, r.target, first, r.reason)
                assert r.paths[r.best][0] == pytest.approx(uv, abs=4)
                assert 0.05 < r.length_m < 2.7
    assert certain >= 3  # most traces on clean initial states are certain


def test_a_trace_through_a_possible_knot_is_uncertain(heldout_scenes):
    """A first knot the detector was unsure of (a possible knot, not a target): the trace goes
    through it to the next knot, and is then uncertain, not certain at the wrong knot."""
    tracer = Tracer()
    flipped = 0
    for frame, gt, _ in heldout_scenes:
        ks = gt.knot_list
        if len(ks) < 2:
            continue
        for e, (uv, vis) in enumerate(zip(gt.endpoints_px, gt.endpoints_visible)):
            first = min(range(len(ks)), key=lambda i: ks[i].arc[0]) if e == 0 else max(range(len(ks)), key=lambda i: ks[i].arc[1])
            if not vis:
                continue
            others = [k.box_px for i, k in enumerate(ks) if i != first]
            missed = _request(frame, uv, "knot", others)
            blind = trace_request(tracer, missed)
            warned = trace_request(tracer, msgspec.structs.replace(
                missed, possible_knots=[s.Box(cls="knot", box=tuple(ks[first].box_px), score=0.9)]))
            b = ks[first].box_px
            through = blind.paths and any(b[0] <= u <= b[2] and b[1] <= v <= b[3] for u, v in blind.paths[blind.best][:-1])
            assert warned.paths == blind.paths  # the same search: only the verdict may differ
            if through and blind.status == "TRACE_CERTAIN":
                assert warned.status == "TRACE_UNCERTAIN" and "possible knot 0" in warned.reason, warned.reason
                flipped += 1
            elif through:
                assert warned.status == "TRACE_UNCERTAIN"
            else:  # a possible knot off the best path changes nothing
                assert warned.status == blind.status
    assert flipped >= 1  # some traces were certain at the wrong knot without the possible knot


def test_endpoint_mode_stops_about_5_cm_down_the_cable(scenes):
    tracer = Tracer()
    frame, gt, px = scenes[0]
    uv = gt.endpoints_px[0]
    r = trace_request(tracer, _request(frame, uv, "endpoint", []))
    assert r.status == "TRACE_CERTAIN", r.reason
    assert 0.05 <= r.length_m < 0.06
    end = np.asarray(r.paths[r.best][-1])
    # it ended on the cable, near the true centre line about 5 cm from the end
    assert np.min(np.linalg.norm(px - end, axis=1)) < 4.0
    assert np.linalg.norm(end - np.asarray(uv)) > 10


def test_start_off_the_cable_is_a_clear_result(scenes):
    frame, gt, px = scenes[0]
    far = next((u, v) for u in range(20, 620, 40) for v in range(20, 460, 40)
               if np.min(np.linalg.norm(px - (u, v), axis=1)) > 40)
    r = trace_request(Tracer(), _request(frame, far, "knot", [k.box_px for k in gt.knot_list]))
    assert r.status == "TRACE_OFF_CABLE" and "no cable pixel" in r.reason and r.paths == []


def test_tracing_service_over_the_bus_is_deterministic(scenes, router):
    from services.bus import Bus

    p = spawn([PY, "-m", "services.tracing", "--cell", "tr"], endpoint=router)
    try:
        with Bus(router, cell="tr", name="t") as bus:
            wait_services(bus, ["tracing"], [p], timeout=60)
            frame, gt, _ = scenes[1]
            req = _request(frame, gt.endpoints_px[0], "knot", [k.box_px for k in gt.knot_list])
            raw = []
            bus.subscribe(bus.key("tracing", "rep"), lambda k, pl: raw.append(pl))
            a = bus.call("tracing", msgspec.structs.replace(req, id="same:1"), timeout=30)
            b = bus.call("tracing", msgspec.structs.replace(req, id="same:2"), timeout=30)
            assert isinstance(a, s.TraceResult) and a.paths
            # the same request gives the same reply, bit for bit (but for id and stamp)
            same = lambda r: s.encode(msgspec.structs.replace(r, id="", stamp_ns=0))  # noqa: E731
            assert same(a) == same(b)
    finally:
        assert stop(p) is not None


def test_the_last_frames_maps_are_kept_for_its_next_trace(scenes):
    """A frame traced again (the cache's same object) reuses its working frame and mask, and
    the reply is the one a fresh trace gives; another frame gets its own."""
    from services.tracing.service import LastFrame

    tracer, last = Tracer(), LastFrame()
    (frame, gt, _), (other, gt2, _) = scenes[0], scenes[1]
    boxes = [k.box_px for k in gt.knot_list]
    uv = gt.endpoints_px[0]
    first = trace_request(tracer, _request(frame, uv, "knot", boxes), last=last)
    maps = last.maps
    again = trace_request(tracer, _request(frame, uv, "knot", boxes), last=last)
    assert last.maps is maps and again == first == trace_request(tracer, _request(frame, uv, "knot", boxes))
    trace_request(tracer, _request(other, gt2.endpoints_px[0], "endpoint", []), last=last)
    assert last.frame is other and last.maps is not maps


def test_whole_cable_traces_run_through_the_loops_of_a_laid_out_cable():
    """A verification's last view of a real rollout (tier 1, seed 1000002, step 47: the cable
    laid out untangled, 11-15 crossings, some of a loop over itself at a shallow angle), its
    world state restored and rendered by the PhoXi. Where a loop crosses itself at a shallow
    angle, its two passes share pixels for a few centimetres: a path refused every step along
    its own trail got no further (docs/policy.md, "Whole-cable traces at the PhoXi"), one allowed
    `trail_run_mm` of it goes round every loop, both ways."""
    from orchestrator import traced_topology
    from orchestrator.config import POLICIES
    from services.sensing.frames import frame_message
    from services.tracing.service import LastFrame
    from services.tracing.tracer import TracerConfig
    from services.world import truth
    from services.world.camera import Camera
    from services.world.world import World
    from tests.conftest import REPO

    z = np.load(REPO / "tests" / "fixtures" / "laid_out_seed1000002_step47.npz")
    seed = int(z["seed"])
    world = World()
    cam = Camera(world, kind="phoxi")
    try:
        world.set_state({k: z[k] for k in z.files if k != "seed"})
        cam.use_rig(seed)
        true_px = np.asarray(cam.project(world.cable_points()))
        gt = truth.ground_truth(world.cable_points(), project=cam.project, image_size=(cam.width, cam.height))
        f = cam.render(seed=0, world_seed=seed)
    finally:
        cam.close()
    assert gt.knots == 0 and all(gt.endpoints_visible)
    frame = frame_message(0, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "test")
    ends = [(u - 12, v - 12, u + 12, v + 12) for u, v in gt.endpoints_px]

    def whole_cable(cfg, a, b):
        r = trace_request(Tracer(cfg), s.TraceRequest(id="t:1", frame=frame, start=((a[0] + a[2]) / 2, (a[1] + a[3]) / 2),
                                                      mode="cable", targets=[s.Box(cls="endpoint", box=b, score=1.0)]),
                          last=LastFrame())
        return traced_topology.whole_cable_path(frame, r.paths, b, POLICIES["sgtm2"].cable_length_m)

    for a, b in ((ends[0], ends[1]), (ends[1], ends[0])):
        path = whole_cable(TracerConfig(), a, b)
        assert path is not None
        # the path of the cable's length is the cable's: within 10 px (9 mm) of all its centre line
        q = traced_topology.resample(path, 2.0)
        near = np.min(np.linalg.norm(true_px[:, None, :] - q[None], axis=2), axis=1)
        assert (near < 10).mean() >= 0.98
        assert whole_cable(TracerConfig(trail_run_mm=0.0), a, b) is None
