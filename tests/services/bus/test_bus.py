"""The bus helper between real processes through a real router on loopback."""

from __future__ import annotations

import subprocess
import time
import threading

import msgpack
import msgspec
import pytest

import schemas as s
from services.bus import Bus, BusError, BusTimeout, MissingServices, RemoteError
from tests.conftest import PY, REPO, spawn, stop, wait_until


def test_request_reply_round_trip(echo):
    for seed in range(5):
        r = echo.call("echo", s.ResetWorld(id="", tier=1, seed=seed), timeout=5)
        assert isinstance(r, s.PrimitiveResult) and r.robot_time_s == seed
        assert r.id.startswith("caller:")


def test_concurrent_calls_are_matched_by_id(echo):
    results = {}

    def worker(seed):
        results[seed] = echo.call("echo", s.ResetWorld(id="", tier=1, seed=seed), timeout=10).robot_time_s

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results == {i: float(i) for i in range(8)}


def test_failing_handler_gives_error_reply_and_service_keeps_serving(echo):
    with pytest.raises(RemoteError) as e:
        echo.call("echo", s.ResetWorld(id="", tier=1, seed=-1), timeout=5)
    assert e.value.kind == "failed" and "negative seed -1" in e.value.reason
    assert echo.call("echo", s.ResetWorld(id="", tier=1, seed=3), timeout=5).robot_time_s == 3


def test_malformed_payload_gets_error_reply_and_service_keeps_serving(echo):
    replies = []
    got = threading.Event()

    def on_rep(_k, payload):
        replies.append(s.decode(payload, s.ErrorReply | s.PrimitiveResult | s.Pong))
        got.set()

    echo.subscribe(echo.key("echo", "rep"), on_rep)
    # a wrong field type with a readable id, then bytes that are no MessagePack at all
    echo.put(echo.key("echo", "req"), msgpack.packb({"type": "ResetWorld/1", "id": "bad:1", "tier": "one", "seed": 1}))
    assert got.wait(5)
    got.clear()
    echo.put(echo.key("echo", "req"), b"\xc1\xc1 not msgpack")  # no id to answer: dropped
    assert echo.call("echo", s.ResetWorld(id="", tier=1, seed=4), timeout=5).robot_time_s == 4
    # the call's own subscription had its reply; this test's subscription gets it on another thread
    wait_until(lambda: len(replies) >= 2, 5, what="the valid request's reply on the test's subscription")
    err1, answered = replies[:2]
    assert isinstance(err1, s.ErrorReply) and err1.kind == "malformed" and err1.id == "bad:1"
    assert "ResetWorld" in err1.reason and "tier" in err1.reason
    assert isinstance(answered, s.PrimitiveResult) and answered.robot_time_s == 4  # nothing came for the garbage
    assert isinstance(echo.call("echo", s.Ping(id="", text="hi"), timeout=5), s.Pong)


def test_timeout_is_a_clear_error(echo):
    with pytest.raises(BusTimeout) as e:
        echo.call("echo", s.ResetWorld(id="", tier=99, seed=1), timeout=0.5)
    assert "echo" in str(e.value) and "0.5 s" in str(e.value)


def test_call_to_absent_service_times_out(router):
    with Bus(router, cell="t2", name="c") as bus, pytest.raises(BusTimeout) as e:
        bus.call("detection", s.Ping(id=""), timeout=0.3)
    assert "detection" in str(e.value) and "t2" in str(e.value)


def test_wait_for_names_the_missing_service(echo):
    echo.wait_for(["echo"], timeout=2)
    with pytest.raises(MissingServices) as e:
        echo.wait_for(["echo", "tracing", "cagepinch"], timeout=0.5)
    assert e.value.missing == ["cagepinch", "tracing"]
    assert "cagepinch, tracing" in str(e.value)


def test_liveliness_goes_when_service_stops(router):
    p = spawn([PY, "-m", "tests.echo_service", "--cell", "t3"], endpoint=router)
    with Bus(router, cell="t3", name="w") as bus:
        bus.wait_for(["echo"], timeout=20)
        stop(p)
        with pytest.raises(MissingServices):
            bus.wait_for(["echo"], timeout=2)


