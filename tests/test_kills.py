"""Every process of a cell SIGKILLed mid-rollout under `sgtm up` (the real compose.yaml, real
services), each with its stated outcome and its seconds (printed; `pytest -m slow -s
tests/test_kills.py` shows them):
- detection, tracing, cage-pinch: restarted by `sgtm up`, the call retried, the rollout goes on;
- the recorder: restarted, into a new file beside the first, the rollout goes on;
- motion: holds the world, not restored; the restarted one (a new epoch) refuses the rollout's
  next command and the rollout ends as D; the next rollout is served on a fresh reset;
- sensing: renders motion's latest state, which a restarted sensing has not got: D;
- the orchestrator: its client is told D (the orchestrator's liveliness is lost);
- the router: restarted; every service reconnects by itself, and the rollout in flight goes on
  (its client finds the orchestrator again, still running it, and waits for its report).
Each outcome within 60 s of the kill."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from schemas import codec
from schemas import messages as m
from services.bus import Bus, BusError
from tests.conftest import free_port, wait_until
from tests.up import Up

pytestmark = pytest.mark.slow

CELL, TIER, SEED = "kills", 1, 1_000_003  # the first step of this seed calls every service
NEEDED = ["motion", "sensing", "detection", "tracing", "cagepinch", "orchestrator"]
OUTCOME_S = 60.0


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kills")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    u = Up(endpoint, str(tmp / "kills.mcap"), cell=CELL, env={"SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"})
    u.endpoint, u.tmp = endpoint, tmp
    try:
        u.wait_ready(timeout=240)
        yield u
    finally:
        if u.p.poll() is None:
            u.stop()


@pytest.fixture
def bus(up):
    with Bus(up.endpoint, cell=CELL, name="test") as b:
        b.wait_for(NEEDED, timeout=120)  # the last test's kill restarted
        yield b


class Rollout:
    """One RunRollout in a thread: its report, or the bus error that ended the call."""

    def __init__(self, bus: Bus, steps: int):
        self.result: m.RolloutReport | BusError | None = None
        self.ended_at = 0.0
        req = m.RunRollout(id="", tier=TIER, seed=SEED, max_steps=steps)
        threading.Thread(target=self._run, args=(bus, req), daemon=True).start()

    def _run(self, bus, req) -> None:
        from sgtm.run import rollout  # as `sgtm run` asks: a lost router is ridden out

        try:
            self.result = rollout(bus, req, wall_limit_s=900)
        except BusError as e:
            self.result = e
        self.ended_at = time.monotonic()

    def wait(self, timeout: float):
        wait_until(lambda: self.result is not None, timeout, every=0.2, what="the rollout's end")
        return self.result


def work(msg) -> bool:
    """A request that makes its service work (not the Pings a rollout's provenance sends first)."""
    return not isinstance(msg, m.Ping)


def kill_on_request(up: Up, bus: Bus, service: str, want=work, process: str | None = None) -> float:
    """SIGKILL `process` (default the service) on the first request to `service` that `want`
    picks: the call is in flight. Returns the kill's monotonic time."""
    seen = threading.Event()

    def on_req(sample) -> None:
        try:
            msg = codec.decode(sample.payload.to_bytes(), m.AnyMessage)
        except Exception:
            return
        if want(msg) and not seen.is_set():
            seen.set()
            os.kill(up.pids()[process or service], signal.SIGKILL)

    sub = bus.subscribe_samples(bus.key(service, "req"), on_req)
    try:
        assert seen.wait(300), f"no request to {service}"
    finally:
        sub.undeclare()
    return time.monotonic()


def restarted(up: Up, name: str, old_pid: int) -> float:
    """Wait for `sgtm up` to start `name` again; the monotonic time it was seen restarted."""
    wait_until(lambda: up.pids()[name] != old_pid, 30, every=0.1, what=f"{name} restarted")
    return time.monotonic()


@pytest.mark.parametrize("service", ["detection", "tracing", "cagepinch"])
def test_a_killed_perception_service_is_restarted_and_the_rollout_goes_on(up, bus, service):
    pid = up.pids()[service]
    replies: list[float] = []
    bus.subscribe_samples(bus.key(service, "rep"), lambda s: replies.append(time.monotonic()))
    run = Rollout(bus, steps=2)
    killed = kill_on_request(up, bus, service)
    again = restarted(up, service, pid)
    report = run.wait(600)
    assert isinstance(report, m.RolloutReport), report
    assert report.state == "cut" and report.failure_mode is None, report.detail
    stall = min(t for t in replies if t > again) - killed  # the restarted process's first answer
    print(f"\n{service} killed mid-call: answered again after {stall:.1f} s; the rollout went on ({report.state})")
    assert stall < OUTCOME_S


def test_a_killed_recorder_is_restarted_into_a_file_beside_and_the_rollout_goes_on(up, bus):
    from replay.reader import Recording

    pid = up.pids()["recorder"]
    run = Rollout(bus, steps=2)
    kill_on_request(up, bus, "detection", process="recorder")
    report = run.wait(600)
    restarted(up, "recorder", pid)
    assert isinstance(report, m.RolloutReport) and report.state == "cut", report
    first = up.tmp / "kills.mcap"
    beside = sorted(up.tmp.glob("kills-*.mcap"))
    assert beside, "the restarted recorder wrote no file beside the first"
    cut = sum(1 for _ in Recording(str(first)))  # the killed recorder's file reads back, cut
    assert cut > 0
    time.sleep(2.0)  # the restarted recorder's flush
    after = [r.key for r in Recording(str(beside[-1]))]
    assert any(k.endswith("/orchestrator/rep") for k in after), "the rollout's report is not in the new file"
    print(f"\nrecorder killed: restarted into {beside[-1].name}; the first file reads back {cut} messages")


def ends_as_D(up: Up, bus: Bus, service: str, want, says: str, when: str) -> m.RolloutReport:
    """Kill `service` on the first request `want` picks; the rollout must end as D, its detail
    saying `says`, within OUTCOME_S of the kill, and `sgtm up` restart the service."""
    pid = up.pids()[service]
    run = Rollout(bus, steps=3)
    killed = kill_on_request(up, bus, service, want=want)
    report = run.wait(OUTCOME_S + 30)
    restarted(up, service, pid)
    assert isinstance(report, m.RolloutReport), report
    assert report.state == "error" and report.failure_mode == "D" and says in report.detail, report.detail
    took = run.ended_at - killed
    print(f"\n{service} killed {when}: D after {took:.1f} s ({report.detail})")
    assert took < OUTCOME_S
    return report


def test_a_killed_motion_service_ends_the_rollout_as_D_and_its_restart_serves_the_next(up, bus):
    report = ends_as_D(up, bus, "motion", lambda msg: isinstance(msg, m.MotionCommand) and not isinstance(msg, m.ResetWorld),
                       "restarted", "mid-command")
    # the next rollout runs on the restarted service, from its own reset, with frames of its world
    again = Rollout(bus, steps=1).wait(600)
    assert isinstance(again, m.RolloutReport) and again.state == "cut", again
    assert again.knots_initial == report.knots_initial


def test_a_killed_sensing_service_ends_the_rollout_as_D(up, bus):
    ends_as_D(up, bus, "sensing", lambda msg: isinstance(msg, m.FrameRequest), "sensing", "mid-render")


def test_a_killed_orchestrator_is_reported_to_its_client_as_D(up, bus):
    import subprocess

    from tests.conftest import PY, REPO

    pid = up.pids()["orchestrator"]
    run = subprocess.Popen([PY, "-m", "sgtm", "run", "--tier", str(TIER), "--seed", str(SEED), "--max-steps", "3",
                            "--bus", up.endpoint, "--cell", CELL, "--record", str(up.tmp / "client.mcap")],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        killed = kill_on_request(up, bus, "detection", process="orchestrator")
        _, err = run.communicate(timeout=OUTCOME_S + 30)
    finally:
        if run.poll() is None:
            run.kill()
    took = time.monotonic() - killed
    restarted(up, "orchestrator", pid)
    assert run.returncode == 1, err[-2000:]
    assert "system failure (D)" in err and "orchestrator" in err, err[-2000:]
    print(f"\norchestrator killed: `sgtm run` said D and exited after {took:.1f} s")
    assert took < OUTCOME_S


def test_a_killed_router_is_restarted_and_every_service_reconnects(up, bus):
    pid = up.pids()["bus"]
    run = Rollout(bus, steps=2)
    killed = kill_on_request(up, bus, "detection", process="bus")
    restarted(up, "bus", pid)
    wait_until(lambda: set(NEEDED) <= bus.alive(timeout=1.0), OUTCOME_S, every=0.5, what="every service back")
    back = time.monotonic() - killed
    result = run.wait(600)
    print(f"\nrouter killed: restarted, every service reconnected after {back:.1f} s; the rollout in flight: "
          f"{result.state + ' ' + (result.failure_mode or '') if isinstance(result, m.RolloutReport) else result}")
    assert isinstance(result, m.RolloutReport), result
    assert result.state == "cut", result.detail
    again = Rollout(bus, steps=1).wait(600)
    assert isinstance(again, m.RolloutReport) and again.state == "cut", again


def children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of a process's children."""
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        for c in open(f"/proc/{pid}/task/{task}/children").read().split():
            out.append((int(c), open(f"/proc/{c}/cmdline", "rb").read().replace(b"\0", b" ").decode()))
    return out


def test_a_run_whose_own_recorder_dies_says_so_and_exits_non_zero(up, bus):
    import subprocess

    from tests.conftest import PY, REPO

    record = up.tmp / "own.mcap"
    run = subprocess.Popen([PY, "-m", "sgtm", "run", "--tier", str(TIER), "--seed", str(SEED), "--max-steps", "2",
                            "--bus", up.endpoint, "--cell", CELL, "--record", str(record)],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = threading.Event()
        sub = bus.subscribe_samples(bus.key("detection", "req"), lambda s: seen.set())
        assert seen.wait(300), "no detection request"
        sub.undeclare()
        rec = [pid for pid, cmd in children(run.pid) if " record " in f" {cmd} "]
        assert rec, children(run.pid)
        os.kill(rec[0], signal.SIGKILL)
        out, err = run.communicate(timeout=600)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 1, err[-2000:]
    assert "the recorder died during the rollout" in err and str(record) in err, err[-2000:]
    assert "rollout tier 1" in out  # the report is printed all the same
    print("\nsgtm run's own recorder killed: the report printed, the cut file named, exit 1")
