"""A cell under faults, its services real processes on a real router on loopback, the motion
service on real MuJoCo physics.

Bad input to every request key, as property tests: hypothesis draws malformed payloads
(tests/malformed.py: never a valid request, so no motion and no rollout ever runs); each one
whose id can be read is answered with an ErrorReply of kind "malformed" carrying that id, any
other gets no reply at all, and every service is alive and answering at the end.

A physics blow-up: the motion service is started with SGTM_TEST_BLOWUP=1, so the first command
it executes (the reset of the one rollout run here) blows up; the rollout ends as a system
failure (D), never untangled, and nothing of the blown-up state is ever published.
"""

from __future__ import annotations

import random
import threading
import time
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import codec
from schemas import messages as m
from services.bus import Bus, RemoteError
from tests import malformed
from tests.conftest import PY, free_port, spawn, stop, wait_router, wait_services

SERVICES = ["sensing", "detection", "tracing", "cagepinch", "motion", "orchestrator"]
EXAMPLES = 200  # per request key in the default run; more with -m slow


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    logs = tmp_path_factory.mktemp("bad_input")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"SGTM_CELL": "fuzz", "SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"}
    files = {name: open(logs / f"{name}.log", "wb") for name in ["router", *SERVICES]}
    procs = {"router": spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint], endpoint, env, stdout=files["router"])}
    wait_router(endpoint)
    for name in SERVICES:
        args = [PY, "-m", "orchestrator"] if name == "orchestrator" else [PY, "-m", f"services.{name}"]
        procs[name] = spawn(args, endpoint, env | ({"SGTM_TEST_BLOWUP": "1"} if name == "motion" else {}),
                            stdout=files[name])
    bus = Bus(endpoint, cell="fuzz", name="test")
    try:
        wait_services(bus, SERVICES, list(procs.values()))
        yield Sender(bus), procs, (endpoint, env, files)
    finally:
        bus.close()
        for p in reversed(list(procs.values())):
            stop(p)
        for f in files.values():
            f.close()


class Sender:
    """Puts raw payloads on `<service>/req` and collects every reply on `<service>/rep`."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self.replies: dict[str, list[bytes]] = {s: [] for s in SERVICES}
        self.cv = threading.Condition()
        for s in SERVICES:
            bus.subscribe(bus.key(s, "rep"), lambda _k, p, s=s: self._on_reply(s, p))
        self.n = 0

    def _on_reply(self, service: str, payload: bytes) -> None:
        with self.cv:
            self.replies[service].append(payload)
            self.cv.notify_all()

    def exchange(self, service: str, payload: bytes, timeout: float = 30.0) -> list:
        """Send `payload`, then a sentinel the same worker answers after it (a malformed
        request with an id: the orchestrator answers a Ping at once, not in order); the
        replies in between, the sentinel's excluded."""
        self.n += 1
        sentinel = f"sentinel:{self.n}"
        with self.cv:
            start = len(self.replies[service])
        self.bus.put(self.bus.key(service, "req"), payload)
        self.bus.put(self.bus.key(service, "req"), malformed.make(random.Random(self.n), service, sentinel,
                                                                  "unknown-field").data)
        with self.cv:
            ok = self.cv.wait_for(lambda: any(codec.peek(p).id == sentinel for p in self.replies[service][start:]),
                                  timeout)
            got = list(self.replies[service][start:])
        assert ok, f"{service} did not answer the sentinel within {timeout} s"
        return [codec.decode(p, m.ErrorReply | m.Pong) for p in got if codec.peek(p).id != sentinel]

    def decoded(self, service: str) -> list:
        with self.cv:
            return [codec.decode(p, m.AnyMessage) for p in self.replies[service]]


def check_service(sender: Sender, procs: dict, service: str, r: random.Random) -> None:
    sender.n += 1
    p = malformed.make(r, service, f"fuzz:{sender.n:09d}")  # one length: the draws never depend on it
    assert codec.peek(p.data).id == p.rid, (p.how, p.data[:80])
    got = sender.exchange(service, p.data)
    if p.rid:
        assert len(got) == 1, (p.how, got)
        err = got[0]
        assert isinstance(err, m.ErrorReply) and err.kind == "malformed" and err.id == p.rid, (p.how, err)
        assert err.service == service
    else:
        assert got == [], (p.how, got)  # no id to answer: dropped
    assert procs[service].poll() is None, f"{service} exited after a {p.how} payload"


def alive_and_answering(sender: Sender, procs: dict, service: str) -> None:
    assert procs[service].poll() is None
    assert isinstance(sender.bus.call(service, m.Ping(id=""), timeout=30), m.Pong)


