"""Pixels to grasp targets on real rendered frames: a target made from a pixel on the cable must
land within the grippers' grasp tolerance of the centre line, or the grasp closes on nothing."""

from __future__ import annotations

import numpy as np

from orchestrator import pixels
from services.sensing.frames import frame_message
from services.world.camera import Camera
from services.world.world import GRASP_TOLERANCE, World


def test_grasp_targets_from_cable_pixels_reach_the_centre_line():
    """The pixel-to-world math, on PhoXi frames given the camera's true pose (the pose a frame
    carries is a calibration's, off by what the next test bounds)."""
    world = World()
    cam = Camera(world)
    dist = []
    try:
        for seed in (1_000_000, 1_000_001):
            world.reset(seed % 3 + 1, seed)
            f = cam.render(seed=seed, world_seed=seed)
            true_pose = np.eye(4)
            true_pose[:3, :3], true_pose[:3, 3] = cam.R, cam.pos
            frame = frame_message(0, f.rgb, f.depth, f.intrinsics, true_pose, "mujoco")
            P = world.cable_points()
            uv = cam.project(P)
            for i in np.random.default_rng(seed).integers(5, len(P) - 5, 60):
                if not (0 <= uv[i, 0] < cam.width and 0 <= uv[i, 1] < cam.height):
                    continue
                dist.append(world.nearest_cable_point(np.array(pixels.grasp_point(frame, uv[i])))[0])
    finally:
        cam.close()
    dist = np.array(dist)
    assert len(dist) >= 60
    # the top surface is one radius above the centre and the depth is noisy: aim at the centre
    assert np.median(dist) < 0.5 * GRASP_TOLERANCE
    assert np.mean(dist <= GRASP_TOLERANCE) >= 0.97


def test_the_frame_carries_a_calibrated_pose_near_the_true_one():
    """The PhoXi's frame carries the pose a hand-eye calibration gives: within 2 mm and 0.5 degree
    of where the camera really is, never exactly it; the true pose varies by cell (world seed)."""
    world = World()
    cam = Camera(world)
    try:
        poses = []
        for seed in (1_000_000, 1_000_001, 1_000_002):
            f = cam.render(seed=1, world_seed=seed)
            rep = np.asarray(f.world_from_camera)
            d = np.linalg.norm(rep[:3, 3] - cam.pos)
            ang = np.degrees(np.arccos(np.clip((np.trace(cam.R.T @ rep[:3, :3]) - 1) / 2, -1, 1)))
            assert 0 < d <= 0.002 + 1e-9 and ang <= 0.5 + 1e-6 and (d > 0 or ang > 0)
            poses.append(cam.pos.copy())
        assert np.linalg.norm(poses[0] - poses[1]) > 1e-4  # each cell's camera stands elsewhere
    finally:
        cam.close()


def test_cable_pixels_leave_out_the_robot_and_keep_the_cable():
    """The robot's arms and grippers are as bright as the cable at the bottom of the PhoXi's
    frame but return no depth: none of them is taken for cable, almost all the cable is."""
    from services.world import phoxi

    world = World()
    cam = Camera(world)
    try:
        for seed in (1_000_002,):
            world.reset(seed % 3 + 1, seed)
            f = cam.render(seed=seed, world_seed=seed)
            frame = frame_message(0, f.rgb, f.depth, f.intrinsics, f.world_from_camera, "mujoco")
            px, _ = pixels.cable_world_points(frame, stride=1)
            cls = f.classes[px[:, 1].astype(int), px[:, 0].astype(int)]
            robot = f.classes == phoxi.ROBOT
            assert robot.sum() > 5000  # the robot is in view
            assert (cls == phoxi.ROBOT).sum() == 0
            cable = np.isin(f.classes, (phoxi.CABLE, phoxi.PLUG)).sum()
            assert np.isin(cls, (phoxi.CABLE, phoxi.PLUG)).sum() > 0.85 * cable
    finally:
        cam.close()
