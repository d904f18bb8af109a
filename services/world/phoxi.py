"""The simulated PhoXi: the real cell's overhead structured-light camera as the camera renders it.

What is modelled comes from a real frame of the paper's cell (../shared/REAL-CELL-NOTES.md):
the half-size frame (1032 x 772) and its intrinsics (fx = fy = 1105 at 1032 px), about 1.0 m
above the table and tilted about 8 degrees across the image's width, so that it sees the foam
(0.9 mm per pixel) and a strip of cardboard at the left, with the robot's arms and grippers
across the bottom rows; a grayscale intensity texture (gamma 1/2.2, stretched to 8 bits,
copied into three channels) with foam speckle; depth with holes (the robot, what is off the
table, patches of the dark foam, the cable's edges) and a few millimetres of scatter.

What a real cell leaves uncertain is drawn from the world seed (`rig`): where the camera is
(within 2 cm and 1 degree of its nominal pose), its exposure, gamma and noise, how bright the
cable is, how much of the foam returns no depth, and the arms' elbows. The frame carries the
pose a calibration of that camera would give (the true pose off by about 2 mm and 0.5
degree), never the true one. The noise of each frame follows the render seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WIDTH, HEIGHT = 1032, 772
FX = 1105.0  # at 1032 px; scaled with the width for other sizes (REAL-CELL-NOTES)
# Nominal pose: 1.0 m above the table, 0.14 m to the right of the point it looks at (an 8 degree
# tilt across the image's width), centred a little toward the robot, so that the foam fills the
# frame, the left cardboard strip shows at the left edge and the grippers at the bottom.
NOMINAL_POS = np.array([0.12, -0.045, 1.0])
NOMINAL_TARGET = np.array([-0.02, -0.045, 0.0])
POSE_JITTER_M, POSE_JITTER_DEG = 0.02, 1.0  # the true pose's spread around the nominal one
CALIB_ERROR_M, CALIB_ERROR_DEG = 0.002, 0.5  # what a hand-eye calibration leaves

# segmentation classes of the depth pass (camera.py draws the cable, its plugs and the robot)
BACKGROUND, FOAM, CARDBOARD, FAR, CABLE, PLUG, ROBOT = range(7)


@dataclass(frozen=True)
class Rig:
    """What one world seed's cell is like: a pure function of the seed."""

    true_from_nominal: np.ndarray  # 4 x 4: where the camera really is, relative to its nominal pose
    reported_from_true: np.ndarray  # 4 x 4: the calibration's error
    exposure: float  # scale on the linear intensity before the stretch
    gamma: float  # the driver's gamma is 1 / this
    read_noise: float  # grey levels
    speckle: float  # relative strength of the foam's fine texture
    cable_white: float  # the cable's albedo
    foam_grey: float  # the foam's albedo
    foam_holes: float  # share of foam pixels without depth
    cable_depth_kept: float  # share of cable pixels with depth
    foam_scatter_m: float  # depth scatter on the foam (std)
    elbow_out: tuple[float, float]  # per arm, how far the elbow sticks out sideways (m)
    elbow_up: tuple[float, float]  # per arm, how high it is raised (m)


