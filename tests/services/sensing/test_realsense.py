"""--source realsense: decoding and frame choice on synthetic arrays. pyrealsense2's wheel needs
libusb and a device or a bag file to stream, none of which a test machine has: RealsenseSensing
itself is not exercised here."""

from __future__ import annotations

import numpy as np
import pytest

from services.sensing.realsense_source import after_request, decode_realsense


def test_depth_counts_to_metres_with_colour():
    counts = np.array([[0, 1000], [2500, 65535]], np.uint16)
    rgb = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    image, depth = decode_realsense(counts, 0.001, rgb, "rgb8")
    assert depth.dtype == np.float32 and depth[0, 0] == 0  # no depth stays unknown
    assert np.allclose(depth, [[0, 1.0], [2.5, 65.535]])
    assert np.array_equal(image, rgb)
    image, _ = decode_realsense(counts, 0.00025, rgb, "bgr8")  # a D400's scale can be a quarter mm
    assert image[0, 0].tolist() == [2, 1, 0]


def test_infrared_is_grey_and_sizes_must_match():
    counts = np.full((2, 3), 4000, np.uint16)
    image, depth = decode_realsense(counts, 0.00025, np.full((2, 3), 9, np.uint8), "y8")
    assert image.shape == (2, 3, 1) and np.allclose(depth, 1.0)
    image, _ = decode_realsense(counts, 0.001, np.array([[0, 512, 1024]] * 2, np.uint16), "y16")
    assert image[0, :, 0].tolist() == [0, 128, 255]
    with pytest.raises(ValueError, match="align depth"):
        decode_realsense(counts, 0.001, np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(ValueError, match="z16"):
        decode_realsense(counts.astype(np.float32), 0.001, np.zeros((2, 3, 3), np.uint8))


def test_only_frames_after_the_request_are_used():
    received_ns = 1_700_000_000_000_000_000
    assert after_request(received_ns / 1e6 + 1, True, received_ns)
    assert not after_request(received_ns / 1e6 - 33, True, received_ns)  # queued before the request
    assert not after_request(received_ns / 1e6 + 1, False, received_ns)  # a device clock cannot tell
