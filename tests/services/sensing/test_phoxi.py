"""--source phoxi: decoding a PhoXi's buffer (Intensity + Range) from synthetic components, and
acquisition through harvesters from genicam's software camera producer (viky.cti), which has
no trigger and whose Range is a point cloud of its own: the PhoXi's trigger is not exercised."""

from __future__ import annotations

import json
import os
import time

import genicam
import numpy as np
import pytest

from schemas import messages as m
from services.sensing.camera_file import read_calibration
from services.sensing.hardware import pick_device
from services.sensing.phoxi_source import Part, PhoxiSensing, decode_parts

VIKY = os.path.join(os.path.dirname(genicam.__file__), "viky.cti")


def test_phoxi_layout_decodes_to_grey_and_metres():
    h, w = 4, 6
    grey = np.arange(h * w, dtype=np.uint16) * 100  # Mono16 texture
    xyz = np.zeros((h * w, 3), np.float32)
    xyz[:, 2] = 1000.0  # 1 m, in the PhoXi's millimetres
    xyz[3, 2] = np.nan  # no measurement
    xyz[4, 2] = 0.0
    image, depth = decode_parts([Part("Mono16", w, h, grey), Part("Coord3D_ABC32f", w, h, xyz.ravel())])
    assert image.shape == (h, w, 1) and image.dtype == np.uint8
    assert image[0, 0, 0] == 0 and image[-1, -1, 0] == 255  # stretched to 8 bits
    assert depth.dtype == np.float32 and depth.shape == (h, w)
    assert depth.flat[3] == 0 and depth.flat[4] == 0 and np.allclose(np.delete(depth.ravel(), [3, 4]), 1.0)


def test_planar_and_z_only_range_and_colour_intensity():
    h, w = 2, 3
    rgba = np.arange(h * w * 4, dtype=np.uint8)
    planes = np.concatenate([np.full(h * w, 9.0), np.full(h * w, 8.0), np.full(h * w, 500.0)]).astype(np.float32)
    image, depth = decode_parts([Part("RGBa8", w, h, rgba), Part("Coord3D_ABC32f_Planar", w, h, planes)])
    assert image.shape == (h, w, 3) and image[0, 0].tolist() == [0, 1, 2]
    assert np.allclose(depth, 0.5)
    image, depth = decode_parts([Part("Mono8", w, h, np.zeros(h * w, np.uint8)), Part("Coord3D_C32f", w, h, planes[-6:])],
                                range_unit_m=1.0)
    assert image.shape == (h, w, 1) and np.allclose(depth, 500.0)


def test_intensity_alone_is_depth_unknown_and_odd_layouts_are_refused():
    image, depth = decode_parts([Part("Mono8", 3, 2, np.full(6, 7, np.uint8))])
    assert image.shape == (2, 3, 1) and not depth.any()
    with pytest.raises(ValueError, match="two intensity"):
        decode_parts([Part("Mono8", 3, 2, np.zeros(6, np.uint8))] * 2)
    with pytest.raises(ValueError, match="not one sensing decodes"):
        decode_parts([Part("YUV422_8", 3, 2, np.zeros(12, np.uint8))])
    with pytest.raises(ValueError, match="no intensity"):
        decode_parts([Part("Coord3D_C32f", 3, 2, np.zeros(6, np.float32))])


def test_pick_device_by_serial():
    found = [("0", "Viky"), ("1", "Viky")]
    assert pick_device(found, "1") == 1
    assert pick_device(found[:1], None) == 0
    with pytest.raises(SystemExit, match=r"no camera with serial 7; found: 0 \(Viky\), 1 \(Viky\)"):
        pick_device(found, "7")
    with pytest.raises(SystemExit, match="several cameras: pass --serial"):
        pick_device(found, None)


def calibration(tmp_path, **extra):
    pose = np.eye(4)
    pose[2, 3] = 1.2
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps({"fx": 500.0, "fy": 500.0, "cx": 200.0, "cy": 200.0, "world_from_camera": pose.tolist(), **extra}))
    return read_calibration(p)


def test_calibration_intrinsics_scale_to_the_frame(tmp_path):
    cal = calibration(tmp_path, width=800, height=800)
    assert cal.intrinsics_for(400, 400) == (250.0, 250.0, 100.0, 100.0)
    assert cal.world_from_camera[2, 3] == 1.2


