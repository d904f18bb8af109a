"""The bus helper between real processes through a real router on loopback."""

from __future__ import annotations

import subprocess
import threading

import msgpack
import pytest

import schemas as s
from services.bus import Bus, BusError, BusTimeout, MissingServices, RemoteError
from tests.conftest import PY, REPO, spawn, stop


@pytest.fixture
def echo(router):
    p = spawn([PY, "-m", "tests.echo_service", "--cell", "t"], endpoint=router)
    bus = Bus(router, cell="t", name="caller")
    try:
        bus.wait_for(["echo"], timeout=20)
        yield bus
    finally:
        bus.close()
        out = stop(p)
        assert p.returncode == 0, out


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
    echo.put(echo.key("echo", "req"), b"\xc1\xc1 not msgpack")
    assert got.wait(5)
    err1, err2 = replies[:2]
    assert isinstance(err1, s.ErrorReply) and err1.kind == "malformed" and err1.id == "bad:1"
    assert "ResetWorld" in err1.reason and "tier" in err1.reason
    assert isinstance(err2, s.ErrorReply) and err2.kind == "malformed" and err2.id == ""
    assert echo.call("echo", s.ResetWorld(id="", tier=1, seed=4), timeout=5).robot_time_s == 4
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
