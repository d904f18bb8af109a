"""`python -m services.sensing --source mujoco|files`: one RGB-D CameraFrame per FrameRequest.

Source `mujoco` renders the latest world state the motion service published (waiting for one
at least as new as the request's `min_state_seq`); the same state renders the same frame. The
wait is bounded by what motion has published: motion publishes a state before it replies, so
the state a client asks for is here, or the next one in flight, within milliseconds; a request
for a state further ahead is refused at once, and the next one is waited for at most `wait_s`
(5 s), so no request holds sensing's one worker longer. A state of another motion epoch (a
motion service restarted: services/motion/service.py) replaces the latest whatever its number,
and a request of an epoch that is no longer the motion's is refused at once: its world is gone.
With `--live` it renders the newest state at each request whatever its number and epoch, as a
real camera captures the world as it is (a simulated cell whose state another process publishes:
tests/fake_cell.py, the fake YuMi controller's world).
Source `files` serves the images of a folder in name order, looping: `*.png`/`*.jpg` with an
optional depth beside each (`<stem>_depth.npy` in metres, or `<stem>_depth.png` in mm) and the
camera in `camera.json` ({"fx", "fy", "cx", "cy", "world_from_camera": 4x4}).
Sources `phoxi` and `realsense` are real cameras (services/sensing/phoxi_source.py,
realsense_source.py), with `--serial` and `--calibration FILE`: each request triggers a capture
after it arrived, never a frame buffered from before (motion replies before the orchestrator
asks, so the frame is of the world after the move).
`--calibration FILE` (what `sgtm calibrate camera` writes, or any file with those keys,
services/sensing/camera_file.py): the camera every frame carries; files reads it instead of
`camera.json`, mujoco gives it instead of the simulated PhoXi's own, and the real sources take
`world_from_camera` from it (and the intrinsics where the device gives none).
"""

from __future__ import annotations

import argparse
import atexit
import logging
import threading
from pathlib import Path

import numpy as np

from schemas import messages as m
from services.bus import Bus, run_service
from services.sensing.camera_file import read_calibration
from services.sensing.frames import frame_message

log = logging.getLogger("sgtm.sensing")


class SimSensing:
    def __init__(self, bus: Bus, width: int | None, height: int | None, camera: str = "phoxi", wait_s: float = 5.0,
                 calibration: str | None = None, live: bool = False):
        from services.world.world import World

        self.world = World()
        self.size, self.kind = (width, height), camera
        self.camera = None  # made in the thread that renders: a GL context belongs to one thread
        self.wait_s = wait_s
        self.latest: m.SimState | None = None
        self.cv = threading.Condition()
        self.seq = 0
        self.live = live  # a real camera's contract: the newest state whatever the request's number and epoch
        self.calibration = read_calibration(calibration) if calibration else None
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
        if self.live:  # the world as it is now, as a real camera captures it after the request came
            with self.cv:
                if not self.cv.wait_for(lambda: self.latest is not None, self.wait_s):
                    raise TimeoutError(f"no world state published within {self.wait_s:g} s")
            return self._render(self.latest)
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
        return self._render(state)

    def _render(self, state: m.SimState) -> m.CameraFrame:
        if self.camera is None:
            from services.world.camera import Camera

            self.camera = Camera(self.world, *self.size, kind=self.kind)
        size = self.calibration.size if self.calibration else None
        if size and size != (self.camera.width, self.camera.height):  # every request: never a frame with it
            raise ValueError(f"--calibration is of a {size[0]}x{size[1]} camera, the frames are "
                             f"{self.camera.width}x{self.camera.height}")
        self.world.set_state({k: a.numpy() for k, a in state.state.items()})
        # noise and lighting: a pure function of the state's render seed (the motion service
        # derives it from the world seed and the states since the reset)
        f = self.camera.render(seed=state.render_seed, world_seed=state.seed)
        self.seq += 1
        cal = self.calibration
        K, pose = (cal.K, cal.world_from_camera) if cal else (f.intrinsics, f.world_from_camera)
        return frame_message(self.seq, f.rgb, f.depth, K, pose, "mujoco")


