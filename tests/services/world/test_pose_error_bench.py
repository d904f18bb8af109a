"""bench/pose_error.py: the calibrated pose's error at the table, from each cell's rig."""

from __future__ import annotations

import numpy as np

from tests.conftest import load_bench


def bench():
    return load_bench("pose_error")


def test_the_error_at_the_table_is_the_calibrations_and_no_more(monkeypatch):
    from services.world import phoxi

    pe = bench()
    nominal = np.eye(4)
    nominal[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down ...
    nominal[2, 3] = 1.0  # ... from 1 m
    e = pe.table_errors_mm(nominal, 1_000_001)
    r = phoxi.rig(1_000_001)
    ang = np.degrees(np.arccos((np.trace(r.reported_from_true[:3, :3]) - 1) / 2))
    # a rotation of `ang` seen from about 1 m, plus the calibration's shift: never more
    bound = 1000 * (np.radians(ang) * 1.25 + np.linalg.norm(r.reported_from_true[:3, 3]))
    assert 0 < e.min() and e.max() <= bound
    # a perfect calibration places every point where it was seen
    r0 = phoxi.Rig(**{**r.__dict__, "reported_from_true": np.eye(4)})
    monkeypatch.setattr(phoxi, "rig", lambda seed: r0)
    assert np.allclose(pe.table_errors_mm(nominal, 1_000_001), 0.0, atol=1e-9)
