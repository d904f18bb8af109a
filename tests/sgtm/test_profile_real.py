"""`sgtm up --profile real` with fakes for the hardware: the YuMi motion service on the fake
controller (tests/fake_rws.py), the PhoXi sensing service on genicam's software camera (the
viky GenTL producer), the same perception and orchestrator; `sgtm run` against it prompts for
the reset, and its rollout runs to its end, recorded.

The software camera shows a test pattern, not a cable: this checks the real profile's wiring
(services up under their names, the reset's operator prompt, frames from the real source,
motions through RWS, no ground truth), not untangling.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from replay.reader import Recording
from tests.conftest import PY, free_port
from tests.fake_rws import FakeController
from tests.up import Up

REPO = Path(__file__).resolve().parents[2]


def test_the_real_profile_runs_a_rollout_on_the_fakes(tmp_path):
    genicam = pytest.importorskip("genicam")
    viky = os.path.join(os.path.dirname(genicam.__file__), "viky.cti")
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down at the table from 1.2 m
    pose[2, 3] = 1.2
    cal = tmp_path / "calibration.json"
    cal.write_text(json.dumps({"fx": 500.0, "fy": 500.0, "cx": 200.0, "cy": 200.0, "world_from_camera": pose.tolist()}))
    fake = FakeController()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {"SGTM_PROFILE": "real", "SGTM_RWS_URL": fake.url, "SGTM_GENTL_CTI": viky, "SGTM_CAMERA_SERIAL": "1",
           "SGTM_CALIBRATION": str(cal), "SGTM_TORCH_THREADS": "1", "MUJOCO_GL": "egl"}
    up = Up(endpoint, str(tmp_path / "up.mcap"), cell="real", env=env)
    try:
        up.wait_ready(timeout=300)
        text = up.text()
        assert "profile real" in text and "motion-yumi" in text and "sensing-camera" in text, text
        record = tmp_path / "run.mcap"
        run = subprocess.run([PY, "-m", "sgtm", "run", "--bus", endpoint, "--cell", "real", "--max-steps", "2",
                              "--record", str(record), "--json"], cwd=REPO, input="\n", capture_output=True,
                             text=True, timeout=600, env=os.environ | env)
        assert "Lay the cable out for tier 1, seed 1000000" in run.stderr, run.stderr
        report = json.loads(run.stdout.strip().splitlines()[-1])
        print({k: report[k] for k in ("state", "actions", "untangled", "failure_mode") if k in report})
        assert report["untangled"] is None  # no ground truth on a real cell: unknown
        keys = [r.key for r in Recording(str(record))]
        for k in ("motion/reset_pending", "motion/reset_confirm", "motion/robot", "sensing/rep"):
            assert f"sgtm/real/{k}" in keys, k
        assert "sgtm/real/motion/truth" not in keys and "sgtm/real/motion/state" not in keys
        assert any("execution" in q for q in fake.requests)  # the reset's homing ran on the controller
    finally:
        if up.p.poll() is None:
            up.stop()
        fake.close()