def test_publish_subscribe_across_processes_with_cells_apart(router):
    code = (
        "import schemas as s, time\n"
        "from services.bus import Bus\n"
        "b = Bus(None, cell='A', name='pub'); c = Bus(None, cell='B', name='pub2')\n"
        "time.sleep(0.3)\n"
        "for i in range(20):\n"
        "    b.publish('orchestrator', 'decision', s.PolicyDecision(step=i, branch='a', primitive=''))\n"
        "    c.publish('orchestrator', 'decision', s.PolicyDecision(step=100 + i, branch='b', primitive=''))\n"
        "time.sleep(0.3); b.close(); c.close()\n"
    )
    got = []
    with Bus(router, cell="A", name="sub") as bus:
        bus.subscribe_typed("orchestrator", "decision", got.append)
        p = spawn([PY, "-c", code], endpoint=router)
        out = p.communicate(timeout=30)[0].decode()
        assert p.returncode == 0, out
    assert [d.step for d in got] == list(range(20))  # in order, none from cell B


def test_no_router_is_a_clear_error(endpoint):
    with pytest.raises(BusError) as e:
        Bus(endpoint, name="x", connect_timeout=0.3)
    assert "sgtm bus" in str(e.value) and endpoint in str(e.value)


def test_service_without_router_exits_with_clear_error(endpoint):
    p = subprocess.run([PY, "-m", "tests.echo_service"], env={"SGTM_BUS": endpoint, "SGTM_CONNECT_TIMEOUT": "1"},
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 2
    assert "could not reach a Zenoh router" in p.stderr


def test_ids_carry_a_nonce_per_session(router):
    """Two processes' sessions of one name (two `sgtm run`s) never make the same id."""
    with Bus(router, cell="t", name="run") as a, Bus(router, cell="t", name="run") as b:
        ids_a, ids_b = [a.next_id() for _ in range(3)], [b.next_id() for _ in range(3)]
    assert not set(ids_a) & set(ids_b)
    assert all(i.startswith("run:") for i in ids_a + ids_b)
    assert [i.rsplit(":", 1)[1] for i in ids_a] == ["1", "2", "3"]


def test_two_clients_of_one_name_each_get_their_own_reply(echo, router):
    """Before the nonce both clients sent `run:1` and both took the first reply."""
    with Bus(router, cell="t", name="caller") as other:
        got = {}
        ts = [threading.Thread(target=lambda c=c, seed=seed: got.__setitem__(seed, c.call(
            "echo", s.ResetWorld(id="", tier=99, seed=seed), timeout=20).robot_time_s)) for c, seed in ((echo, 1), (other, 2))]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
    assert got == {1: 1.0, 2: 2.0}


def test_a_retry_is_answered_from_the_cache_only_for_its_own_client(echo, router):
    req = s.ResetWorld(id=echo.next_id(), stamp_ns=s.now_ns(), tier=1, seed=7)
    first = echo.call("echo", req, timeout=5)
    again = echo.call("echo", req, timeout=5)  # the same bytes: a retry, not run again
    assert again.state_seq == first.state_seq and again.id == first.id == req.id
    with Bus(router, cell="t", name="caller") as other:
        # the same request from another client (its own id) is handled, not answered from the cache
        own = other.call("echo", msgspec.structs.replace(req, id=other.next_id()), timeout=5)
        assert own.state_seq > first.state_seq
        # nor is another client's request that reuses the first one's id
        forged = other.call("echo", msgspec.structs.replace(req, stamp_ns=s.now_ns()), timeout=5)
        assert forged.state_seq > own.state_seq
    assert echo.call("echo", req, timeout=5).state_seq == first.state_seq  # still cached for its client


def test_a_call_learns_of_its_services_death_though_a_restart_came_at_once(router):
    """The supervisor restarts a dead service within a second: a check of its token by name
    would find the new one and wait the call out; the old token's going ends the call."""
    import os
    import signal

    from schemas import messages as m
    from services.bus import ServiceGone
    from tests.conftest import wait_services

    def fake():
        return spawn([PY, "-m", "tests.fake_service", "motion", "--delay", "30"], endpoint=router)

    procs = [fake()]
    with Bus(router, name="orchestrator") as bus:
        wait_services(bus, ["motion"], procs)
        got: list = []

        def call():
            t0 = time.monotonic()
            try:
                bus.call("motion", m.ResetWorld(id="", tier=1, seed=1), timeout=60, watch_s=5.0)
                got.append(("reply", time.monotonic() - t0))
            except ServiceGone:
                got.append(("gone", time.monotonic() - t0))

        t = threading.Thread(target=call, daemon=True)
        t.start()
        time.sleep(1.0)
        os.kill(procs[0].pid, signal.SIGKILL)
        procs[0].wait(10)
        procs.append(fake())  # restarted at once, as `sgtm up` does
        t.join(30)
        assert got and got[0][0] == "gone" and got[0][1] < 5.0, got
    for p in procs:
        stop(p)
