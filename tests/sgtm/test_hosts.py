"""Cells on many hosts, on loopback: one router (`sgtm bus`) and cells that join it with
`sgtm up --join`, each process standing in for a host; `sgtm bench --cells` sends each rollout to
an idle cell. The fast tests use cells of fakes (tests/fake_service.py, as tests/sgtm/test_run.py);
the slow one compares real rollouts on joined cells with `sgtm bench --jobs 2`'s."""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest

from schemas import codec
from schemas import messages as m
from services.bus import Bus
from tests.conftest import PY, REPO, free_port, spawn, stop, wait_router, wait_until
from tests.sgtm.test_run import FAKES, compose_file

CELL = {"recorder", "motion", *FAKES, "orchestrator"}  # what `sgtm up` of compose_file's file runs


def processes_of(endpoint: str, cell: str) -> list[int]:
    """PIDs of the processes of one cell on the bus `endpoint` (SGTM_BUS and SGTM_CELL in their environment)."""
    want = {f"SGTM_BUS={endpoint}".encode(), f"SGTM_CELL={cell}".encode()}
    pids = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and want <= set((d / "environ").read_bytes().split(b"\0")):
                pids.append(int(d.name))
        except OSError:
            continue
    return pids


def join(endpoint: str, cell: str, compose: str, record: Path) -> subprocess.Popen:
    return spawn([PY, "-m", "sgtm", "up", "--join", endpoint, "--cell", cell, "--compose", compose,
                  "--record", str(record)])


def bench(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "sgtm", "bench", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def requests_and_busy(path: Path) -> tuple[int, int]:
    """(RunRollouts the cell's orchestrator was sent, busy answers it gave), from its recording."""
    from replay.reader import Recording

    runs = busy = 0
    for rec in Recording(str(path)):
        if rec.key.endswith("/orchestrator/req") and isinstance(codec.decode(rec.data, m.AnyMessage), m.RunRollout):
            runs += 1
        if rec.key.endswith("/orchestrator/rep"):
            msg = codec.decode(rec.data, m.AnyMessage)
            busy += isinstance(msg, m.ErrorReply) and msg.kind == "busy"
    return runs, busy


@pytest.fixture
def bus_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    p = spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint])
    try:
        wait_router(endpoint)
        yield endpoint, p
    finally:
        stop(p)


def test_bench_on_joined_cells_sends_each_rollout_to_an_idle_cell(bus_router, tmp_path):
    endpoint, router = bus_router
    # b's rollouts are slower, so that the other client's rollout there outlasts the bench's start
    compose = {c: compose_file(tmp_path / f"{c}.yaml", reset_delay_s=d) for c, d in (("a", 1.0), ("b", 6.0))}
    cells = {c: join(endpoint, c, compose[c], tmp_path / f"{c}.mcap") for c in ("a", "b")}
    try:
        with Bus(endpoint, cell="b", name="other") as other:
            wait_until(lambda: all(CELL <= other.alive_cells().get(c, set()) for c in cells), timeout=180,
                       what="both joined cells' services")
            # a name taken on the bus, and a router that is not there: one line each, nothing started
            taken = subprocess.run([PY, "-m", "sgtm", "up", "--join", endpoint, "--cell", "a", "--compose", compose["a"]],
                                   cwd=REPO, capture_output=True, text=True, timeout=60)
            assert taken.returncode == 1 and "cell 'a' already runs on the bus" in taken.stderr, taken.stderr
            assert len(taken.stderr.strip().splitlines()) == 1, taken.stderr
            # bad --cells: no such cell, a cell without every service, --cells with --jobs
            half = spawn([PY, "-m", "tests.fake_service", "motion", "--bus", endpoint, "--cell", "half"])
            wait_until(lambda: "half" in other.alive_cells(), timeout=60, what="the half cell")
            for argv, said in ((["--cells", "a,nosuch"], "no cell 'nosuch' on the bus"),
                               (["--cells", "half"], "cell 'half' runs no cagepinch, detection, orchestrator"),
                               (["--cells", "a", "--jobs", "2"], "not allowed with argument")):
                r = bench(*argv, "--bus", endpoint, "--out", str(tmp_path / "bad"), timeout=60)
                assert r.returncode == 2 and said in r.stderr, r.stderr
            stop(half)
            # another client's rollout holds cell b as the bench starts: b gets none of the bench's until it ends
            req = m.RunRollout(id=other.next_id(), tier=2, seed=1_000_022)
            started = threading.Event()
            other.subscribe_typed("orchestrator", "status", lambda st: st.id == req.id and started.set())
            theirs: list = []
            t = threading.Thread(target=lambda: theirs.append(other.call("orchestrator", req, timeout=120)), daemon=True)
            t.start()
            assert started.wait(30), "the other client's rollout did not start"
            r = bench("--cells", "all", "--bus", endpoint, "--tiers", "1", "--rollouts", "2", "--policies", "sgtm2,sgtm2-u",
                      "--time-limit", "15", "--out", str(tmp_path / "out"))
            t.join(60)
        assert r.returncode == 0, r.stderr[-3000:]
        assert theirs and theirs[0].cell == "b"
        results = json.loads((tmp_path / "out" / "results.json").read_text())
        assert sorted((x["seed"], x["policy"]) for x in results) == [(s, p) for s in (1_000_000, 1_000_001) for p in ("sgtm2", "sgtm2-u")]
        assert {x["cell"] for x in results} == {"a", "b"}, "every rollout went to one cell"
        assert all("not served by this fake" in x["detail"] for x in results), [x["detail"] for x in results]
        assert (tmp_path / "out" / "table.md").is_file() and (tmp_path / "out" / "knots_over_time.png").is_file()

        # SIGTERM to cell a's `sgtm up` stops a's services only: b's and the router go on
        out_a = stop(cells["a"])
        assert cells["a"].returncode == 0, out_a[-3000:]
        assert f"{len(CELL)} services alive" in out_a and "(joined: no router of its own)" in out_a, out_a[-3000:]
        wait_until(lambda: not processes_of(endpoint, "a"), timeout=30, what="cell a's processes to end")
        assert processes_of(endpoint, "b") and router.poll() is None
        with Bus(endpoint, name="probe") as probe:
            found = probe.alive_cells()
        assert "a" not in found and CELL <= found["b"], found
    finally:
        for p in cells.values():
            stop(p)
    # each cell recorded its own rollouts; the bench sent each cell one RunRollout per rollout, none to a busy cell
    for c, extra in (("a", 0), ("b", 1)):
        runs, busy = requests_and_busy(tmp_path / f"{c}.mcap")
        assert (runs, busy) == (sum(x["cell"] == c for x in results) + extra, 0), c


