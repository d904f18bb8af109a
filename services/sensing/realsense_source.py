"""`--source realsense`: an Intel RealSense through pyrealsense2 (`pip install sgtm[real]`).

Depth (z16 counts of the device's depth scale) is aligned onto the colour image's pixels, or
served with the left infrared image, which shares depth's pixels (`--realsense-image infrared`:
a grey texture like the PhoXi's). Intrinsics are the device's (of the image depth is aligned
to); the calibration file gives world_from_camera.

The handshake with motion: the camera streams, so frames queue up; for each request those
already queued are thrown away and the first frame whose capture time (the device's global,
host-synchronised clock) is at or after the request's arrival is used. Where the device's
clock is not the host's (`hardware_clock`), the frame after the first new one is used: the
first may have been exposing when the request came. No bag file or device was at hand to test
this class: only its decoding and frame choice are tested.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from schemas import messages as m
from services.sensing.camera_file import Calibration
from services.sensing.frames import frame_message
from services.sensing.hardware import import_real, pick_device

log = logging.getLogger("sgtm.sensing")


def decode_realsense(depth_counts: np.ndarray, depth_scale: float, image: np.ndarray,
                     image_format: str = "rgb8") -> tuple[np.ndarray, np.ndarray]:
    """(image H x W x 3 or x 1 uint8, depth H x W float32 metres, 0 unknown) from a RealSense
    depth frame (uint16 counts of `depth_scale` metres) and an image of the same pixels: colour
    (rgb8, bgr8, rgba8) or infrared (y8, y16)."""
    d = np.asarray(depth_counts)
    if d.dtype != np.uint16:
        raise ValueError(f"depth of {d.dtype}: a RealSense's is z16 (uint16)")
    depth = d.astype(np.float32) * np.float32(depth_scale)  # 0 counts stay 0: unknown
    a = np.asarray(image)
    if image_format in ("rgb8", "bgr8", "rgba8"):
        img = a[..., :3][..., ::-1] if image_format == "bgr8" else a[..., :3]
    elif image_format == "y8":
        img = a.reshape(a.shape[0], a.shape[1])[..., None]
    elif image_format == "y16":  # stretched to 8 bits
        top = float(a.max()) or 1.0
        img = np.rint(255.0 * a.astype(np.float32) / top).astype(np.uint8).reshape(a.shape[0], a.shape[1])[..., None]
    else:
        raise ValueError(f"image format {image_format}: not one sensing decodes (rgb8, bgr8, rgba8, y8, y16)")
    if img.shape[:2] != depth.shape:
        raise ValueError(f"image {img.shape[:2]} does not match depth {depth.shape}: align depth to it first")
    return np.ascontiguousarray(img.astype(np.uint8)), depth


def after_request(timestamp_ms: float, host_clock: bool, received_ns: int) -> bool:
    """Whether a frame of this timestamp was captured at or after the request arrived; a frame
    of a device clock cannot tell (the caller then skips one)."""
    return host_clock and timestamp_ms * 1e6 >= received_ns


class RealsenseSensing:
    def __init__(self, calibration: Calibration, serial: str | None = None, width: int | None = None,
                 height: int | None = None, image: str = "color", fps: int = 30, timeout_s: float = 5.0):
        rs = self.rs = import_real("pyrealsense2")
        self.cal, self.timeout_ms = calibration, int(timeout_s * 1000)
        devs = list(rs.context().query_devices())
        found = [(d.get_info(rs.camera_info.serial_number), d.get_info(rs.camera_info.name)) for d in devs]
        self.serial = found[pick_device(found, serial)][0]
        w, h = width or 640, height or 480
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
        if image == "infrared":
            cfg.enable_stream(rs.stream.infrared, 1, w, h, rs.format.y8, fps)
            self.align, self.format = None, "y8"
        else:
            cfg.enable_stream(rs.stream.color, w, h, rs.format.rgb8, fps)
            self.align, self.format = rs.align(rs.stream.color), "rgb8"
        self.image = image
        self.pipe = rs.pipeline()
        profile = self.pipe.start(cfg)
        self.scale = profile.get_device().first_depth_sensor().get_depth_scale()
        self.seq = 0
        log.info("realsense %s: %dx%d %s, depth scale %g m", self.serial, w, h, image, self.scale)

    def _next(self, received_ns: int):
        rs = self.rs
        while self.pipe.poll_for_frames():
            pass  # queued before this request
        skip_one = None
        while True:
            fs = self.pipe.wait_for_frames(self.timeout_ms)
            host = fs.get_frame_timestamp_domain() in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time)
            if after_request(fs.get_timestamp(), host, received_ns):
                return fs, int(fs.get_timestamp() * 1e6)
            if not host:
                if skip_one is not None:
                    return fs, received_ns  # exposed after the request, at a time the host cannot tell closer
                skip_one = fs

    def __call__(self, req: m.FrameRequest) -> m.CameraFrame:
        received = time.time_ns()
        fs, captured = self._next(received)
        if self.align is not None:
            fs = self.align.process(fs)
        img_frame = fs.get_infrared_frame(1) if self.image == "infrared" else fs.get_color_frame()
        image, depth = decode_realsense(np.asanyarray(fs.get_depth_frame().get_data()), self.scale,
                                        np.asanyarray(img_frame.get_data()), self.format)
        i = img_frame.profile.as_video_stream_profile().intrinsics
        self.seq += 1
        return frame_message(self.seq, image, depth, (i.fx, i.fy, i.ppx, i.ppy), self.cal.world_from_camera,
                             f"realsense:{self.serial}", captured)

    def close(self) -> None:
        if self.pipe is not None:
            self.pipe.stop()
            self.pipe = None
