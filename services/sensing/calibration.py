"""Hand-eye calibration of the fixed overhead camera from images of a ChArUco board that a
gripper holds (eye-to-hand): the camera's intrinsics from the board's corners
(`cv2.aruco.CharucoDetector`, `cv2.calibrateCamera`), then `world_from_camera` from the
gripper's poses and the board's pose in each image (`cv2.calibrateHandEye`). The board's
place in the gripper is not needed: the calibration finds it too.

Conventions as in services/world/camera.py: `world_from_camera` is the OpenCV camera frame
(x right, y down, z forward) in the robot's base (world) frame; poses are a position in metres
and a quaternion w first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_VIEWS = 3  # hand-eye needs at least 3 poses (two relative rotations about different axes)
MIN_CORNERS = 6  # corners an image needs to count: fewer give a poor board pose


class CalibrationError(ValueError):
    """Bad input: no images, too few board detections, poses that do not match."""


@dataclass(frozen=True)
class Board:
    squares_x: int = 9
    squares_y: int = 7
    square_m: float = 0.025
    marker_m: float = 0.019
    dictionary: str = "DICT_5X5_100"

    def cv(self):
        import cv2

        if not hasattr(cv2.aruco, self.dictionary):
            raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def image(self, px_per_square: int = 120):
        """The board to print (or to texture a simulated one with): no margin, the squares' edge is the image's."""
        return self.cv().generateImage((self.squares_x * px_per_square, self.squares_y * px_per_square), marginSize=0)


# --- small rigid-transform helpers ----------------------------------------------------------
def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose_matrix(position, quat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = quat_to_matrix(quat), np.asarray(position, float)
    return T


def rt_matrix(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.ravel(t)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    return rt_matrix(T[:3, :3].T, -T[:3, :3].T @ T[:3, 3])


def angle_deg(R: np.ndarray) -> float:
    """The rotation angle of R (degrees)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def mean_transform(Ts) -> np.ndarray:
    """The mean of rigid transforms that should agree: the rotation nearest the mean of the
    matrices (SVD), the mean translation."""
    M = sum(T[:3, :3] for T in Ts)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    return rt_matrix(R, np.mean([T[:3, 3] for T in Ts], axis=0))


# --- the steps ------------------------------------------------------------------------------
def detect(gray: np.ndarray, board: Board, detector=None):
    """The board's corners in one image: (object points (N, 3), image points (N, 2)), or None
    where fewer than MIN_CORNERS were found."""
    import cv2

    detector = detector or cv2.aruco.CharucoDetector(board.cv())
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    obj, img = detector.getBoard().matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


def intrinsics(views, size: tuple[int, int], distortion: bool = True):
    """K (3 x 3), distortion (k1 k2 p1 p2 k3), RMS reprojection (px) over `views` (object, image
    points per image); `size` is (width, height). k3 stays 0: a few views cannot pin it down."""
    import cv2

    flags = cv2.CALIB_FIX_K3 if distortion else (cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3
                                                 | cv2.CALIB_ZERO_TANGENT_DIST)
    w, h = size
    K0 = np.array([[w, 0, (w - 1) / 2], [0, w, (h - 1) / 2], [0, 0, 1.0]])
    rms, K, dist, _, _ = cv2.calibrateCamera([o for o, _ in views], [i for _, i in views], (w, h), K0, np.zeros(5),
                                             flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    return K, dist.ravel(), float(rms)


def board_pose(view, K, dist) -> np.ndarray:
    """camera_from_board (4 x 4) of one view."""
    import cv2

    ok, rvec, tvec = cv2.solvePnP(view[0], view[1], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP failed on a board view")
    return rt_matrix(cv2.Rodrigues(rvec)[0], tvec)


def hand_eye(world_from_gripper, camera_from_board, method: str = "PARK"):
    """Eye-to-hand: world_from_camera and gripper_from_board from matched poses.
    `cv2.calibrateHandEye` solves eye-in-hand (camera on the gripper); given the gripper's
    inverted poses (gripper_from_world) its answer is the fixed camera in the world."""
    import cv2

    g_w = [inv(T) for T in world_from_gripper]
    X = cv2.calibrateHandEye([T[:3, :3] for T in g_w], [T[:3, 3] for T in g_w],
                             [T[:3, :3] for T in camera_from_board], [T[:3, 3] for T in camera_from_board],
                             method=getattr(cv2, f"CALIB_HAND_EYE_{method}"))
    world_from_camera = rt_matrix(*X)
    gripper_from_board = mean_transform([inv(W) @ world_from_camera @ C for W, C in zip(world_from_gripper, camera_from_board)])
    return world_from_camera, gripper_from_board


def residuals(world_from_camera, gripper_from_board, world_from_gripper, camera_from_board, views, K, dist):
    """Per view: how far the board the calibration predicts (camera_from_world @ world_from_gripper
    @ gripper_from_board) lies from the one seen: translation (mm), rotation (deg), and the
    reprojection of its corners (px RMS)."""
    import cv2

    out = []
    c_w = inv(world_from_camera)
    for W, C, (obj, img) in zip(world_from_gripper, camera_from_board, views):
        P = c_w @ W @ gripper_from_board
        D = inv(C) @ P
        uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(P[:3, :3])[0], P[:3, 3], K, dist)
        out.append({"mm": float(1000 * np.linalg.norm(D[:3, 3])), "deg": angle_deg(D[:3, :3]),
                    "px": float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - img) ** 2, axis=1))))})
    return out