@pytest.mark.parametrize("components", [("Intensity",), ("Intensity", "Range")])
def test_viky_frames_are_captured_after_the_request(tmp_path, components):
    cam = PhoxiSensing(calibration(tmp_path), serial="1", cti=VIKY, components=components, timeout_s=5)
    try:
        assert not cam.triggered  # the software camera has no trigger: started per request
        for _ in range(2):
            received = time.time_ns()
            f = cam(m.FrameRequest(id="t:1", min_state_seq=3))
            assert f.captured_ns >= received  # exposed after the request: never a buffered frame
            assert f.source == "phoxi:1" and (f.intrinsics.width, f.intrinsics.height) == (400, 400)
            assert f.intrinsics.fx == 500.0 and f.camera_pose[2][3] == 1.2  # from the calibration file
            assert f.image().shape == (400, 400, 3) and f.digest
            assert f.depth_m().any() == ("Range" in components)  # intensity alone: depth unknown (0)
        assert f.seq == 2
    finally:
        cam.close()


def test_no_such_serial_lists_the_devices(tmp_path):
    with pytest.raises(SystemExit, match=r"no camera with serial SN9; found: 0 \(Viky\), 1 \(Viky\), 2 \(Viky\)"):
        PhoxiSensing(calibration(tmp_path), serial="SN9", cti=VIKY)


class FakeNode:
    def __init__(self, value=None, symbolics=(), on_execute=None):
        self.value, self.symbolics, self.on_execute = value, symbolics, on_execute

    def execute(self):
        self.on_execute()


class FakeBuffer:
    def __init__(self, stamp):
        self.stamp, self.queued = stamp, False
        c = type("C", (), {"data_format": "Mono8", "width": 2, "height": 1, "data": np.array([stamp % 200, 1], np.uint8)})
        self.payload = type("P", (), {"components": [c]})

    def queue(self):
        self.queued = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.queue()


class FakeTriggeredCamera:
    """What PhoxiSensing uses of harvesters, for a camera with a software trigger and a frame
    left in its stream from before the request (a PhoXi is not at hand)."""

    def __init__(self):
        self.stale = [FakeBuffer(1)]
        self.triggered_at: list[int] = []
        nodes = {"TriggerMode": FakeNode("Off"), "TriggerSource": FakeNode("Line0"),
                 "TriggerSoftware": FakeNode(on_execute=lambda: self.triggered_at.append(time.time_ns()))}
        self.remote_device = type("R", (), {"node_map": type("NM", (), {**nodes, "has_node": lambda _, n: n in nodes})()})()
        self.acquiring = False

    def start(self):
        self.acquiring = True

    def is_acquiring(self):
        return self.acquiring

    def try_fetch(self, timeout):
        return self.stale.pop() if self.stale else None

    def fetch(self, timeout):
        assert self.triggered_at and not self.stale, "fetched before the trigger or with a stale frame queued"
        return FakeBuffer(len(self.triggered_at))

    def stop(self):
        self.acquiring = False

    def destroy(self):
        pass


def test_a_triggered_camera_drops_what_it_buffered_and_triggers_per_request(tmp_path, monkeypatch):
    from services.sensing import phoxi_source

    cam_dev = FakeTriggeredCamera()
    info = type("I", (), {"serial_number": "SN1", "model": "PhoXi 3D Scanner M"})
    harvester = type("H", (), {"add_file": lambda s, f: None, "update": lambda s: None, "reset": lambda s: None,
                               "device_info_list": [info], "create": lambda s, i: cam_dev})
    monkeypatch.setattr(phoxi_source, "import_real", lambda name: type("core", (), {"Harvester": harvester}))
    cam = PhoxiSensing(calibration(tmp_path), cti=VIKY, components=("Intensity", "Range"))
    nm = cam_dev.remote_device.node_map
    assert cam.triggered and cam_dev.acquiring and (nm.TriggerMode.value, nm.TriggerSource.value) == ("On", "Software")
    received = time.time_ns()
    f = cam(m.FrameRequest(id="t:1"))
    assert len(cam_dev.triggered_at) == 1 and received <= f.captured_ns <= cam_dev.triggered_at[0]
    assert f.source == "phoxi:SN1" and f.rgb.numpy()[0, 0, 0] == 1 and not f.depth_m().any()
    cam.close()
    assert not cam_dev.acquiring


def test_the_service_arguments_make_a_phoxi_source(tmp_path):
    import argparse

    from services.sensing.service import add_args, make_handler

    calibration(tmp_path)
    p = argparse.ArgumentParser()
    add_args(p)
    args = p.parse_args(["--source", "phoxi", "--serial", "2", "--cti", VIKY, "--components", "Intensity",
                         "--calibration", str(tmp_path / "calibration.json")])
    cam = make_handler(args, bus=None)
    try:
        assert cam(m.FrameRequest(id="t:1")).source == "phoxi:2"
    finally:
        cam.close()
    with pytest.raises(SystemExit, match="needs --calibration"):
        make_handler(p.parse_args(["--source", "phoxi"]), bus=None)
