"""`sgtm run` as a client of a cell: the services it starts for itself are stopped only after
its own rollout, never under another client's. The cell's services here are fakes
(tests/fake_service.py) beside the real router, recorder and orchestrator, so the test is quick."""

from __future__ import annotations

import subprocess
import threading
import time

from schemas import codec
from schemas import messages as m
from services.bus import Bus
from tests.conftest import PY, REPO, free_port, processes_on, spawn, stop, wait_router

FAKES = ("sensing", "detection", "tracing", "cagepinch")


def compose_file(path, reset_delay_s: float, gate: str | None = None) -> str:
    def entry(name, command, depends=("bus",)):
        return (f"  {name}:\n    command: {command}\n    environment: {{PYTHONPATH: '{REPO}'}}\n"
                f"    depends_on: [{', '.join(depends)}]\n    restart: on-failure\n")

    text = "services:\n  bus:\n    command: [sgtm, bus]\n    labels: {sgtm.role: router}\n"
    text += entry("recorder", '[sgtm, record, --out, "${SGTM_RECORD}", --keys, "sgtm/${SGTM_CELL}/**"]')
    text += entry("motion", f"[python, -m, tests.fake_service, motion, --delay, '{reset_delay_s}']")
    for name in FAKES:
        text += entry(name, f"[python, -m, tests.fake_service, {name}]")
    text += entry("orchestrator", "[python, -m, orchestrator, --retries, '0']", ("motion", *FAKES))
    if gate:  # up only when the test makes the file: the run's own request waits for it
        text += entry("gate", f"[python, -m, tests.gate_service, gate, '{gate}']", ("orchestrator",))
    path.write_text(text)
    return str(path)


def test_a_run_that_started_the_services_waits_out_another_clients_rollout(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gate = tmp_path / "other_client_admitted"
    compose = compose_file(tmp_path / "compose.yaml", reset_delay_s=6.0, gate=str(gate))
    a = spawn([PY, "-m", "sgtm", "run", "--tier", "1", "--seed", "1000000", "--bus", endpoint,
               "--compose", compose, "--record", str(tmp_path / "a.mcap"), "--wait", "120"],
              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_router(endpoint, timeout=120)
        with Bus(endpoint, cell="default", name="other") as b:
            # the other client's request, sent again and again (a retry: the same bytes) from before
            # the orchestrator is up; the run sends its own only after the gate opens, once this one
            # has been admitted
            req = m.RunRollout(id=b.next_id(), stamp_ns=codec.now_ns(), tier=2, seed=1_000_022)
            mine = threading.Event()
            reports: list = []
            b.subscribe_typed("orchestrator", "status", lambda st: st.id == req.id and mine.set())
            b.subscribe_typed("orchestrator", "rep", lambda r: r.id == req.id and reports.append((time.monotonic(), r)))
            deadline = time.monotonic() + 120
            while not mine.is_set():
                assert time.monotonic() < deadline and a.poll() is None, "the other client's rollout never started"
                b.put(b.key("orchestrator", "req"), codec.encode(req))
                time.sleep(0.05)
            gate.touch()
            out, err = a.communicate(timeout=180)
            a_exit = time.monotonic()
            assert reports, "the other client's rollout got no report"
        err = err.decode()
        assert a.returncode == 1, err[-3000:]
        assert "busy" in err and req.id in err and "tier 2, seed 1000022" in err, err[-3000:]
        assert "waiting for that rollout to end" in err
        t_report, report = reports[0]
        assert a_exit >= t_report
        assert isinstance(report, m.RolloutReport) and (report.tier, report.seed) == (2, 1_000_022)
        # its services lived to its end: it ended on what the fakes do not serve (they publish no ground
        # truth and render no frames), not on a lost service
        assert not report.ground_truth and "not served by this fake" in report.detail, report.detail
        assert "liveliness" not in report.detail, report.detail
    finally:
        stop(a)
    t0 = time.monotonic()
    while processes_on(endpoint) and time.monotonic() - t0 < 30:
        time.sleep(0.2)
    assert not processes_on(endpoint), "services left running after the run ended"
