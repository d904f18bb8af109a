"""`sgtm calibrate camera --images DIR --poses FILE --out calibration.json`: the fixed camera's
intrinsics and pose in the robot's base frame from images of a ChArUco board that a gripper
holds (services/sensing/calibration.py does the math); `sgtm calibrate board --out board.png`:
the board to print.

The output has the keys services/sensing's camera.json and `sgtm perceive --camera` read
(fx, fy, cx, cy, world_from_camera) and more: width, height, dist, rms_px, the board's place in
the gripper, and per image how far the board the calibration predicts lies from the one seen.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
GOOD_VIEWS = 10  # what the test on rendered views used (12): fewer still solve, worse


def _board_args(p: argparse.ArgumentParser) -> None:
    from services.sensing.calibration import Board

    b = Board()
    p.add_argument("--board", default=f"{b.squares_x}x{b.squares_y}", metavar="NXxNY",
                   help=f"the board: squares across x squares down (default {b.squares_x}x{b.squares_y})")
    p.add_argument("--square", type=float, default=b.square_m, metavar="M", help=f"a square's side in metres, as printed (default {b.square_m})")
    p.add_argument("--marker", type=float, default=b.marker_m, metavar="M", help=f"a marker's side in metres (default {b.marker_m})")
    p.add_argument("--dictionary", default=b.dictionary, help=f"the ArUco dictionary (default {b.dictionary})")


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="hand-eye calibration of the fixed camera from a gripper-held ChArUco board")
    verbs = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    c = verbs.add_parser("camera", help="intrinsics and world_from_camera from images of the board and the gripper's poses",
                         description="Images are matched to poses by sorted file name: the k-th image (by name) is the "
                                     "k-th pose of the list.")
    c.add_argument("--images", required=True, metavar="DIR", help=f"folder of the board's images ({', '.join(IMAGE_SUFFIXES)})")
    c.add_argument("--poses", required=True, metavar="FILE",
                   help='JSON list, one per image in sorted file-name order: the gripper\'s pose in the robot base frame, '
                        '{"position": [x, y, z] (m), "quaternion": [w, x, y, z]}')
    c.add_argument("--out", required=True, metavar="FILE", help="the calibration JSON to write")
    _board_args(c)
    c.add_argument("--no-distortion", action="store_true", help="fit a pinhole camera (no k1 k2 p1 p2)")
    c.add_argument("--method", default="PARK", choices=["TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS"],
                   help="cv2.calibrateHandEye's method (default PARK)")
    b = verbs.add_parser("board", help="write the ChArUco board's image, to print at --square metres a square")
    b.add_argument("--out", required=True, metavar="PNG")
    b.add_argument("--px-per-square", type=int, default=200)
    _board_args(b)


def _board(args):
    from services.sensing.calibration import Board, CalibrationError

    try:
        nx, ny = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise CalibrationError(f"--board {args.board!r}: expected NXxNY, e.g. 9x7") from None
    if nx < 3 or ny < 3 or not 0 < args.marker < args.square:
        raise CalibrationError("the board needs at least 3x3 squares and 0 < --marker < --square")
    return Board(nx, ny, args.square, args.marker, args.dictionary)


def _camera(args) -> int:
    import cv2

    from services.sensing import calibration as cal

    folder = Path(args.images)
    if not folder.is_dir():
        raise cal.CalibrationError(f"--images {folder}: no such folder")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith("_depth"))
    if not paths:
        raise cal.CalibrationError(f"--images {folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    try:
        poses = cal.parse_poses(json.loads(Path(args.poses).read_text()))
    except (OSError, json.JSONDecodeError) as e:
        raise cal.CalibrationError(f"--poses {args.poses}: {type(e).__name__}: {e}") from None
    if len(poses) != len(paths):
        raise cal.CalibrationError(f"--poses {args.poses}: {len(poses)} poses but {len(paths)} images in {folder} (matched by sorted name)")
    greys = []
    for p in paths:
        g = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise cal.CalibrationError(f"{p}: not a readable image")
        greys.append(g)
    result = cal.calibrate(greys, poses, _board(args), [p.name for p in paths], not args.no_distortion, args.method)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    t = result["world_from_camera"]
    print(f"sgtm calibrate camera: {len(result['images_used'])} of {len(paths)} images used, "
          f"fx {result['fx']:.1f} fy {result['fy']:.1f} cx {result['cx']:.1f} cy {result['cy']:.1f}, "
          f"reprojection {result['rms_px']:.3f} px; camera at ({t[0][3]:.4f}, {t[1][3]:.4f}, {t[2][3]:.4f}) m; "
          f"board residual {result['residual_mm_rms']:.2f} mm, {result['residual_deg_rms']:.3f} deg RMS -> {args.out}")
    if result["images_skipped"]:
        print(f"  board not found in: {', '.join(result['images_skipped'])}")
    if len(result["images_used"]) < GOOD_VIEWS:
        print(f"  only {len(result['images_used'])} views: {GOOD_VIEWS} or more, tilted 20-45 degrees about different "
              "axes, give a calibration within 2 mm and 0.5 degree (docs/real_cell.md)")
    return 0


def run(args: argparse.Namespace) -> int:
    from services.sensing.calibration import CalibrationError

    try:
        if args.what == "board":
            import cv2

            board = _board(args)
            cv2.imwrite(args.out, board.image(args.px_per_square))
            print(f"sgtm calibrate board: {args.out}: {board.squares_x}x{board.squares_y} {board.dictionary}; print it "
                  f"so that a square is {board.square_m * 1000:g} mm (the board {board.squares_x * board.square_m * 1000:g} x "
                  f"{board.squares_y * board.square_m * 1000:g} mm)")
            return 0
        return _camera(args)
    except CalibrationError as e:
        print(f"sgtm calibrate {args.what}: {e}", file=sys.stderr)
        return 2
