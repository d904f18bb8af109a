"""Launcher + router + recorder as real processes; the MCAP read back, checked, replayed."""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import time

import pytest

import schemas as s
from replay.reader import Recording
from services.bus import Bus
from tests.conftest import PY, REPO, spawn, stop, wait_until
from tests.malformed import make
from tests.up import Up

RERUN = shutil.which("rerun") or os.path.join(os.path.dirname(PY), "rerun")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not a live process
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"


def read_log(path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f]


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One `sgtm up` session recording a publisher's mix of messages and frames."""
    from tests.conftest import free_port

    tmp = tmp_path_factory.mktemp("rec")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    mcap = str(tmp / "run.mcap")
    up = Up(endpoint, mcap)
    try:
        up.wait_ready()
        log = str(tmp / "sent.jsonl")
        pub = spawn([PY, "-m", "tests.publisher", log, "--frames", "20", "--small", "40"], endpoint=endpoint)
        out = pub.communicate(timeout=60)[0].decode()
        assert pub.returncode == 0, out
        time.sleep(0.5)
        pids = up.pids()
        rc = up.stop()
    finally:
        if up.p.poll() is None:
            up.p.kill()
    return {"mcap": mcap, "sent": read_log(log), "rc": rc, "pids": pids, "output": up.text(), "tmp": tmp}


def test_up_starts_router_and_recorder_and_stops_cleanly(recorded):
    assert recorded["rc"] == 0, recorded["output"]
    assert set(recorded["pids"]) == {"bus", "recorder", "motion", "sensing", "tracing", "detection", "cagepinch", "orchestrator"}
    for name, what in [("bus", "alive"), ("recorder", "alive"), ("recorder", r"stopped \(exit code 0\)")]:
        assert re.search(rf"^{name}\s+\| {what}$", recorded["output"], re.M), (name, what)
    # launcher output is prefixed with each entry's name
    assert re.search(r"^recorder\s+\| INFO recorder: recording sgtm/rec/\*\* to ", recorded["output"], re.M)  # its cell


def test_sigterm_leaves_no_child_behind(recorded):
    for name, pid in recorded["pids"].items():
        assert not alive(pid), f"{name} (pid {pid}) still running"


def test_mcap_holds_every_message_in_order_byte_for_byte(recorded):
    rec = Recording(recorded["mcap"], validate_crcs=True)
    sent = [(m["key"], m["sha"], m["stamp_ns"]) for m in recorded["sent"]]
    published = {k for k, _, _ in sent}  # the sim services publish their own state beside
    got = [(r.key, sha(r.data), r.publish_time_ns) for r in rec if r.key in published]
    assert len(sent) == 60
    assert rec.complete
    assert got == sent  # same keys, same bytes, same order; publish time = sender's stamp


