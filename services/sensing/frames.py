"""CameraFrame messages from arrays: what every frame source of the sensing service sends,
and the content digest a frame is referred to by (schemas.messages.FrameRef)."""

from __future__ import annotations

import hashlib

import msgspec
import numpy as np

from schemas import Array
from schemas import messages as m

MM = 0.001  # whole-millimetre depth (a RealSense, a 16-bit PNG) travels as uint16 counts of this
TENTH_MM = 0.0001  # any other depth up to 6.55 m as counts of this: rounding of at most 0.05 mm


def frame_message(seq: int, rgb: np.ndarray, depth: np.ndarray, K: tuple, pose: np.ndarray, source: str,
                  captured_ns: int = 0) -> m.CameraFrame:
    h, w = depth.shape
    d, unit = depth_on_wire(depth)
    f = m.CameraFrame(seq=seq, rgb=Array.of(image_on_wire(rgb)), depth=Array.of(d), depth_unit=unit,
                      intrinsics=m.Intrinsics(width=w, height=h, fx=K[0], fy=K[1], cx=K[2], cy=K[3]),
                      camera_pose=np.asarray(pose, float).tolist(), source=source, captured_ns=captured_ns)
    return with_digest(f)


def image_on_wire(rgb: np.ndarray) -> np.ndarray:
    """The image as it travels: one channel when all three are the same (the PhoXi's grey
    texture comes copied into three: REAL-CELL-NOTES), a third of the bytes, nothing lost."""
    a = np.asarray(rgb, np.uint8)
    if a.ndim == 3 and a.shape[2] == 3 and np.array_equal(a[..., 0], a[..., 1]) and np.array_equal(a[..., 0], a[..., 2]):
        return np.ascontiguousarray(a[..., :1])
    return a


def depth_on_wire(depth: np.ndarray) -> tuple[np.ndarray, float]:
    """Depth in metres as it travels: uint16 counts (2 bytes a pixel, not 4), of 1 mm when every
    value is a whole millimetre (nothing lost), else of 0.1 mm. Rounding to 0.1 mm loses nothing
    a depth camera has: the PhoXi's depth scatters ~3.7 mm on the foam (REAL-CELL-NOTES), the
    simulated one's as much, 70 times the rounding's worst. Beyond 6.55 m: float32 metres."""
    d = np.asarray(depth, np.float32)
    if not d.size or d.min() < 0 or d.max() >= 65535 * TENTH_MM:
        return d, 0.0
    unit = MM if _on_grid(d.ravel()[:: max(1, d.size // 2000)], MM) and _on_grid(d, MM) else TENTH_MM
    return np.rint(d / np.float32(unit)).astype(np.uint16), unit


def _on_grid(d: np.ndarray, unit: float) -> bool:
    """Every value a whole number of `unit`s, to float32's own rounding."""
    q = d / np.float32(unit)
    return bool(np.all(np.abs(q - np.rint(q)) < 1e-3))


def sensed(f: m.CameraFrame) -> m.CameraFrame:
    """A frame as the sensing service sends it (image and depth on the wire, its digest), from
    one made otherwise (the held-out states `sgtm eval perception` keeps)."""
    if f.depth_unit == 0.0 and f.depth.dtype == "<f4":
        d, unit = depth_on_wire(f.depth.numpy())
        f = msgspec.structs.replace(f, depth=Array.of(d), depth_unit=unit, digest="")
    if f.rgb.shape[-1] == 3 and (grey := image_on_wire(f.rgb.numpy())).shape[-1] == 1:
        f = msgspec.structs.replace(f, rgb=Array.of(grey), digest="")
    return f if f.digest else with_digest(f)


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
    return msgspec.structs.replace(f, digest=digest(f))
