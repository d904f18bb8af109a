"""The working scale: a window of a frame resampled as the whole frame is, and datagen frames
seen at a coarser scale (a detector that works coarser than its frames)."""

import json

import cv2
import numpy as np

from services.nets.datasets import at_scale, load_split, read_frame, working_scale_of
from services.vision.scale import scale_factor, working, working_window


def frame_with_dot(h=472, w=630, dot=(401, 187)):
    rgb = np.full((h, w, 3), 40, np.uint8)
    cv2.circle(rgb, dot, 6, (250, 250, 250), -1)
    depth = np.full((h, w), 1.0, np.float32)
    depth[:, :20] = 0.0  # a band without depth
    return rgb, depth


def brightest(img) -> np.ndarray:
    g = cv2.GaussianBlur(img.mean(2).astype(np.float32), (0, 0), 2)
    v, u = np.unravel_index(np.argmax(g), g.shape)
    return np.array([u, v], float)


def test_a_window_is_resampled_as_the_whole_frame():
    rgb, depth = frame_with_dot()
    fx = 500.0  # 2 mm per pixel at 1 m
    s = scale_factor(depth, fx, 2.55)
    assert 0.78 < s < 0.79
    whole = working(rgb, depth, fx, 2.55)
    win = working_window(rgb, depth, fx, s, (350, 140, 460, 230))
    assert win.origin == (348.0, 138.0) and abs(win.s - whole.s) < 0.01
    # the dot lands on the same frame pixel through either
    dot_whole, dot_win = whole.to_frame(brightest(whole.rgb)), win.to_frame(brightest(win.rgb))
    assert np.linalg.norm(dot_whole - (401, 187)) < 1.5 and np.linalg.norm(dot_win - (401, 187)) < 1.5
    assert np.allclose(win.from_frame(win.to_frame([[3.0, 4.0]])), [[3.0, 4.0]])
    # a band of holes stays a hole; a window that misses the frame is refused
    assert working_window(rgb, depth, fx, s, (0, 0, 60, 60)).depth[:, :10].max() == 0.0
    try:
        working_window(rgb, depth, fx, s, (700, 10, 800, 50))
        raise AssertionError("a window outside the frame was accepted")
    except ValueError as e:
        assert "outside the 630 x 472 frame" in str(e)


def test_frames_seen_at_a_coarser_scale(tmp_path):
    rgb, depth = frame_with_dot()
    (tmp_path / "images").mkdir()
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "images/0.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "depth/0.png"), (depth * 1000).astype(np.uint16))
    label = {"image": "images/0.png", "depth": "depth/0.png", "width": 630, "height": 472, "mm_per_px": 1.5,
             "intrinsics": [666.7, 666.7, 314.5, 235.5],
             "endpoints": [{"px": [401.0, 187.0], "visible": True, "box": [390.0, 176.0, 412.0, 198.0]}],
             "knots": [{"box": [100.0, 100.0, 200.0, 160.0], "cage_px": [150.0, 130.0], "pinch_px": None}],
             "centerline": [[401.0, 187.0], [300.0, 187.0]], "crossings": [[0, 1, [350.0, 187.0]]]}
    (tmp_path / "labels.jsonl").write_text(json.dumps(label) + "\n")
    (s,) = at_scale(load_split(str(tmp_path)), 2.55)
    f = s["_resample"]
    assert abs(f - 1.5 / 2.55) < 0.005 and (s["width"], s["height"]) == (round(630 * f), round(472 * f))
    assert abs(s["mm_per_px"] - 2.55) < 0.01 and working_scale_of([s]) == 2.55
    rgb_s, depth_s = read_frame(s)
    assert rgb_s.shape[:2] == depth_s.shape == (s["height"], s["width"])
    # the label still names the dot, and a knot box keeps its size in millimetres
    assert np.linalg.norm(brightest(rgb_s) - s["endpoints"][0]["px"]) < 1.0
    x0, y0, x1, y1 = s["knots"][0]["box"]
    assert abs((x1 - x0) * 2.55 - 150.0) < 2.0 and abs((y1 - y0) * 2.55 - 90.0) < 2.0
    assert s["knots"][0]["pinch_px"] is None and len(s["crossings"][0][2]) == 2
    assert abs(s["intrinsics"][0] - 666.7 * f) < 1e-6
    # a frame already as coarse is kept as it is
    (same,) = at_scale(load_split(str(tmp_path)), 1.5)
    assert "_resample" not in same and read_frame(same)[0].shape == rgb.shape
