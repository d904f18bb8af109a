"""Provenance (services/bus/provenance.py): the commit read from .git without running git,
the weights' sha256, what a service answers in its Pong."""
from __future__ import annotations

import hashlib
import shutil
import subprocess

import pytest

from services.bus import provenance
from tests.conftest import REPO


@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(), reason="not a git checkout")
def test_the_commit_is_the_checkouts_head():
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    assert provenance.git_commit(REPO) == head


def test_no_commit_outside_a_checkout(tmp_path):
    assert provenance.git_commit(tmp_path) is None


def test_a_packed_ref_is_found(tmp_path):
    g = tmp_path / ".git"
    g.mkdir()
    (g / "HEAD").write_text("ref: refs/heads/main\n")
    (g / "packed-refs").write_text("# pack-refs with: peeled\n" + "ab" * 20 + " refs/heads/main\n")
    assert provenance.git_commit(tmp_path) == "ab" * 20


def test_process_info_names_each_weight_file_by_its_sha256(tmp_path):
    w = tmp_path / "w.safetensors"
    w.write_bytes(b"weights")
    info = provenance.process_info({"weights": str(w), "verifier": None, "missing": str(tmp_path / "none.safetensors")})
    assert info["sha256:weights"] == hashlib.sha256(b"weights").hexdigest()
    assert "sha256:verifier" not in info and "sha256:missing" not in info
    assert info["version"]
