"""--source files reads its camera.json through the calibration reader the real sources share."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from schemas import messages as m
from services.sensing.service import FileSensing


def test_files_source_reads_camera_json(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((4, 6, 3), 50, np.uint8))
    np.save(tmp_path / "a_depth.npy", np.full((4, 6), 0.9, np.float32))
    with pytest.raises(SystemExit, match="camera.json: missing"):
        FileSensing(str(tmp_path))
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 5.0, "fy": 6.0, "cx": 3.0, "cy": 2.0, "world_from_camera": np.eye(4).tolist()}))
    f = FileSensing(str(tmp_path))(m.FrameRequest(id="t:1"))
    assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == (5.0, 6.0, 3.0, 2.0)
    assert np.allclose(f.depth_m(), 0.9) and f.source == "files:a.png" and f.captured_ns == 0
    (tmp_path / "camera.json").write_text(json.dumps({"world_from_camera": np.eye(4).tolist()}))
    with pytest.raises(SystemExit, match="needs fx, fy, cx, cy"):
        FileSensing(str(tmp_path))