def calibrate(grays, world_from_gripper, board: Board, names=None, distortion: bool = True, method: str = "PARK") -> dict:
    """The whole calibration from grey images and the gripper's poses (matched by index):
    the dict `sgtm calibrate camera` writes (keys as services/sensing's camera.json, and more)."""
    import cv2

    if not grays:
        raise CalibrationError("no images")
    if len(grays) != len(world_from_gripper):
        raise CalibrationError(f"{len(grays)} images but {len(world_from_gripper)} poses")
    names = list(names or [str(i) for i in range(len(grays))])
    sizes = {g.shape[:2] for g in grays}
    if len(sizes) != 1:
        raise CalibrationError(f"images of different sizes: {sorted(sizes)}")
    h, w = sizes.pop()
    detector = cv2.aruco.CharucoDetector(board.cv())
    found = [detect(g, board, detector) for g in grays]
    used = [i for i, v in enumerate(found) if v is not None]
    if len(used) < MIN_VIEWS:
        raise CalibrationError(f"the board ({board.squares_x}x{board.squares_y} {board.dictionary}) was found in "
                               f"{len(used)} of {len(grays)} images; at least {MIN_VIEWS} are needed")
    views = [found[i] for i in used]
    K, dist, rms = intrinsics(views, (w, h), distortion)
    C = [board_pose(v, K, dist) for v in views]
    W = [np.asarray(world_from_gripper[i], float) for i in used]
    world_from_camera, gripper_from_board = hand_eye(W, C, method)
    res = residuals(world_from_camera, gripper_from_board, W, C, views, K, dist)
    return {
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
        "width": int(w), "height": int(h), "dist": [float(x) for x in dist], "rms_px": rms,
        "world_from_camera": world_from_camera.tolist(),
        "gripper_from_board": gripper_from_board.tolist(),
        "method": method,
        "board": {"squares_x": board.squares_x, "squares_y": board.squares_y, "square_m": board.square_m,
                  "marker_m": board.marker_m, "dictionary": board.dictionary},
        "images_used": [names[i] for i in used],
        "images_skipped": [names[i] for i in range(len(grays)) if found[i] is None],
        "residuals": [{"image": names[i], "corners": len(views[k][0]), **r} for k, (i, r) in enumerate(zip(used, res))],
        "residual_mm_rms": float(np.sqrt(np.mean([r["mm"] ** 2 for r in res]))),
        "residual_deg_rms": float(np.sqrt(np.mean([r["deg"] ** 2 for r in res]))),
    }


def parse_poses(data) -> list[np.ndarray]:
    """The poses file's content: a JSON list, one gripper pose per image, each
    {"position": [x, y, z], "quaternion": [w, x, y, z]} (metres, the robot's base frame)."""
    if not isinstance(data, list):
        raise CalibrationError("poses: expected a JSON list of {\"position\": [x, y, z], \"quaternion\": [w, x, y, z]}")
    out = []
    for k, p in enumerate(data):
        try:
            pos, q = np.asarray(p["position"], float), np.asarray(p["quaternion"], float)
        except (TypeError, KeyError, ValueError) as e:
            raise CalibrationError(f"poses[{k}]: needs \"position\" and \"quaternion\" lists of numbers ({type(e).__name__}: {e})") from None
        if pos.shape != (3,) or q.shape != (4,) or not np.all(np.isfinite(np.r_[pos, q])) or np.linalg.norm(q) < 1e-9:
            raise CalibrationError(f"poses[{k}]: position must be 3 numbers and quaternion 4 (w x y z), not zero")
        out.append(pose_matrix(pos, q))
    return out


def matrix_to_quat(R: np.ndarray) -> list[float]:
    """w-first unit quaternion of a rotation matrix (for writing poses files)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, float).ravel())
    return [float(x) for x in q]
