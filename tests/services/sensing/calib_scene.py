"""A ChArUco board held at known gripper poses in the simulated cell, seen by the PhoXi:
the images and poses `sgtm calibrate camera` takes, and the truth to check it against.

The board is a thin textured box on a mocap body added to the cell's MJCF (no YuMi: what the
calibration sees of the robot is only its reported gripper poses). The gripper's reported
poses carry the error 0.1 degree of noise per joint of a 7-joint arm gives (`joint_noise`).
"""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import numpy as np

from services.sensing.calibration import Board, inv, rt_matrix

# where the board's body lies in the gripper: unknown to the calibration (it finds it)
GRIPPER_FROM_BODY = rt_matrix(np.diag([1.0, -1.0, -1.0]) @ np.array(
    [[np.cos(0.2), -np.sin(0.2), 0], [np.sin(0.2), np.cos(0.2), 0], [0, 0, 1.0]]), [0.012, -0.018, 0.065])


def _rot(axis, ang) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def gripper_from_board(board: Board) -> np.ndarray:
    """The board's own frame (OpenCV's: origin at the first corner of the squares, z into the
    board) in the gripper: MuJoCo lays the texture with its top-left corner at the box face's
    (-x, +y) corner, the image's rows along -y."""
    hx, hy = board.squares_x * board.square_m / 2, board.squares_y * board.square_m / 2
    return GRIPPER_FROM_BODY @ rt_matrix(np.diag([1.0, -1.0, -1.0]), [-hx, hy, 0.002])


def board_world(board: Board, folder: Path):
    """The cell with the board on a mocap body named "board" (its texture written to `folder`)."""
    import cv2

    from services.world import model as world_model
    from services.world.world import World

    tex = Path(folder) / "charuco.png"
    cv2.imwrite(str(tex), board.image())
    hx, hy = board.squares_x * board.square_m / 2, board.squares_y * board.square_m / 2
    xml = world_model.build_xml()
    xml = xml.replace("</asset>", f'<texture name="charuco" type="2d" file="{tex}"/>'
                      '<material name="charuco" texture="charuco" specular="0" shininess="0"/></asset>')
    # the box's +z face carries the texture, centred on the body: the board's frame is the body's up to a fixed offset
    xml = xml.replace("</worldbody>", f'<body name="board" mocap="true" pos="0 0 0.4"><geom name="board" type="box" '
                      f'size="{hx} {hy} 0.002" material="charuco" contype="0" conaffinity="0"/></body></worldbody>')
    with mock.patch.object(world_model, "build_xml", lambda: xml):
        return World()


def board_poses(n: int, seed: int) -> list[np.ndarray]:
    """`n` world_from_board poses in the PhoXi's view: 0.30-0.55 m above the table, any turn
    about the vertical, tilted 20-45 degrees about a horizontal axis (the rotations between
    poses must differ in axis for the hand-eye problem to be well posed)."""
    rng = np.random.default_rng([seed, 28])
    out = []
    for k in range(n):
        yaw = 2 * np.pi * k / n + rng.uniform(-0.3, 0.3)
        tilt_axis = rng.normal(size=2)
        R = _rot([*tilt_axis, 0.0], np.radians(rng.uniform(20, 45))) @ _rot([0, 0, 1], yaw)
        p = [rng.uniform(-0.13, 0.17), rng.uniform(-0.14, 0.08), rng.uniform(0.30, 0.55)]
        out.append(rt_matrix(R, p))
    return out


def joint_noise(T: np.ndarray, rng: np.random.Generator, deg: float = 0.1, joints: int = 7) -> np.ndarray:
    """The pose a robot reports when each of its joints is off by N(0, `deg`): a rotation about
    each joint's axis (random directions) applied at the joint, whose lever arm to the tool
    (5-45 cm) moves the tool too. About deg * sqrt(joints) of rotation, 1-2 mm of position."""
    R, p = T[:3, :3].copy(), T[:3, 3].copy()
    for _ in range(joints):
        axis = rng.normal(size=3)
        lever = rng.normal(size=3)
        lever *= rng.uniform(0.05, 0.45) / np.linalg.norm(lever)
        D = _rot(axis, np.radians(rng.normal(0, deg)))
        joint = p - lever  # the joint lies `lever` from the tool
        R, p = D @ R, joint + D @ lever
    return rt_matrix(R, p)


def render_views(folder: Path, n: int = 12, seed: int = 0, world_seed: int = 3, board: Board | None = None):
    """Render `n` views of the held board with the PhoXi's noise. Returns (grey images,
    true world_from_gripper, reported world_from_gripper, the camera's true pose, its intrinsics)."""
    import mujoco

    from services.world.camera import Camera

    board = board or Board()
    world = board_world(board, folder)
    cam = Camera(world)
    bid = world.model.body("board").mocapid[0]
    rng = np.random.default_rng([seed, 7])
    greys, true_g, reported_g = [], [], []
    try:
        for k, W_b in enumerate(board_poses(n, seed)):
            q = np.zeros(4)
            mujoco.mju_mat2Quat(q, W_b[:3, :3].ravel())
            world.data.mocap_pos[bid], world.data.mocap_quat[bid] = W_b[:3, 3], q
            mujoco.mj_forward(world.model, world.data)
            f = cam.render(seed=100 + k, world_seed=world_seed)
            greys.append(f.rgb[..., 0].copy())
            W_g = W_b @ inv(GRIPPER_FROM_BODY)
            true_g.append(W_g)
            reported_g.append(joint_noise(W_g, rng))
        cam.use_rig(world_seed)
        true_camera = rt_matrix(cam.R, cam.pos)  # where it rendered from: not the frame's (calibrated) pose
        return greys, true_g, reported_g, true_camera, cam.intrinsics
    finally:
        cam.close()
