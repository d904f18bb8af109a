"""CameraFrame messages from arrays: what every frame source of the sensing service sends,
and the content digest a frame is referred to by (schemas.messages.FrameRef)."""

from __future__ import annotations

import hashlib

import numpy as np

from schemas import Array
from schemas import messages as m

MM = 0.001  # a depth of whole millimetres travels as uint16 counts of this (2 bytes a pixel, not 4)


def frame_message(seq: int, rgb: np.ndarray, depth: np.ndarray, K: tuple, pose: np.ndarray, source: str) -> m.CameraFrame:
    h, w = depth.shape
    d, unit = depth_on_wire(depth)
    f = m.CameraFrame(seq=seq, rgb=Array.of(rgb.astype(np.uint8)), depth=Array.of(d), depth_unit=unit,
                      intrinsics=m.Intrinsics(width=w, height=h, fx=K[0], fy=K[1], cx=K[2], cy=K[3]),
                      camera_pose=np.asarray(pose, float).tolist(), source=source)
    return with_digest(f)


def depth_on_wire(depth: np.ndarray) -> tuple[np.ndarray, float]:
    """Depth in metres as it travels: uint16 millimetres when every value is a whole millimetre
    below 65.5 m (a RealSense, a 16-bit PNG), so nothing the sensor had is lost; float32 metres
    otherwise (the PhoXi's and the simulated camera's sub-millimetre depth)."""
    d = np.asarray(depth, np.float32)
    if not d.size or not _whole_mm(d.ravel()[:: max(1, d.size // 2000)]):  # most sources fail on a sample, fast
        return d, 0.0
    return (np.rint(d / MM).astype(np.uint16), MM) if _whole_mm(d) else (d, 0.0)


def _whole_mm(d: np.ndarray) -> bool:
    """Every value a whole millimetre in [0, 65.535] m that comes back bit for bit as
    CameraFrame.depth_m computes it."""
    mm = np.rint(d.astype(np.float64) / MM)
    return bool(mm.min() >= 0 and mm.max() < 65536 and np.array_equal((mm * MM).astype(np.float32), d))


def digest(f: m.CameraFrame) -> str:
    """The frame's content hash: its sequence number, pixels, depth and intrinsics (BLAKE2b,
    128 bits; ~4 ms for a PhoXi frame, paid once, by the source)."""
    h = hashlib.blake2b(digest_size=16)
    K = f.intrinsics
    h.update(f"{f.seq}|{f.depth_unit!r}|{K.width}x{K.height}|{K.fx!r},{K.fy!r},{K.cx!r},{K.cy!r}|".encode())
    for a in (f.rgb, f.depth):
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.data)
    return h.hexdigest()


def with_digest(f: m.CameraFrame) -> m.CameraFrame:
    import msgspec

    return msgspec.structs.replace(f, digest=digest(f))