@pytest.mark.parametrize("service", SERVICES)
def test_every_malformed_request_is_answered_malformed_or_dropped(cell, service):
    sender, procs, _ = cell

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(st.randoms(use_true_random=False, note_method_calls=False))
    def prop(r):
        check_service(sender, procs, service, r)

    prop()
    alive_and_answering(sender, procs, service)


@pytest.mark.slow
@pytest.mark.parametrize("service", SERVICES)
def test_many_more_malformed_requests(cell, service):
    sender, procs, _ = cell

    @settings(max_examples=2000, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.randoms(use_true_random=False, note_method_calls=False))
    def prop(r):
        check_service(sender, procs, service, r)

    prop()
    alive_and_answering(sender, procs, service)


def test_each_defect_on_each_key(cell):
    """Every defect at least once on every key, whatever hypothesis drew."""
    sender, procs, _ = cell
    for service in SERVICES:
        for how in malformed.DEFECTS:
            r = random.Random(zlib.crc32(f"{service}:{how}".encode()))
            sender.n += 1
            p = malformed.make(r, service, f"each:{sender.n}", how)
            got = sender.exchange(service, p.data)
            assert [(type(g).__name__, g.kind, g.id) for g in got] == ([("ErrorReply", "malformed", p.rid)] if p.rid else []), \
                (service, how)
        alive_and_answering(sender, procs, service)


def test_a_frame_request_for_a_state_never_published_is_refused_at_once(cell):
    """min_state_seq 2^63-1 once held sensing's one worker for 10 s: now refused at once."""
    sender, _, _ = cell
    t0 = time.monotonic()
    with pytest.raises(Exception) as e:
        sender.bus.call("sensing", m.FrameRequest(id="", min_state_seq=2**63 - 1), timeout=30)
    assert time.monotonic() - t0 < 2.0
    assert "no world state" in str(e.value) and "is coming" in str(e.value)


# --- a physics blow-up ------------------------------------------------------------------------


def test_a_blow_up_ends_the_rollout_as_a_system_failure_never_untangled(cell):
    sender, procs, _ = cell
    bus = sender.bus
    states, truths = [], []
    bus.subscribe_typed("motion", "state", states.append)
    bus.subscribe_typed("motion", "truth", truths.append)
    report = bus.call("orchestrator", m.RunRollout(id="", tier=1, seed=1_000_003, max_steps=2), timeout=300)
    assert report.state == "error" and report.failure_mode == "D", report.detail
    assert report.untangled is None and report.knots_over_time == [] and report.actions == 0
    assert "went unstable" in report.detail and "mjWARN_BADQVEL" in report.detail
    # motion answered the reset with an ErrorReply (failed), not a result
    (reply,) = [r for r in sender.decoded("motion") if not isinstance(r, m.Pong) and r.kind != "malformed"]
    assert isinstance(reply, m.ErrorReply) and reply.kind == "failed" and "Unstable" in reply.reason
    # the state is invalid: every command but a reset is refused, and nothing of it goes out
    with pytest.raises(RemoteError) as e:
        bus.call("motion", m.Exposure(id="", grasp=(0.3, 0.0, 0.01), target=(0.1, 0.0, 0.02)), timeout=60)
    assert e.value.kind == "failed" and "invalid since a blow-up" in e.value.reason
    alive_and_answering(sender, procs, "motion")
    assert states == [] and truths == []


@pytest.mark.slow
def test_a_blow_up_mid_rollout_is_a_system_failure_and_a_reset_makes_the_world_valid_again(cell):
    """The rollout's reset goes well; its first motion blows up (SGTM_TEST_BLOWUP=2 on a
    restarted motion service). The report says D and not untangled, its knots over time only
    the reset's; the one ground truth published is the reset's; a ResetWorld afterwards makes
    the world valid again."""
    sender, procs, (endpoint, env, files) = cell
    bus = sender.bus
    stop(procs["motion"])
    procs["motion"] = spawn([PY, "-m", "services.motion"], endpoint, env | {"SGTM_TEST_BLOWUP": "2"},
                            stdout=files["motion"])
    wait_services(bus, ["motion"], [procs["motion"]])
    states, truths = [], []
    bus.subscribe_typed("motion", "state", states.append)
    bus.subscribe_typed("motion", "truth", truths.append)
    report = bus.call("orchestrator", m.RunRollout(id="", tier=1, seed=1_000_003, max_steps=3), timeout=900)
    assert report.state == "error" and report.failure_mode == "D", report.detail
    assert report.untangled is False and "went unstable" in report.detail
    assert [k for _, k in report.knots_over_time] == [1]  # the reset's only
    assert [t.knots for t in truths] == [1] and len(states) == 1
    r = bus.call("motion", m.ResetWorld(id="", tier=1, seed=1_000_003), timeout=600)
    assert r.status == "ok" and truths[-1].seq == r.state_seq and truths[-1].knots == 1
