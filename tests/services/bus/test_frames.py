"""Frames by reference: perception services resolve a FrameRef from the frames sensing replied
on the bus, answer one they never saw with an ErrorReply that says so, and keep a cache bounded
in bytes."""

from __future__ import annotations

import time

import numpy as np
import pytest

import schemas as s
from services.bus import Bus, RemoteError
from services.bus.frames import UNRESOLVED, FrameCache, UnresolvedFrame
from services.sensing.frames import frame_message
from tests.conftest import PY, spawn, stop, wait_services, wait_until


def a_frame(seq: int, h: int = 120, w: int = 160) -> s.CameraFrame:
    rng = np.random.default_rng(seq)
    rgb = np.full((h, w, 3), 60, np.uint8)
    rgb[h // 2 - 2: h // 2 + 2, 10: w - 10] = 230  # a bright strand across the frame
    depth = (1.0 + rng.normal(0, 1e-3, (h, w))).astype(np.float32)
    return frame_message(seq, rgb, depth, (200.0, 200.0, w / 2, h / 2), np.eye(4), "test")


def test_the_cache_resolves_what_sensing_replied_waits_for_a_late_frame_and_is_bounded_in_bytes(router):
    with Bus(router, cell="fr", name="detection") as svc, Bus(router, cell="fr", name="sensing") as sensing:
        one = a_frame(1)
        size = len(one.rgb.data) + len(one.depth.data)
        cache = FrameCache(svc, max_bytes=3 * size, wait_s=0.5)
        time.sleep(0.5)  # the subscription is up
        sensing.publish("sensing", "rep", one)
        assert cache.resolve(one.ref()).digest == one.digest
        assert cache.resolve(one) is one  # inline frames pass through
        # a reference may reach the service before its frame: it waits for it
        late = a_frame(2)
        t = time.monotonic()
        import threading

        threading.Timer(0.2, lambda: sensing.publish("sensing", "rep", late)).start()
        assert cache.resolve(late.ref()).digest == late.digest and time.monotonic() - t < 0.5
        # the same sequence number with other content (a restarted sensing) is another frame
        forged = s.FrameRef(seq=1, digest="00" * 16)
        t = time.monotonic()
        with pytest.raises(UnresolvedFrame, match=UNRESOLVED):
            cache.resolve(forged)
        assert 0.4 < time.monotonic() - t < 2.0  # waited its bound, no longer
        for seq in range(3, 7):
            sensing.publish("sensing", "rep", a_frame(seq))
        wait_until(lambda: (6, a_frame(6).digest) in cache._frames, what="the last frame")
        assert len(cache) == 3 and cache._bytes <= 3 * size  # the oldest went first
        with pytest.raises(UnresolvedFrame):
            cache.resolve(one.ref())


def test_a_service_answers_a_reference_as_it_answers_the_frame_inline_and_refuses_one_it_never_saw(router):
    p = spawn([PY, "-m", "services.tracing", "--bus", router, "--cell", "fr2"])
    try:
        with Bus(router, cell="fr2", name="orchestrator") as bus, Bus(router, cell="fr2", name="sensing") as sensing:
            wait_services(bus, ["tracing"], [p], timeout=120)
            f = a_frame(9)
            sensing.publish("sensing", "rep", f)

            def req(frame):
                return s.TraceRequest(id=bus.next_id(), frame=frame, start=(40.0, 60.0), mode="endpoint")

            inline = bus.call("tracing", req(f), timeout=30)
            by_ref = bus.call("tracing", req(f.ref()), timeout=30)
            assert by_ref.status == inline.status and by_ref.paths == inline.paths and inline.paths
            with pytest.raises(RemoteError, match=UNRESOLVED):
                bus.call("tracing", req(s.FrameRef(seq=10, digest="ab" * 16)), timeout=30)
            assert bus.call("tracing", req(f.ref()), timeout=30).paths == inline.paths  # still serving
    finally:
        stop(p)
