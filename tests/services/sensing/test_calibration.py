"""`sgtm calibrate camera`: hand-eye calibration of the fixed PhoXi from a gripper-held ChArUco
board. The end-to-end test renders the board in the simulated cell (the PhoXi's noise, its
rig's true pose) at 12 poses whose reported gripper poses carry 0.1 degree of joint noise, and
checks the calibration against the pose the camera rendered from."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from services.sensing import calibration as cal
from sgtm import cli
from tests.services.sensing.calib_scene import GRIPPER_FROM_BODY, _rot, board_poses, gripper_from_board, render_views


def _pose_json(T) -> dict:
    return {"position": [float(x) for x in T[:3, 3]], "quaternion": cal.matrix_to_quat(T[:3, :3])}


def _errors(T_true, T_est) -> tuple[float, float]:
    D = cal.inv(T_true) @ T_est
    return 1000 * float(np.linalg.norm(D[:3, 3])), cal.angle_deg(D[:3, :3])


def test_calibrate_camera_on_rendered_board_views(tmp_path, capsys):
    import cv2

    t0 = time.perf_counter()
    greys, _, reported, true_camera, K_true = render_views(tmp_path, n=12, seed=0, world_seed=3)
    t_render = time.perf_counter() - t0
    images = tmp_path / "images"
    images.mkdir()
    for k, g in enumerate(greys):
        cv2.imwrite(str(images / f"view_{k:02d}.png"), g)
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps([_pose_json(T) for T in reported]))
    out = tmp_path / "calibration.json"
    assert cli.main(["calibrate", "camera", "--images", str(images), "--poses", str(poses), "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    mm, deg = _errors(true_camera, np.array(r["world_from_camera"]))
    K = np.array([r["fx"], r["fy"], r["cx"], r["cy"]])
    dK = K - np.array(K_true)
    b_mm, b_deg = _errors(gripper_from_board(cal.Board()), np.array(r["gripper_from_board"]))
    with capsys.disabled():
        print(f"\ncalibration of the simulated PhoXi, {len(r['images_used'])} of 12 views: world_from_camera off by "
              f"{mm:.2f} mm, {deg:.3f} deg; intrinsics off by fx {dK[0]:+.2f} fy {dK[1]:+.2f} cx {dK[2]:+.2f} "
              f"cy {dK[3]:+.2f} px; board in the gripper off by {b_mm:.2f} mm, {b_deg:.3f} deg; reprojection "
              f"{r['rms_px']:.3f} px; render {t_render:.1f} s, total {time.perf_counter() - t0:.1f} s")
    assert len(r["images_used"]) >= 10
    assert mm <= 2.0 and deg <= 0.5
    assert b_mm <= 3.0 and b_deg <= 0.5
    assert np.all(np.abs(dK) <= 3.0)  # px, of fx = 1105 and a 1032 x 772 frame
    assert r["width"] == 1032 and r["height"] == 772 and len(r["residuals"]) == len(r["images_used"])
    # the sensing service's file source reads it as its camera
    from services.sensing.service import FileSensing

    fs = FileSensing(str(images), calibration=str(out))
    assert np.allclose(fs.K, K) and np.allclose(fs.pose, r["world_from_camera"])


def _synthetic(n=12, seed=1, noise_px=0.0):
    """Board corners projected through a known pinhole camera at `n` held-board poses."""
    import cv2

    board = cal.Board()
    obj = board.cv().getChessboardCorners().astype(np.float32)
    K = np.array([[1105.0, 0, 515.5], [0, 1105.0, 385.5], [0, 0, 1]])
    T_cam = cal.rt_matrix(_rot([1, 0, 0], np.pi) @ _rot([0, 1, 0], 0.14), [0.12, -0.045, 1.0])
    rng = np.random.default_rng(seed)
    views, W = [], []
    for T_b in board_poses(n, seed):
        C = cal.inv(T_cam) @ T_b
        uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(C[:3, :3])[0], C[:3, 3], K, np.zeros(5))
        views.append((obj, (uv.reshape(-1, 2) + rng.normal(0, noise_px, (len(obj), 2))).astype(np.float32)))
        W.append(T_b @ cal.inv(GRIPPER_FROM_BODY))  # the board's frame is the body's here
    return views, W, K, T_cam


def test_hand_eye_math_on_projected_corners():
    views, W, K_true, T_cam = _synthetic(noise_px=0.05)
    K, dist, rms = cal.intrinsics(views, (1032, 772), distortion=False)
    assert rms < 0.1 and np.allclose(K, K_true, atol=1.5)
    C = [cal.board_pose(v, K, dist) for v in views]
    X, B = cal.hand_eye(W, C)
    mm, deg = _errors(T_cam, X)
    assert mm < 0.3 and deg < 0.02, (mm, deg)
    assert _errors(GRIPPER_FROM_BODY, B)[0] < 0.3
    res = cal.residuals(X, B, W, C, views, K, dist)
    assert max(r["px"] for r in res) < 0.5


def _run(tmp_path, images, poses, capsys) -> tuple[int, str]:
    code = cli.main(["calibrate", "camera", "--images", str(images), "--poses", str(poses), "--out", str(tmp_path / "o.json")])
    return code, capsys.readouterr().err.strip()


def test_bad_inputs_are_one_line_and_exit_2(tmp_path, capsys):
    import cv2

    images, poses = tmp_path / "imgs", tmp_path / "poses.json"
    assert _run(tmp_path, images, poses, capsys) == (2, f"sgtm calibrate camera: --images {images}: no such folder")
    images.mkdir()
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "no images" in err
    for k in range(4):  # blank images: no board anywhere
        cv2.imwrite(str(images / f"{k}.png"), np.full((120, 160), 128, np.uint8))
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "--poses" in err and "FileNotFoundError" in err
    poses.write_text("{not json")
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "JSONDecodeError" in err
    poses.write_text(json.dumps([{"position": [0, 0, 1]}] * 4))
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "poses[0]" in err and "quaternion" in err
    good = {"position": [0, 0, 0.4], "quaternion": [1, 0, 0, 0]}
    poses.write_text(json.dumps([good] * 3))
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "3 poses but 4 images" in err
    poses.write_text(json.dumps([good] * 4))
    code, err = _run(tmp_path, images, poses, capsys)
    assert code == 2 and "found in 0 of 4 images" in err
    assert all("\n" not in e for e in (err,))


def test_board_image_and_bad_board(tmp_path, capsys):
    import cv2

    out = tmp_path / "board.png"
    assert cli.main(["calibrate", "board", "--out", str(out), "--px-per-square", "50"]) == 0
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (7 * 50, 9 * 50)
    assert cal.detect(np.pad(img, 40, constant_values=255), cal.Board()) is not None  # a printed board, on white
    assert cli.main(["calibrate", "board", "--out", str(out), "--board", "9by7"]) == 2
    assert "expected NXxNY" in capsys.readouterr().err


def test_sensing_reads_a_calibration_file(tmp_path):
    from services.sensing.camera_file import read_calibration

    f = tmp_path / "c.json"
    f.write_text(json.dumps({"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0, "world_from_camera": np.eye(4).tolist(),
                             "width": 10, "height": 8}))
    c = read_calibration(f)
    assert c.K == (1.0, 2.0, 3.0, 4.0) and c.size == (10, 8)
    f.write_text(json.dumps({"fx": 1.0}))
    with pytest.raises(SystemExit, match="needs fx, fy, cx, cy"):
        read_calibration(f)
    f.write_text("{not json")
    with pytest.raises(SystemExit, match="not a calibration file"):
        read_calibration(f)


def test_mujoco_sensing_frames_carry_the_calibration(tmp_path):
    from schemas import messages as m
    from schemas.messages import Array
    from services.sensing.service import SimSensing

    class StubBus:  # SimSensing only subscribes; the state is handed to it directly
        def subscribe_typed(self, *a, **k):
            pass

    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.05, 1.0]
    f = tmp_path / "calibration.json"
    f.write_text(json.dumps({"fx": 300.0, "fy": 301.0, "cx": 159.5, "cy": 119.5, "world_from_camera": pose.tolist(),
                             "width": 320, "height": 240}))
    s = SimSensing(StubBus(), 320, 240, calibration=str(f))
    w = s.world
    s._on_state(m.SimState(seq=1, sim_time_s=0.0, tier=1, seed=3, cable=Array.of(w.cable_points()),
                           state={k: Array.of(np.asarray(v)) for k, v in w.get_state().items()}))
    frame = s(m.FrameRequest(id="a", min_state_seq=1))
    K = frame.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (300.0, 301.0, 159.5, 119.5, 320, 240)
    assert np.allclose(frame.camera_pose, pose)
    s.camera.close()
    other = SimSensing(StubBus(), 160, 120, calibration=str(f))  # frames of another size than the calibration's
    other._on_state(m.SimState(seq=1, sim_time_s=0.0, tier=1, seed=3, cable=Array.of(w.cable_points()),
                               state={k: Array.of(np.asarray(v)) for k, v in w.get_state().items()}))
    for rid in ("b", "c"):  # refused every time, not only the first
        with pytest.raises(ValueError, match="320x240 camera"):
            other(m.FrameRequest(id=rid, min_state_seq=1))
    other.camera.close()
