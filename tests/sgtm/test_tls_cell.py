"""The whole compose stack under `sgtm up --tls` (slow: MuJoCo and the perception models load,
one rollout step runs): every service joins over mutual TLS with the router's access control,
`sgtm run --tls` gets its report, `sgtm stop --tls` halts, and what the ACL forbids never arrives."""

from __future__ import annotations

import collections
import json
import subprocess
import threading
import time

import pytest

from schemas import codec
from schemas import messages as m
from services.bus import Bus
from services.bus.certs import make_dir
from services.bus.acl import IDENTITIES
from services.bus.ports import free_port
from tests.conftest import PY, REPO, spawn, stop, wait_until

pytestmark = pytest.mark.slow


def sgtm(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "sgtm", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_a_whole_cell_on_tls(tmp_path):
    certs = str(tmp_path / "certs")
    make_dir(certs, list(IDENTITIES))
    bus_ep, cell = f"tcp/127.0.0.1:{free_port()}", "tlsc"
    common = ["--tls", certs, "--bus", bus_ep, "--cell", cell]
    up = spawn([PY, "-m", "sgtm", "up", *common, "--record", str(tmp_path / "up.mcap")])
    lines: list[str] = []
    threading.Thread(target=lambda: [lines.append(x.decode(errors="replace")) for x in iter(up.stdout.readline, b"")],
                     daemon=True).start()
    try:
        wait_until(lambda: any("services alive" in x for x in lines) or up.poll() is not None, 300, what="sgtm up")
        assert any("8 services alive" in x for x in lines), "".join(lines)

        # a rollout step, end to end through the ACL: client -> orchestrator -> motion, sensing, perception
        run = sgtm("run", *common, "--max-steps", "1", "--json", "--record", str(tmp_path / "run.mcap"))
        assert run.returncode == 0, run.stderr[-2000:]
        assert json.loads(run.stdout)["actions"] == 1

        # the client may stop the robot ...
        halted = sgtm("stop", *common, timeout=60)
        assert halted.returncode == 0 and "halted" in halted.stdout, halted.stdout + halted.stderr
        assert sgtm("stop", "--release", *common, timeout=60).returncode == 0

        got: collections.Counter = collections.Counter()
        with Bus(bus_ep, cell=cell, name="recorder", tls=certs) as listener, \
                Bus(bus_ep, cell=cell, name="client", tls=certs) as client:
            listener.subscribe(f"sgtm/{cell}/**", lambda k, p: got.update([k.split("/", 2)[2]]))
            time.sleep(0.5)
            # ... but never command it: motion neither sees nor answers the client's put
            client.put(client.key("motion", "req"), codec.encode(m.ResetWorld(id="intruder:1", stamp_ns=codec.now_ns(),
                                                                              tier=1, seed=1)))
            # and a replay, even forced, republishes none of the robot's commands
            play = sgtm("replay", "play", str(tmp_path / "run.mcap"), "--force", "--as-fast-as-possible", *common[:4],
                        timeout=120)
            assert play.returncode == 0, play.stderr
            time.sleep(3)
        assert got["motion/req"] == got["orchestrator/req"] == got["motion/stop"] == 0, got
        assert got["sensing/rep"] > 0 and got["motion/state"] > 0, got  # what replay may publish arrives
    finally:
        stop(up, timeout=60)
        assert up.returncode == 0, "".join(lines)[-3000:]
