"""`python -m services.sensing --source mujoco|files`: one RGB-D CameraFrame per FrameRequest.

Source `mujoco` renders the latest world state the motion service published (waiting for one
at least as new as the request's `min_state_seq`); the same state renders the same frame. The
wait is bounded by what motion has published: motion publishes a state before it replies, so
the state a client asks for is here, or the next one in flight, within milliseconds; a request
for a state further ahead is refused at once, and the next one is waited for at most `wait_s`
(5 s), so no request holds sensing's one worker longer. A state of another motion epoch (a
motion service restarted: services/motion/service.py) replaces the latest whatever its number,
and a request of an epoch that is no longer the motion's is refused at once: its world is gone.
Source `files` serves the images of a folder in name order, looping: `*.png`/`*.jpg` with an
optional depth beside each (`<stem>_depth.npy` in metres, or `<stem>_depth.png` in mm) and the
camera in `camera.json` ({"fx", "fy", "cx", "cy", "world_from_camera": 4x4}).
`--calibration FILE` (what `sgtm calibrate camera` writes, or any file with those keys): the
camera every frame carries, for either source: files reads it instead of `camera.json`; mujoco
gives it instead of the simulated PhoXi's own (the calibration a simulated cell's rig gets).
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from pathlib import Path

import numpy as np

from schemas import messages as m
from services.bus import Bus, run_service
from services.sensing.frames import frame_message

log = logging.getLogger("sgtm.sensing")


def read_camera(path: Path) -> tuple[tuple, np.ndarray, tuple | None]:
    """(fx, fy, cx, cy), world_from_camera and (width, height) or None of a camera.json or a
    calibration file; a bad file is a one-line SystemExit."""
    try:
        c = json.loads(Path(path).read_text())
        K = tuple(float(c[k]) for k in ("fx", "fy", "cx", "cy"))
        pose = np.asarray(c.get("world_from_camera", np.eye(4)), float)
        if pose.shape != (4, 4):
            raise ValueError(f"world_from_camera is {pose.shape}, not 4 x 4")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"{path}: not a camera file (fx, fy, cx, cy, world_from_camera): {type(e).__name__}: {e}") from None
    size = (int(c["width"]), int(c["height"])) if "width" in c and "height" in c else None
    return K, pose, size


class SimSensing:
    def __init__(self, bus: Bus, width: int | None, height: int | None, camera: str = "phoxi", wait_s: float = 5.0,
                 calibration: str | None = None):
        from services.world.world import World

        self.world = World()
        self.size, self.kind = (width, height), camera
        self.camera = None  # made in the thread that renders: a GL context belongs to one thread
        self.wait_s = wait_s
        self.latest: m.SimState | None = None
        self.cv = threading.Condition()
        self.seq = 0
        self.calibration = read_camera(Path(calibration)) if calibration else None
        bus.subscribe_typed("motion", "state", self._on_state)  # a payload that does not decode is logged, dropped

    def _on_state(self, state: m.SimState) -> None:
        with self.cv:
            # a new epoch is a restarted motion service: its (lower) numbers count from its own start
            if self.latest is None or state.epoch != self.latest.epoch or state.seq >= self.latest.seq:
                self.latest = state
            self.cv.notify_all()

    def _gone(self, req: m.FrameRequest) -> bool:
        return bool(req.epoch) and self.latest is not None and self.latest.epoch != req.epoch

    def __call__(self, req: m.FrameRequest) -> m.CameraFrame:
        with self.cv:
            newest = self.latest.seq if self.latest is not None else 0
            if not self._gone(req) and req.min_state_seq > newest + 1:  # not even in flight: waiting would only hold the worker
                raise ValueError(f"no world state >= {req.min_state_seq} is coming: motion has published up to "
                                 f"{newest or 'none yet'} (a client asks for the state_seq of a motion's reply)")
            ok = self.cv.wait_for(lambda: self._gone(req) or (self.latest is not None and self.latest.seq >= req.min_state_seq),
                                  self.wait_s)
            state = self.latest
            if self._gone(req):
                raise ValueError(f"motion restarted: its world (epoch {state.epoch}) is not the one of the request "
                                 f"(epoch {req.epoch}), which is gone")
        if not ok:
            have = "none" if state is None else state.seq
            raise TimeoutError(f"no world state >= {req.min_state_seq} from motion within {self.wait_s:g} s (have {have})")
        if self.camera is None:
            from services.world.camera import Camera

            self.camera = Camera(self.world, *self.size, kind=self.kind)
            size = self.calibration[2] if self.calibration else None
            if size and size != (self.camera.width, self.camera.height):
                raise ValueError(f"--calibration is of a {size[0]}x{size[1]} camera, the frames are "
                                 f"{self.camera.width}x{self.camera.height}")
        self.world.set_state({k: a.numpy() for k, a in state.state.items()})
        # noise and lighting: a pure function of the state's render seed (the motion service
        # derives it from the world seed and the states since the reset)
        f = self.camera.render(seed=state.render_seed, world_seed=state.seed)
        self.seq += 1
        K, pose = (self.calibration[0], self.calibration[1]) if self.calibration else (f.intrinsics, f.world_from_camera)
        return frame_message(self.seq, f.rgb, f.depth, K, pose, "mujoco")


class FileSensing:
    def __init__(self, folder: str, calibration: str | None = None):
        self.dir = Path(folder)
        if not self.dir.is_dir():
            raise SystemExit(f"--dir {folder}: no such folder")
        self.images = sorted(p for p in self.dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg") and not p.stem.endswith("_depth"))
        if not self.images:
            raise SystemExit(f"--dir {folder}: no .png or .jpg images")
        cam = Path(calibration) if calibration else self.dir / "camera.json"
        if not cam.exists():
            raise SystemExit(f"{cam}: missing (fx, fy, cx, cy, world_from_camera)")
        self.K, self.pose, _ = read_camera(cam)
        self.i = 0

    def __call__(self, req: m.FrameRequest) -> m.CameraFrame:
        import cv2

        path = self.images[self.i % len(self.images)]
        self.i += 1
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        depth = np.zeros(rgb.shape[:2], np.float32)
        if (d := path.with_name(path.stem + "_depth.npy")).exists():
            depth = np.load(d).astype(np.float32)
        elif (d := path.with_name(path.stem + "_depth.png")).exists():
            depth = cv2.imread(str(d), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{d}: depth {depth.shape} does not match image {rgb.shape[:2]}")
        return frame_message(self.i, rgb, depth, self.K, self.pose, f"files:{path.name}")


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", choices=["mujoco", "files"], default="mujoco")
    p.add_argument("--camera", choices=["phoxi", "legacy"], default="phoxi",
                   help="source mujoco: the real cell's PhoXi (1032x772, default) or the earlier far-away camera")
    p.add_argument("--width", type=int, default=None, help="frame width (default: the camera's own)")
    p.add_argument("--height", type=int, default=None, help="frame height (default: the camera's own)")
    p.add_argument("--dir", default=None, help="folder of frames (source files)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="the camera the frames carry (intrinsics, world_from_camera): `sgtm calibrate camera`'s output; "
                        "source files: instead of DIR/camera.json, source mujoco: instead of the simulated PhoXi's")


def make_handler(args, bus: Bus):
    if args.source == "files":
        if not args.dir:
            raise SystemExit("--source files needs --dir FOLDER")
        return FileSensing(args.dir, args.calibration)
    return SimSensing(bus, args.width, args.height, args.camera, calibration=args.calibration)


def main(argv: list[str] | None = None) -> int:
    return run_service("sensing", make_handler, description=__doc__, add_args=add_args, argv=argv)
