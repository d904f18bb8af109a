"""The shipped cage-pinch ensemble on held-out frames rendered at test time, in process and as a
service over the bus beside the detection service."""

from __future__ import annotations

import msgpack
import msgspec
import pytest

import schemas as s
from services.cagepinch import model as cagepinch_model
from tests.conftest import PY, spawn, stop, wait_services

pytestmark = pytest.mark.skipif(not cagepinch_model.WEIGHTS.exists(), reason="no shipped weights")


def test_cagepinch_points_lie_in_the_crop_and_are_deterministic(heldout_scenes):
    ens = cagepinch_model.load()
    frame, gt, px = heldout_scenes[0]
    k = gt.knot_list[0]
    g = cagepinch_model.crop_geometry(k.box_px)
    x = cagepinch_model.crop_input(frame.image(), frame.depth_m(), g, px[max(0, k.arc[0] - 10): k.arc[0] + 1], ens.height_ref)
    a, b = ens(x), ens(x)
    assert a.heatmaps.tobytes() == b.heatmaps.tobytes() and (a.cage, a.pinch) == (b.cage, b.pinch)
    assert all(0 <= c < cagepinch_model.CROP for c in (*a.cage, *a.pinch))
    assert len(ens.members) == 3


def test_detection_and_cagepinch_services_over_the_bus(router, heldout_scenes):
    from services.bus import Bus

    procs = [spawn([PY, "-m", "services.detection", "--cell", "pc"], endpoint=router),
             spawn([PY, "-m", "services.cagepinch", "--cell", "pc"], endpoint=router)]
    try:
        with Bus(router, cell="pc", name="t") as bus:
            wait_services(bus, ["detection", "cagepinch"], procs, timeout=120)
            frame, gt, px = heldout_scenes[1]
            r1 = bus.call("detection", s.DetectRequest(id="d:1", frame=frame), timeout=60)
            r2 = bus.call("detection", s.DetectRequest(id="d:2", frame=frame), timeout=60)
            same = lambda r: s.encode(msgspec.structs.replace(r, id="", stamp_ns=0))  # noqa: E731
            assert isinstance(r1, s.DetectResult) and same(r1) == same(r2) and r1.threshold == 0.99
            assert all(b.cls == "knot" and b.score < 0.99 for b in r1.possible_knots)
            k = gt.knot_list[0]
            req = s.CagePinchRequest(id="c:1", frame=frame, crop_box=k.box_px,
                                     trace_tail=[tuple(p) for p in px[max(0, k.arc[0] - 10): k.arc[0] + 1]], want_heatmaps=True)
            c1 = bus.call("cagepinch", req, timeout=60)
            c2 = bus.call("cagepinch", msgspec.structs.replace(req, id="c:2"), timeout=60)
            assert same(c1) == same(c2)
            assert c1.status in ("NETWORK_CERTAIN", "NETWORK_UNCERTAIN") and c1.kappa == cagepinch_model.PAPER_KAPPA
            assert c1.heatmaps.numpy().shape == (2, cagepinch_model.CROP, cagepinch_model.CROP)
            box = k.box_px
            pad = max(box[2] - box[0], box[3] - box[1])
            assert box[0] - pad <= c1.cage[0] <= box[2] + pad and box[1] - pad <= c1.cage[1] <= box[3] + pad
            # a malformed request gets an error reply and the service keeps serving
            got = []
            bus.subscribe(bus.key("detection", "rep"), lambda _k, p: got.append(p))
            bus.put(bus.key("detection", "req"), msgpack.packb({"type": "DetectRequest/1", "id": "bad", "frame": 3}))
            from tests.conftest import wait_until

            err = wait_until(lambda: next((x for x in (s.decode(p, s.ErrorReply | s.DetectResult | s.Pong) for p in got)
                                           if getattr(x, "id", "") == "bad"), None), 10, what="error reply")
            assert isinstance(err, s.ErrorReply) and err.kind == "malformed" and "frame" in err.reason
            assert isinstance(bus.call("detection", s.Ping(id=""), timeout=10), s.Pong)
    finally:
        for p in procs:
            stop(p)
