"""`--source phoxi`: a Photoneo PhoXi (or any GigE Vision / GenTL 3D camera) through harvesters
and the vendor's GenTL producer (Photoneo's .cti, installed with PhoXi Control, not from pip:
point GENICAM_GENTL64_PATH at its folder or pass --cti).

The handshake with motion ("a frame at least as new as the motion"): the orchestrator asks for a
frame only after motion has replied that the move is done, so a frame *exposed after the request
arrived* is one of the world after the move. That is what this source gives: a triggered device
(TriggerMode On, TriggerSource Software) is triggered once per request, after what the stream
had buffered is thrown away; a device without a software trigger (a free-running one: genicam's
software camera) is started for the request and stopped after it, so no frame from before the
request is ever used. `captured_ns` is the host clock just before the trigger (or the start):
the exposure began no earlier. The request's min_state_seq and epoch are not checked: a camera
sees the world, not motion's numbers.

Decoding is by pixel format (FORMAT_ROLE): a 2D format is the intensity, a Coord3D format with
the z coordinate is the range; only the enabled components (`--components`, default Intensity
and Range, the PhoXi's) are sent, so each role comes once. Range is in the device's distance
unit (the PhoXi: millimetres), converted to metres; no range is depth 0 (unknown).
"""

from __future__ import annotations

import glob
import logging
import os
import time
from typing import NamedTuple

import numpy as np

from schemas import messages as m
from services.sensing.camera_file import Calibration
from services.sensing.frames import frame_message
from services.sensing.hardware import import_real, pick_device

log = logging.getLogger("sgtm.sensing")

# pixel format -> (role, how to read it); x and y planes of a point cloud are not needed
FORMAT_ROLE = {
    "Mono8": "intensity", "Mono10": "intensity", "Mono12": "intensity", "Mono16": "intensity",
    "RGB8": "intensity", "BGR8": "intensity", "RGBa8": "intensity", "BGRa8": "intensity",
    "Coord3D_C32f": "range", "Coord3D_C16": "range", "Coord3D_ABC32f": "range", "Coord3D_ABC32f_Planar": "range",
    "Coord3D_A32f": None, "Coord3D_B32f": None, "Coord3D_AC32f": None,
}
UNIT_M = {"Millimeter": 0.001, "Centimeter": 0.01, "Meter": 1.0, "Inch": 0.0254}


class Part(NamedTuple):
    """One component of a GenTL buffer, as harvesters gives it: its flat data."""
    data_format: str
    width: int
    height: int
    data: np.ndarray


def decode_parts(parts: list[Part], range_unit_m: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A buffer's components -> (image H x W x 1 or x 3 uint8, depth H x W float32 metres, 0
    where the device has no range or there is no Range component)."""
    by_role: dict[str, Part] = {}
    for p in parts:
        if p.data_format not in FORMAT_ROLE:
            raise ValueError(f"component of pixel format {p.data_format}: not one sensing decodes ({', '.join(FORMAT_ROLE)})")
        if (role := FORMAT_ROLE[p.data_format]) is None:
            continue
        if role in by_role:
            raise ValueError(f"two {role} components ({by_role[role].data_format}, {p.data_format}): enable only Intensity and Range")
        by_role[role] = p
    if "intensity" not in by_role:
        raise ValueError(f"no intensity component among {[p.data_format for p in parts]}")
    image = decode_intensity(by_role["intensity"])
    depth = np.zeros(image.shape[:2], np.float32)
    if (r := by_role.get("range")) is not None:
        depth = decode_range(r, range_unit_m)
        if depth.shape != image.shape[:2]:
            raise ValueError(f"range {depth.shape} does not match intensity {image.shape[:2]}")
    return image, depth


def decode_intensity(p: Part) -> np.ndarray:
    a = np.asarray(p.data)
    f = p.data_format
    if f.startswith("Mono"):
        g = a.reshape(p.height, p.width)
        if f != "Mono8":  # 10-16 bits: stretched to 8 with gamma 1/2.2, as the lab's driver did (REAL-CELL-NOTES)
            top = float(g.max()) or 1.0
            g = np.rint(255.0 * (g.astype(np.float32) / top) ** (1 / 2.2)).astype(np.uint8)
        return np.ascontiguousarray(g.astype(np.uint8)[..., None])
    rgb = a.reshape(p.height, p.width, 4 if f.endswith("a8") else 3)[..., :3]
    return np.ascontiguousarray(rgb[..., ::-1] if f.startswith("BGR") else rgb)


def decode_range(p: Part, unit_m: float) -> np.ndarray:
    a = np.asarray(p.data)
    n = p.width * p.height
    if p.data_format == "Coord3D_ABC32f":  # x, y, z interleaved
        z = a.reshape(n, 3)[:, 2]
    elif p.data_format == "Coord3D_ABC32f_Planar":  # an x plane, a y plane, a z plane
        z = a.reshape(3, n)[2]
    else:
        z = a.reshape(n)
    d = (z.astype(np.float32) * np.float32(unit_m)).reshape(p.height, p.width)
    d[~np.isfinite(d) | (d < 0)] = 0.0  # no measurement (NaN, or a negative invalid flag): unknown
    return d


def cti_files(cti: str | None) -> list[str]:
    if cti:
        if not os.path.isfile(cti):
            raise SystemExit(f"--cti {cti}: no such file")
        return [cti]
    found = sorted(f for d in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep) if d
                   for f in glob.glob(os.path.join(d, "*.cti")))
    if not found:
        raise SystemExit("no GenTL producer: set GENICAM_GENTL64_PATH to the folder of Photoneo's .cti "
                         "(installed with PhoXi Control) or pass --cti FILE")
    return found


def _read(nm, name: str):
    """A node's value, or None where the device has no such node or it is not readable now."""
    try:
        return getattr(nm, name).value if nm.has_node(name) else None
    except Exception:  # genicam's AccessException and friends
        return None