def _small_transform(rng: np.random.Generator, max_m: float, max_deg: float) -> np.ndarray:
    """A rigid transform with a translation of up to `max_m` and a rotation of up to
    `max_deg` about a random axis."""
    t = rng.normal(size=3)
    t *= rng.uniform(0, max_m) / max(np.linalg.norm(t), 1e-12)
    axis = rng.normal(size=3)
    axis /= max(np.linalg.norm(axis), 1e-12)
    ang = np.radians(rng.uniform(0, max_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
    T[:3, 3] = t
    return T


def rig(world_seed: int) -> Rig:
    rng = np.random.default_rng([int(world_seed), 1032])
    return Rig(
        true_from_nominal=_small_transform(rng, POSE_JITTER_M, POSE_JITTER_DEG),
        reported_from_true=_small_transform(rng, CALIB_ERROR_M, CALIB_ERROR_DEG),
        exposure=float(rng.uniform(0.85, 1.15)),
        gamma=float(rng.uniform(2.0, 2.4)),
        read_noise=float(rng.uniform(1.0, 3.5)),
        speckle=float(rng.uniform(0.12, 0.30)),
        cable_white=float(rng.uniform(0.78, 0.97)),
        foam_grey=float(rng.uniform(0.038, 0.060)),
        foam_holes=float(rng.uniform(0.32, 0.50)),
        cable_depth_kept=float(rng.uniform(0.60, 0.76)),
        foam_scatter_m=float(rng.uniform(0.0028, 0.0046)),
        elbow_out=tuple(float(x) for x in rng.uniform(0.05, 0.16, 2)),
        elbow_up=tuple(float(x) for x in rng.uniform(0.00, 0.12, 2)),
    )


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Zero-mean, unit-std noise correlated over about `cell` pixels (coarse noise upsampled)."""
    import cv2

    h, w = shape
    coarse = rng.normal(size=(h // cell + 2, w // cell + 2)).astype(np.float32)
    f = cv2.resize(coarse, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)[cell: cell + h, cell: cell + w]
    return (f - f.mean()) / max(float(f.std()), 1e-6)


def speckle(r: Rig, world_seed: int, shape: tuple[int, int]) -> np.ndarray:
    """The foam's fine texture as a multiplicative field: fixed for a cell (the foam and the
    camera do not move), so the same in every frame of a world seed."""
    rng = np.random.default_rng([int(world_seed), 64])
    return np.clip(1.0 + r.speckle * (0.6 * rng.standard_normal(shape, dtype=np.float32)
                                      + 0.4 * _smooth_field(rng, shape, 3)), 0.2, None).astype(np.float32)


def intensity(lum: np.ndarray, classes: np.ndarray, r: Rig, speckle_field: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The PhoXi's 8-bit grayscale texture from the rendered luminance (0..255, H x W, linear
    in albedo and light as MuJoCo draws it): the cell's exposure, the foam's fine speckle
    (fixed for the cell: the foam and the camera do not move), the driver's stretch to 8 bits
    and its gamma, read noise."""
    lin = np.clip(lum, 0, 255) * np.float32(r.exposure / 255.0)
    foam = (classes == FOAM) | (classes == CARDBOARD)
    lin = np.where(foam, lin * speckle_field, lin)
    x = np.clip(lin / np.float32(1.25), 0, 1) ** np.float32(1.0 / r.gamma)  # the stretch to 8 bits, gamma 1 / 2.2 or so
    out = 255.0 * x + rng.standard_normal(lum.shape, dtype=np.float32) * np.float32(r.read_noise)
    return np.clip(out, 0, 255).astype(np.uint8)


def depth(clean: np.ndarray, classes: np.ndarray, r: Rig, rng: np.random.Generator) -> np.ndarray:
    """The PhoXi's depth (metres, 0 where none) from the rendered depth: scatter, most on the
    dark foam, and holes where structured light returns nothing: the robot's shiny shapes,
    what lies off the table, patches of foam, and the cable's edges."""
    import cv2

    h, w = clean.shape
    foam = (classes == FOAM) | (classes == CARDBOARD)
    cable = (classes == CABLE) | (classes == PLUG)
    scatter = np.where(foam, np.float32(r.foam_scatter_m), np.float32(0.0012))
    noise = scatter * (0.55 * _smooth_field(rng, (h, w), 6) + 0.83 * rng.standard_normal((h, w), dtype=np.float32))
    d = clean + noise.astype(np.float32)
    holes = (classes == ROBOT) | (classes == FAR) | (classes == BACKGROUND)
    # foam: blotches where the dark surface returns too little light, and stray pixels
    blot = _smooth_field(rng, (h, w), 24) + 0.35 * _smooth_field(rng, (h, w), 5)
    holes |= foam & (blot > np.quantile(blot[foam], 1.0 - r.foam_holes) if foam.any() else False)
    # the cable: its edges (a thin, bright, curved surface) drop out first, then stray pixels
    inner = cv2.erode(cable.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    edge = cable & ~inner
    n_cable = int(cable.sum())
    if n_cable:
        drop = (1.0 - r.cable_depth_kept) * n_cable  # pixels to drop
        p_edge = min(0.9, drop / max(int(edge.sum()), 1))
        p_inner = max(0.0, (drop - p_edge * edge.sum()) / max(int(inner.sum()), 1))
        u = rng.random((h, w), dtype=np.float32)
        holes |= (edge & (u < p_edge)) | (inner & (u < p_inner))
    return np.where(holes, 0.0, d).astype(np.float32)
