"""`sgtm perceive` on rendered frames written to files, as a user with another camera would give
them: endpoints and knots found where the ground truth has them, in the input image's pixels;
at another image size (the scale comes from the camera); and clear errors on bad input."""

from __future__ import annotations

import json
import math
import subprocess

import cv2
import numpy as np
import pytest

from tests.conftest import PY, REPO

MATCH_MM = 25.5  # as `sgtm eval perception` matches an endpoint


def perceive(*args, timeout=300):
    return subprocess.run([PY, "-m", "sgtm", "perceive", *map(str, args)], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def files(tmp_path_factory, heldout_scenes):
    """The first held-out state (tier 1) as files: image, depth in mm (16-bit PNG), depth in m
    (.npy), the camera; with its ground truth and mm per pixel."""
    from orchestrator.pixels import px_per_mm

    d = tmp_path_factory.mktemp("perceive")
    frame, gt, _ = heldout_scenes[0]
    rgb, depth = frame.image(), frame.depth_m()
    cv2.imwrite(str(d / "image.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(d / "depth.png"), np.clip(depth * 1000, 0, 65535).astype(np.uint16))
    np.save(d / "depth.npy", depth)
    K = frame.intrinsics
    (d / "camera.json").write_text(json.dumps({"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy,
                                               "world_from_camera": np.asarray(frame.camera_pose).tolist()}))
    return d, gt, px_per_mm(frame), (K.width, K.height)


def check_found(out: dict, gt, px_mm: float, scale: float = 1.0) -> None:
    boxes = out["detection"]["boxes"]
    ends = [b for b in boxes if b["cls"] == "endpoint"]
    for p, vis in zip(gt.endpoints_px, gt.endpoints_visible):
        if vis:
            near = min((math.dist(((b["box"][0] + b["box"][2]) / 2, (b["box"][1] + b["box"][3]) / 2),
                                  (p[0] * scale, p[1] * scale)) for b in ends), default=math.inf)
            assert near <= MATCH_MM * px_mm * scale, (p, ends)
    from services.vision.boxes import iou

    # a knot is found at the operating threshold or as a possible knot (scored below it: the
    # shipped detector's knot recall at 0.99 is 0.39, docs/perception.md)
    knots = [b for b in boxes if b["cls"] == "knot"] + out["detection"]["possible_knots"]
    for k in gt.knot_list:
        truth = tuple(v * scale for v in k.box_px)
        assert max((iou(b["box"], truth) for b in knots), default=0) >= 0.5, (truth, boxes)


def test_perceive_finds_the_endpoints_and_knot_of_a_rendered_frame(files, tmp_path):
    d, gt, px_mm, (w, h) = files
    overlay = tmp_path / "overlay.png"
    r = perceive(d / "image.png", "--depth", d / "depth.png", "--camera", d / "camera.json", "--json", "--out", overlay)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert set(out) == {"detection", "traces", "cagepinch"}
    check_found(out, gt, px_mm)
    assert out["traces"] and all(t["status"].startswith("TRACE_") for t in out["traces"])
    pic = cv2.imread(str(overlay))
    assert pic.shape == (h, w, 3)
    # what was found is drawn: the overlay differs from the image inside the boxes
    img = cv2.imread(str(d / "image.png"))
    x0, y0, x1, y1 = (int(v) for v in out["detection"]["boxes"][0]["box"])
    assert (pic[y0:y1 + 1, x0:x1 + 1] != img[y0:y1 + 1, x0:x1 + 1]).any()


@pytest.mark.slow
def test_perceive_takes_metres_and_other_image_sizes_from_the_camera(files, tmp_path):
    """The same frame at 640 px wide, its camera scaled with it: the boxes come back in the
    small image's pixels, where the truth (scaled) is."""
    d, gt, px_mm, (w, h) = files
    s = 640 / w
    small = (640, int(round(h * s)))
    img = cv2.resize(cv2.imread(str(d / "image.png")), small, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "small.png"), img)
    depth = np.load(d / "depth.npy")
    np.save(tmp_path / "small.npy", cv2.resize(depth, small, interpolation=cv2.INTER_NEAREST))
    cam = json.loads((d / "camera.json").read_text())
    cam = {k: cam[k] * s for k in ("fx", "fy")} | {k: (cam[k] + 0.5) * s - 0.5 for k in ("cx", "cy")}
    (tmp_path / "small.json").write_text(json.dumps(cam))
    r = perceive(tmp_path / "small.png", "--depth", tmp_path / "small.npy", "--camera", tmp_path / "small.json", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    check_found(json.loads(r.stdout), gt, px_mm, s)


def test_perceive_without_depth_says_the_table_is_taken_flat(files):
    d, *_ = files
    r = perceive(d / "image.png", "--table-distance", "1.0")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "no depth given: the table is taken as flat at 1 m" in r.stdout
    assert r.stdout.splitlines()[1].startswith("detection:")


def test_perceive_bad_input_is_a_clear_error_and_exit_2(files, tmp_path):
    d, *_ = files
    (tmp_path / "junk.png").write_bytes(b"not a png")
    (tmp_path / "bad.json").write_text('{"fx": 1000}')
    np.save(tmp_path / "wrong.npy", np.ones((10, 10), np.float32))
    cases = [
        ((tmp_path / "junk.png",), "not a readable image"),
        ((tmp_path / "none.png",), "not a readable image"),
        ((d / "image.png", "--depth", tmp_path / "wrong.npy"), "does not match the image's"),
        ((d / "image.png", "--camera", tmp_path / "bad.json"), "needs numbers fx, fy, cx, cy"),
        ((d / "image.png", "--camera", tmp_path / "missing.json"), "no such file"),
        ((d / "image.png", "--table-distance", "-1"), "positive distance"),
        (("--recording", tmp_path / "none.mcap", "--frame", "1"), "--recording"),
        (("--recording", tmp_path / "none.mcap"), "needs --frame"),
    ]
    for args, says in cases:
        r = perceive(*args, timeout=120)
        assert r.returncode == 2, (args, r.returncode, r.stderr[-2000:])
        assert says in r.stderr and "Traceback" not in r.stderr, (args, r.stderr[-2000:])


def test_perceive_a_frame_of_a_recording():
    rec = REPO / "tests" / "fixtures" / "rollout_tier1_seed1000003.mcap"
    r = perceive("--recording", rec, "--frame", "1", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert [b["cls"] for b in out["detection"]["boxes"]].count("endpoint") >= 1
    r = perceive("--recording", rec, "--frame", "99999")
    assert r.returncode == 2 and "no camera frame with sequence number 99999" in r.stderr
