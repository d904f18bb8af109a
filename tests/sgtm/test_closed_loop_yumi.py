"""A whole rollout through the YuMi motion backend, closed in simulation: `sgtm up --profile
real` with the fake controller driving a simulated cell (tests/fake_cell.py: the fake's
programs move the simulation's grippers by the YuMi model's kinematics, on the cable the
simulated camera sees, `--source mujoco --live`), the same perception and orchestrator;
`sgtm run` for 8 steps, recorded, and `sgtm replay regress` of that recording clean.

Slow (the world steps its physics for every MoveAbsJ point: minutes).
"""
from __future__ import annotations

import json
import os
import subprocess
from collections import Counter

import pytest
import yaml

from replay.reader import Recording
from schemas import codec
from schemas.messages import AnyMessage, PrimitiveResult
from tests.conftest import PY, REPO, free_port
from tests.up import Up

pytestmark = pytest.mark.slow


def loop_compose(path, port: int) -> str:
    """compose.yaml's real profile with the camera simulated (live) and the fake cell beside it."""
    doc = yaml.safe_load((REPO / "compose.yaml").read_text())
    services = doc["services"]
    services["sensing-camera"]["command"] = ["python", "-m", "services.sensing", "--source", "mujoco", "--live"]
    services["fakecell"] = {"profiles": ["real"], "command": ["python", "-m", "tests.fake_cell", "--port", str(port)],
                            "depends_on": ["bus", "recorder"], "environment": dict(services["bus"]["environment"])}
    services["motion-yumi"]["depends_on"] = ["bus", "recorder", "fakecell"]
    for s in services.values():
        s.pop("build", None), s.pop("image", None), s.pop("volumes", None)
        s["environment"] = {**s.get("environment", {}), "PYTHONPATH": str(REPO)}  # tests.fake_cell from here
    doc.pop("volumes", None)
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_a_rollout_through_the_yumi_backend_on_the_simulated_cell(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"SGTM_PROFILE": "real", "SGTM_RWS_URL": f"http://127.0.0.1:{port}", "SGTM_TORCH_THREADS": "1",
           "MUJOCO_GL": "egl"}
    up = Up(endpoint, str(tmp_path / "up.mcap"), cell="loop", compose=loop_compose(tmp_path / "compose.yaml", port),
            env=env)
    try:
        up.wait_ready(timeout=300)
        record = tmp_path / "run.mcap"
        run = subprocess.run([PY, "-m", "sgtm", "run", "--bus", endpoint, "--cell", "loop", "--tier", "1",
                              "--seed", "1000000", "--max-steps", "8", "--record", str(record), "--json"],
                             cwd=REPO, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=1800,
                             env=os.environ | env)
        assert run.returncode == 0, run.stderr[-3000:]
        report = json.loads(run.stdout.strip().splitlines()[-1])
        results = [codec.decode(r.data, AnyMessage) for r in Recording(str(record)) if r.key.endswith("/motion/rep")]
        results = [r for r in results if isinstance(r, PrimitiveResult)]
        used = Counter((r.primitive, r.status) for r in results)
        print(report["state"], report["actions"], dict(used), "\n", up.text()[-2500:])
        assert report["untangled"] is None and report["actions"] >= 8, report
        moved = [r for r in results if r.primitive != "ResetWorld/1"]
        assert moved and all(r.status == "ok" for r in moved), [(r.primitive, r.reason) for r in moved if r.status != "ok"]
        states = [codec.decode(r.data, AnyMessage) for r in Recording(str(record)) if r.key.endswith("/motion/state")]
        assert states
        from services.world.truth import ground_truth  # evaluation's own look at the fake cell's world

        print("knots in the fake cell's world, first and last state:",
              [ground_truth(s.cable.numpy()).knots for s in (states[0], states[-1])])
        reg = subprocess.run([PY, "-m", "sgtm", "replay", "regress", str(record), "--json"], cwd=REPO,
                             capture_output=True, text=True, timeout=900)
        assert reg.returncode == 0, reg.stdout + reg.stderr[-3000:]
        d = json.loads(reg.stdout)
        assert d["differences"] == 0 and d["requests"] >= 8, d
    finally:
        if up.p.poll() is None:
            up.stop()