class PhoxiSensing:
    def __init__(self, calibration: Calibration, serial: str | None = None, cti: str | None = None,
                 components: tuple[str, ...] = ("Intensity", "Range"), range_unit_m: float | None = None,
                 timeout_s: float = 10.0):
        core = import_real("harvesters.core")
        self.cal, self.timeout_s = calibration, timeout_s
        self.h = core.Harvester()
        for f in cti_files(cti):
            self.h.add_file(f)
        self.h.update()
        infos = self.h.device_info_list
        self.ia = None
        try:
            i = pick_device([(str(d.serial_number), str(d.model)) for d in infos], serial)
        except SystemExit:
            self.h.reset()
            raise
        self.serial = str(infos[i].serial_number)
        self.ia = self.h.create(i)
        try:
            self._setup(components, range_unit_m)
        except BaseException:
            self.close()  # the producer is the process's: a half-made camera would hold it
            raise
        self.seq = 0
        log.info("phoxi %s (%s): %s, range unit %g m, intrinsics from the %s", self.serial, infos[i].model,
                 "software trigger" if self.triggered else "free-running (started per request)", self.unit_m,
                 "device" if self.device_K else "calibration file")

    def _setup(self, components: tuple[str, ...], range_unit_m: float | None) -> None:
        nm = self.nm = self.ia.remote_device.node_map
        self._enable(components)
        self.triggered = nm.has_node("TriggerSoftware") and nm.has_node("TriggerMode")
        if self.triggered:
            nm.TriggerMode.value = "On"
            nm.TriggerSource.value = "Software"
            self.ia.start()  # armed: nothing is exposed until a request triggers it
        unit = _read(nm, "Scan3dDistanceUnit")
        self.unit_m = range_unit_m if range_unit_m is not None else UNIT_M.get(unit, 0.001)  # the PhoXi's mm
        # SFNC's pinhole of the range camera, where the device gives it (in pixels)
        f, u, v = (_read(nm, n) for n in ("Scan3dFocalLength", "Scan3dPrincipalPointU", "Scan3dPrincipalPointV"))
        self.device_K = (float(f), float(f), float(u), float(v)) if None not in (f, u, v) and f else None

    def _enable(self, components: tuple[str, ...]) -> None:
        nm = self.nm
        if not nm.has_node("ComponentSelector"):
            return  # one component only: nothing to choose
        have = tuple(nm.ComponentSelector.symbolics)
        if missing := [c for c in components if c not in have]:
            raise SystemExit(f"the camera has no component {', '.join(missing)}; it has {', '.join(have)}")
        for c in have:
            nm.ComponentSelector.value = c
            if bool(nm.ComponentEnable.value) != (c in components):  # some are fixed (always on): leave those be
                nm.ComponentEnable.value = c in components

    def __call__(self, req: m.FrameRequest) -> m.CameraFrame:
        if self.triggered:
            while (old := self.ia.try_fetch(timeout=0.001)) is not None:
                old.queue()  # buffered before this request: a world from before the move, never used
            captured = time.time_ns()
            self.nm.TriggerSoftware.execute()
            parts = self._fetch()
        else:
            captured = time.time_ns()
            self.ia.start()
            try:
                parts = self._fetch()
            finally:
                self.ia.stop()
        image, depth = decode_parts(parts, self.unit_m)
        h, w = depth.shape
        K = self.device_K or self.cal.intrinsics_for(w, h)
        self.seq += 1
        return frame_message(self.seq, image, depth, K, self.cal.world_from_camera, f"phoxi:{self.serial}", captured)

    def _fetch(self) -> list[Part]:
        with self.ia.fetch(timeout=self.timeout_s) as buf:  # copies: the buffer goes back to the producer
            return [Part(c.data_format, c.width, c.height, np.array(c.data)) for c in buf.payload.components]

    def close(self) -> None:
        if self.ia is not None:
            if self.ia.is_acquiring():
                self.ia.stop()
            self.ia.destroy()
            self.ia = None
        self.h.reset()