def test_mcap_channels_schemas_and_metadata(recorded):
    from mcap.reader import make_reader

    with open(recorded["mcap"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans["sgtm/rec/sensing/frame"].message_encoding == "msgpack"
        schema = summary.schemas[chans["sgtm/rec/sensing/frame"].schema_id]
        assert schema.encoding == "jsonschema" and schema.name == "sgtm.CameraFrame"
        assert json.loads(schema.data)["$defs"]["CameraFrame"]["properties"]["seq"]["type"] == "integer"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    assert meta["sgtm.run"]["cell"] == "rec"
    assert meta["sgtm.run"]["project_version"]


def test_rerun_mcap_check_passes(recorded):
    p = subprocess.run([RERUN, "mcap", "check", recorded["mcap"]], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr


def test_replay_info_and_cat(recorded):
    p = subprocess.run([PY, "-m", "sgtm", "replay", "info", recorded["mcap"], "--json"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    counts = {k["key"]: k["count"] for k in d["keys"]}
    assert counts["sgtm/rec/sensing/frame"] == 20 and counts["sgtm/rec/orchestrator/decision"] == 40
    assert d["duration_s"] > 0 and d["complete"]
    p = subprocess.run([PY, "-m", "sgtm", "replay", "cat", recorded["mcap"], "--key", "sgtm/*/sensing/**"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    lines = [json.loads(x) for x in p.stdout.splitlines()]
    assert len(lines) == 20
    assert [x["message"]["seq"] for x in lines] == list(range(20))
    assert lines[0]["message"]["rgb"]["shape"] == [480, 640, 3]


def test_replay_play_reaches_a_subscriber_in_order(recorded, router):
    got: list[tuple[str, str, float]] = []
    with Bus(router, cell="rec", name="listener") as bus:
        bus.subscribe("sgtm/rec/**", lambda k, p: got.append((k, sha(p), time.monotonic())))
        time.sleep(0.3)
        t0 = time.monotonic()
        p = subprocess.run([PY, "-m", "sgtm", "replay", "play", recorded["mcap"], "--bus", router,
                            "--key", "sgtm/rec/orchestrator/**", "--key", "sgtm/rec/sensing/**", "--rate", "2"], capture_output=True, text=True, timeout=120, cwd=REPO)
        assert p.returncode == 0, p.stderr
        wait_until(lambda: len(got) >= 60, 10, what="replayed messages")
    sent = [(m["key"], m["sha"]) for m in recorded["sent"]]
    assert [(k, h) for k, h, _ in got] == sent
    # relative timing kept at rate 2: the replay spans about half the recorded span
    span = (recorded["sent"][-1]["stamp_ns"] - recorded["sent"][0]["stamp_ns"]) / 1e9
    assert got[-1][2] - got[0][2] >= 0.4 * span
    assert got[0][2] >= t0


def test_sigkilled_recorder_loses_at_most_the_last_second(router, tmp_path):
    mcap = str(tmp_path / "cut.mcap")
    rec = spawn([PY, "-m", "sgtm", "record", "--out", mcap, "--cell", "cut"], endpoint=router)
    with Bus(router, cell="cut", name="w") as bus:
        bus.wait_for(["recorder"], timeout=20)
    log = str(tmp_path / "sent.jsonl")
    pub = spawn([PY, "-m", "tests.publisher", log, "--seconds", "4", "--fps", "30", "--cell", "cut"], endpoint=router)
    time.sleep(3.0)
    killed_at = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    pub.communicate(timeout=30)
    sent = read_log(log)
    r = Recording(mcap)
    assert not r.complete
    got = [(x.key, sha(x.data)) for x in r]
    # every message sent more than a second (plus the flush timer's tick) before the kill is there
    must = [(m["key"], m["sha"]) for m in sent if m["stamp_ns"] < killed_at - 1.3e9]
    assert len(must) > 30
    assert got[: len(must)] == must
    # the CLI reads the cut file and says it was cut
    p = subprocess.run([PY, "-m", "sgtm", "replay", "info", mcap, "--json"], capture_output=True,
                       text=True, timeout=60, cwd=REPO)
    assert p.returncode == 0 and "not finished" in p.stderr
    assert json.loads(p.stdout)["messages"] == len(got)
    assert stop(rec) is not None


def test_launcher_restarts_a_dead_service_per_policy(endpoint, tmp_path):
    compose = tmp_path / "compose.yaml"
    compose.write_text(
        "services:\n"
        "  bus:\n    command: [sgtm, bus]\n    labels: {sgtm.role: router}\n"
        "  echo:\n    command: [python, -m, tests.echo_service]\n    depends_on: [bus]\n    restart: on-failure\n"
        f"    environment: {{PYTHONPATH: '{REPO}'}}\n"
        "  recorder:\n    command: [sgtm, record, --out, '${SGTM_RECORD}']\n    depends_on: [bus]\n"
    )
    up = Up(endpoint, str(tmp_path / "r.mcap"), cell="default", compose=str(compose))
    try:
        up.wait_ready()
        first = up.pids()["echo"]
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: re.search(r"^echo\s+\| exited with code -9; restarting", up.text(), re.M), 10, what="restart notice")
        wait_until(lambda: up.pids()["echo"] != first, 10, what="echo restarted")
        with Bus(endpoint, name="t") as bus:
            bus.wait_for(["echo"], timeout=20)
        # the recorder has restart: no: it is not restarted
        os.kill(up.pids()["recorder"], signal.SIGKILL)
        wait_until(lambda: "not restarting" in up.text(), 10, what="no-restart notice")
        pids = up.pids()
        assert up.stop() == 0
        for pid in pids.values():
            assert not alive(pid)
    finally:
        if up.p.poll() is None:
            up.p.kill()


def test_payloads_that_do_not_decode_are_kept_raw_on_their_key(router, tmp_path):
    """What nearly killed a service is in the recording: nesting thousands deep, a cut, bytes
    that are no MessagePack, on a declared key and on one no schema knows; the recorder goes on."""
    mcap = str(tmp_path / "bad.mcap")
    rec = spawn([PY, "-m", "sgtm", "record", "--out", mcap, "--cell", "bad"], endpoint=router)
    r = random.Random(3)
    sent = [("sgtm/bad/detection/req", make(r, "detection", "bad:1", "deep-array").data),
            ("sgtm/bad/motion/req", b"\x83\xa4type" + b"\x91" * 5000),
            ("sgtm/bad/tracing/req", make(r, "tracing", "bad:2", "cut").data),
            ("sgtm/bad/sensing/req", b"\xc1\xc1 no msgpack"),
            ("sgtm/bad/nobody/knows", b"\x81\xa1k" * 5000 + b"\xc0"),
            ("sgtm/bad/sensing/req", s.encode(s.FrameRequest(id="good:1")))]
    with Bus(router, cell="bad", name="w") as bus:
        bus.wait_for(["recorder"], timeout=20)
        for key, payload in sent:
            bus.put(key, payload)
        time.sleep(1.0)
        assert "recorder" in bus.alive()
    assert stop(rec) is not None and rec.returncode == 0
    got = [(x.key, x.data) for x in Recording(mcap)]
    assert got == sent
