"""bench/rollout_knots.py on the replay fixture (a real tier-1 rollout, evaluation seed): each
camera frame is paired with the world state before it, restored, and its knot boxed through the
seed's true camera pose; the shipped detector finds the fixture's first knot, and the table
counts it."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import REPO, load_bench

FIXTURE = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"


def bench():
    return load_bench("rollout_knots")


@pytest.fixture(scope="module")
def rk():
    return bench()


def test_frames_are_paired_with_the_state_before_them_and_its_knots_in_view(rk):
    from services.world.camera import Camera
    from services.world.world import World

    world = World()
    cam = Camera(world, kind="phoxi")
    try:
        samples = list(rk.frames_with_truth(str(FIXTURE), False, 1, world, cam))
        skipped = list(rk.frames_with_truth(str(FIXTURE), False, 2, world, cam))
    finally:
        cam.close()
    assert samples and all(seed == 1000003 for seed, _, _, _ in samples)
    assert len(skipped) == len(samples) // 2
    seed, frame, knots, own = samples[0]
    h, w = frame.depth_m().shape
    assert knots and all(rk.in_view(k.box_px, w, h) for k in knots)
    # a tied knot's own crossings lie inside its arc's box, and their box is no bigger than it
    x0, y0, x1, y1 = own[0]
    b = knots[0].box_px
    assert b[0] - 1 <= x0 < x1 <= b[2] + 1 and b[1] - 1 <= y0 < y1 <= b[3] + 1
    # the fixture's first knot is a tied overhand knot of the initial state: a hand's width, not a loose one
    assert 40 < rk.size_mm(knots[0].box_px, frame) < 300
    assert not rk.in_view((-200.0, 0.0, 50.0, 100.0), w, h)  # mostly left of the image


def test_the_table_counts_the_knot_the_shipped_detector_finds(rk, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["rollout_knots", "--recordings", str(FIXTURE), "--weights",
                                      str(REPO / "services" / "detection" / "weights" / "detector.safetensors"),
                                      "--scales", "1", "2"])
    assert rk.main() == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if "detector.safetensors" in ln]
    assert len(rows) == 2 and "at x2" in rows[1] and "at x" not in rows[0]  # one row per scale
    row = rows[0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert float(cells[1]) > 0  # recall at 0.99: the tied knot is found
    assert float(cells[2]) >= float(cells[1])  # recall at the verification's 0.5: at least as many
    found, total = map(int, next(c for c in cells[3:7] if not c.startswith("0/0")).split()[0].split("/"))
    assert 0 < found <= total


def test_without_weights_only_the_own_crossings_table(rk, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["rollout_knots", "--recordings", str(FIXTURE)])
    assert rk.main() == 0
    out = capsys.readouterr().out
    assert "| weights |" not in out
    rows = [ln for ln in out.splitlines() if ln.startswith("| ") and " mm | " in ln and "arc box" not in ln]
    assert rows
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert int(cells[1]) > 0 and 0.0 <= float(cells[3]) <= 1.0