class FileSensing:
    def __init__(self, folder: str, calibration: str | None = None):
        self.dir = Path(folder)
        if not self.dir.is_dir():
            raise SystemExit(f"--dir {folder}: no such folder")
        self.images = sorted(p for p in self.dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg") and not p.stem.endswith("_depth"))
        if not self.images:
            raise SystemExit(f"--dir {folder}: no .png or .jpg images")
        cal = read_calibration(calibration or self.dir / "camera.json")
        self.K, self.pose = cal.K, cal.world_from_camera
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
    p.add_argument("--source", choices=["mujoco", "files", "phoxi", "realsense"], default="mujoco",
                   help="phoxi, realsense: a real camera (pip install sgtm[real]; docs/real_cell.md)")
    p.add_argument("--camera", choices=["phoxi", "legacy"], default="phoxi",
                   help="source mujoco: the real cell's PhoXi (1032x772, default) or the earlier far-away camera")
    p.add_argument("--live", action="store_true",
                   help="source mujoco: render the newest world state at each request, as a real camera captures the "
                        "world as it is (no state-number handshake: tests/fake_cell.py's world behind the YuMi backend)")
    p.add_argument("--width", type=int, default=None, help="frame width (default: the camera's own)")
    p.add_argument("--height", type=int, default=None, help="frame height (default: the camera's own)")
    p.add_argument("--dir", default=None, help="folder of frames (source files)")
    p.add_argument("--serial", default=None, help="phoxi, realsense: the camera's serial number (default: the only one)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="the camera the frames carry, as `sgtm calibrate camera` writes it: files: instead of "
                        "DIR/camera.json; mujoco: instead of the simulated PhoXi's; phoxi, realsense (needed): "
                        "world_from_camera, and fx, fy, cx, cy where the camera gives none")
    p.add_argument("--cti", default=None, help="phoxi: the GenTL producer (default: the .cti files in GENICAM_GENTL64_PATH)")
    p.add_argument("--components", default="Intensity,Range", help="phoxi: the components to enable (default Intensity,Range)")
    p.add_argument("--range-unit", type=float, default=None,
                   help="phoxi: metres per range unit (default: the device's Scan3dDistanceUnit, else 0.001)")
    p.add_argument("--realsense-image", choices=["color", "infrared"], default="color",
                   help="realsense: the image depth comes with (infrared: grey, depth's own pixels)")


def make_handler(args, bus: Bus):
    if args.source == "files":
        if not args.dir:
            raise SystemExit("--source files needs --dir FOLDER")
        return FileSensing(args.dir, args.calibration)
    if args.source in ("phoxi", "realsense"):
        args.serial, args.cti = args.serial or None, args.cti or None  # empty (compose's unset variable): the default
        if not args.calibration:
            raise SystemExit(f"--source {args.source} needs --calibration FILE (world_from_camera)")
        if args.source == "realsense":
            from services.sensing.realsense_source import RealsenseSensing

            cam = RealsenseSensing(read_calibration(args.calibration, need_intrinsics=False), args.serial,
                                    args.width, args.height, args.realsense_image)
        else:
            from services.sensing.phoxi_source import PhoxiSensing

            # intrinsics: the device's where it gives them, else the file's (checked when a frame comes)
            cam = PhoxiSensing(read_calibration(args.calibration, need_intrinsics=False), args.serial, args.cti,
                               tuple(c for c in args.components.split(",") if c), args.range_unit)
        atexit.register(cam.close)  # the camera is released for the next process (a GigE device is one client's)
        return cam
    return SimSensing(bus, args.width, args.height, args.camera, calibration=args.calibration, live=args.live)


def main(argv: list[str] | None = None) -> int:
    return run_service("sensing", make_handler, description=__doc__, add_args=add_args, argv=argv)
