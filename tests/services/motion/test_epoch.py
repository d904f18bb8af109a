"""A killed motion service comes back on its default world, in a new epoch: it never serves
the rollout it did not reset, and sensing never renders the old world again (real processes)."""

from __future__ import annotations

import signal

import pytest

import schemas as s
from services.bus import Bus, RemoteError
from tests.conftest import PY, free_port, spawn, stop, wait_router, wait_services, wait_until


def motion(endpoint):
    return spawn([PY, "-m", "services.motion", "--cell", "ep", "--tier", "1", "--seed", "1000000"], endpoint=endpoint)


def test_a_restarted_motion_service_refuses_the_old_epoch_and_sensing_follows_the_new_one():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = [spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint])]
    wait_router(endpoint)
    procs += [motion(endpoint), spawn([PY, "-m", "services.sensing", "--cell", "ep"], endpoint=endpoint)]
    bus = Bus(endpoint, cell="ep", name="test")
    states = []
    bus.subscribe_typed("motion", "state", states.append)
    try:
        wait_services(bus, ["motion", "sensing"], procs)
        r = bus.call("motion", s.ResetWorld(id="", tier=2, seed=1_000_001), timeout=180)
        old = r.epoch
        assert r.status == "ok" and old
        ok = bus.call("motion", s.Exposure(id="", grasp=(0.0, 0.1, 0.01), target=(0.0, 0.05, 0.02), epoch=old), timeout=120)
        assert ok.epoch == old and "restarted" not in ok.reason
        f_old = bus.call("sensing", s.FrameRequest(id="", min_state_seq=ok.state_seq, epoch=old), timeout=60)

        procs[1].send_signal(signal.SIGKILL)
        procs[1].wait(10)
        procs[1] = motion(endpoint)  # as a supervisor restarts it: its default world, its counter at 1
        wait_services(bus, ["motion"], procs)
        new = wait_until(lambda: states[-1].epoch if states[-1].epoch != old else None, 30, what="the new epoch's state")

        refused = bus.call("motion", s.Exposure(id="", grasp=(0.0, 0.1, 0.01), target=(0.0, 0.05, 0.02), epoch=old), timeout=60)
        assert refused.status == "error" and refused.reason.startswith("restarted") and refused.epoch == new
        assert refused.robot_time_s == 0.0
        with pytest.raises(RemoteError, match="motion restarted"):
            bus.call("sensing", s.FrameRequest(id="", min_state_seq=ok.state_seq, epoch=old), timeout=60)
        # the new world is rendered, though its state numbers are lower than the old one's
        f_new = bus.call("sensing", s.FrameRequest(id="", min_state_seq=1, epoch=new), timeout=60)
        assert f_new.rgb.data != f_old.rgb.data
        r2 = bus.call("motion", s.ResetWorld(id="", tier=2, seed=1_000_001), timeout=180)
        assert r2.status == "ok" and r2.epoch == new
    finally:
        bus.close()
        for p in reversed(procs):
            stop(p)