def test_join_with_no_router_there_is_one_line(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    r = subprocess.run([PY, "-m", "sgtm", "up", "--join", endpoint, "--cell", "a", "--compose",
                        compose_file(tmp_path / "compose.yaml", reset_delay_s=0)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and r.stderr.strip() == (f"sgtm up --join: no Zenoh router answers at {endpoint} "
                                                      "(start one on that host: `sgtm bus --bus tcp/0.0.0.0:7447`)")
    assert time.monotonic() - t0 < 30
    r = bench("--cells", "all", "--bus", endpoint, "--out", str(tmp_path / "out"), timeout=60)
    assert r.returncode == 2 and f"no Zenoh router answers at {endpoint}" in r.stderr, r.stderr


def comparable(r: dict) -> dict:
    """A rollout's result less what differs between two runs of it: wall times, ids and the cell's name."""
    r = {k: v for k, v in r.items() if k not in ("wall_time_s", "id", "cell")}
    r["steps"] = [{k: v for k, v in s.items() if k != "wall_time_s"} for s in r["steps"]]
    return r


@pytest.mark.slow
def test_bench_on_two_joined_cells_equals_bench_jobs_2(bus_router, tmp_path):
    """The real services: one router, two `sgtm up --join` cells, `sgtm bench --cells a,b`; every
    field of each rollout's result but wall times and ids equals that of `sgtm bench --jobs 2`."""
    endpoint, _ = bus_router
    common = ["--tiers", "1", "--rollouts", "1", "--time-limit", "15"]
    cells = {c: join(endpoint, c, str(REPO / "compose.yaml"), tmp_path / f"{c}.mcap") for c in ("a", "b")}
    try:
        with Bus(endpoint, name="probe") as probe:
            wait_until(lambda: all({"recorder", "orchestrator"} <= probe.alive_cells().get(c, set()) for c in cells),
                       timeout=600, every=1.0, what="both joined cells' services")
        joined = bench("--cells", "a,b", "--bus", endpoint, *common, "--out", str(tmp_path / "cells"), timeout=900)
        assert joined.returncode == 0, joined.stderr[-3000:]
    finally:
        for p in cells.values():
            stop(p, timeout=60)
    own = bench("--jobs", "2", *common, "--out", str(tmp_path / "jobs"), timeout=900)
    assert own.returncode == 0, own.stderr[-3000:]
    a = json.loads((tmp_path / "cells" / "results.json").read_text())
    b = json.loads((tmp_path / "jobs" / "results.json").read_text())
    assert {r["cell"] for r in a} == {"a", "b"} and {r["cell"] for r in b} == {"bench-0", "bench-1"}
    assert [comparable(r) for r in a] == [comparable(r) for r in b]
    assert all(r["state"] != "error" for r in a), [r["detail"] for r in a]
    for c in cells:  # each cell recorded the rollout it ran
        assert requests_and_busy(tmp_path / f"{c}.mcap") == (1, 0), c


def test_a_cell_joins_a_tls_router_with_its_certificates(tmp_path):
    """A router on mutual TLS (another host's) and a cell of fakes that joins it with `--tls`:
    every service of the cell holds its token there, and the orchestrator answers a client."""
    from services.bus.acl import IDENTITIES
    from services.bus.certs import make_dir

    certs = tmp_path / "certs"
    make_dir(certs, list(IDENTITIES))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn([PY, "-m", "sgtm", "bus", "--bus", endpoint, "--tls", str(certs)])
    cell = None
    try:
        with Bus(endpoint, cell="a", name="client", tls=str(certs), connect_timeout=15) as client:
            cell = spawn([PY, "-m", "sgtm", "up", "--join", endpoint, "--cell", "a", "--tls", str(certs),
                          "--compose", compose_file(tmp_path / "a.yaml", reset_delay_s=0.0),
                          "--record", str(tmp_path / "a.mcap")])
            wait_until(lambda: CELL <= client.alive_cells().get("a", set()), timeout=180, what="the joined cell on TLS")
            assert client.call("orchestrator", m.Ping(id=""), timeout=20).text == "idle"
        # without certificates the same join gets no session
        out = subprocess.run([PY, "-m", "sgtm", "up", "--join", endpoint, "--cell", "c", "--compose",
                              compose_file(tmp_path / "c.yaml", reset_delay_s=0.0)], cwd=REPO, capture_output=True,
                             text=True, timeout=60, env={k: v for k, v in os.environ.items() if k != "SGTM_TLS"})
        assert out.returncode == 1 and "no Zenoh router answers" in out.stderr, out.stderr[-1000:]
    finally:
        if cell is not None:
            stop(cell)
        stop(router)
