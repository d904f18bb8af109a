"""The shipped detector on held-out frames rendered at test time, in process and as a service
over the bus (with and without the knot verifier), its calibration, and its growth."""

from __future__ import annotations

import math

import numpy as np
import pytest

import schemas as s
from services.cagepinch import model as cagepinch_model
from services.detection import model as detection_model
from services.vision.boxes import NMS_IOU, iou, suppress_overlaps
from tests.conftest import PY, spawn, stop, wait_services

pytestmark = pytest.mark.skipif(not (detection_model.WEIGHTS.exists() and cagepinch_model.WEIGHTS.exists()), reason="no shipped weights")


@pytest.fixture(scope="module")
def detector():
    from services.detection.detector import Detector

    return Detector()


def recalls(detector, scenes) -> dict[str, tuple[int, int]]:
    """(found, total) per class at the service's operating threshold (0.99)."""
    ep = [0, 0]
    kn = [0, 0]
    from orchestrator.pixels import px_per_mm

    for frame, gt, _ in scenes:
        boxes = detector.detect(frame.image(), frame.depth_m(), fx=frame.intrinsics.fx)  # as the service does
        eps = [b for b in boxes if b.cls == "endpoint"]
        kns = [b for b in boxes if b.cls == "knot"]
        near = 25.5 * px_per_mm(frame)  # as `sgtm eval perception` matches an endpoint
        for p, vis in zip(gt.endpoints_px, gt.endpoints_visible):
            if vis:
                ep[1] += 1
                ep[0] += any(math.dist(((b.box[0] + b.box[2]) / 2, (b.box[1] + b.box[3]) / 2), p) <= near for b in eps)
        for k in gt.knot_list:
            kn[1] += 1
            kn[0] += any(iou(b.box, k.box_px) >= 0.5 for b in kns)
    return {"endpoint": tuple(ep), "knot": tuple(kn)}


@pytest.fixture(scope="module")
def shipped_recalls(detector, heldout_scenes):
    return recalls(detector, heldout_scenes)


def test_shipped_detector_finds_endpoints_on_held_out_frames(shipped_recalls):
    found, total = shipped_recalls["endpoint"]
    assert total >= 10 and found / total >= FLOOR_ENDPOINT_RECALL, shipped_recalls


def test_shipped_detector_finds_knots_on_held_out_frames(shipped_recalls):
    found, total = shipped_recalls["knot"]
    assert total >= 10 and found / total >= FLOOR_KNOT_RECALL, shipped_recalls


def test_knot_scores_are_the_verifiers(heldout_scenes):
    """With the shipped knot verifier, knot scores come from it (not the detector's
    calibration), the same for the same frame, and one box per knot: no two kept boxes
    overlap much."""
    from services.detection import verifier
    from services.detection.detector import Detector

    detector = Detector(verifier=verifier.WEIGHTS)
    assert detector.verifier is not None and detector.verifier.meta["train_proposals"] > 1000
    differ = 0
    for frame, _, _ in heldout_scenes:
        rgb, depth = frame.image(), frame.depth_m()
        x, cands = detector.knot_proposals(rgb, depth)
        want = detector.verifier.scores(x, [b for b, _ in cands], [r for _, r in cands])
        got = [b for b in detector.detect(rgb, depth, threshold=0.0) if b.cls == "knot"]
        differ += sorted(round(float(w), 6) for w in want) != sorted(round(float(detector.calib("knot", r)), 6) for _, r in cands)
        assert {b.score for b in got} <= {round(float(w), 6) for w in want}
        assert all(iou(a.box, b.box) <= NMS_IOU for i, a in enumerate(got) for b in got[i + 1:])
        again = [b for b in detector.detect(rgb, depth, threshold=0.0) if b.cls == "knot"]
        assert again == got
    assert differ >= 1  # the verifier's scores, not the calibration's, on some frames at least


def test_default_knot_boxes_are_one_per_knot_and_scored_by_the_calibration(heldout_scenes):
    """Without the verifier, the knot boxes are the network's own, the weaker of two
    overlapping ones dropped (as the calibration saw them), each scored by the calibration."""
    from services.detection.detector import Detector

    detector = Detector()
    frame, _, _ = heldout_scenes[3]
    rgb, depth = frame.image(), frame.depth_m()
    _, out = detector._forward(rgb, depth)
    raw = detector._raw_knots(out, 0.0)
    got = [b for b in detector.detect(rgb, depth, threshold=0.0) if b.cls == "knot"]
    assert 1 <= len(got) < len(raw)
    assert {b.score for b in got} <= {round(float(detector.calib("knot", r)), 6) for _, r in raw}
    assert [b.score for b in got] == sorted((b.score for b in got), reverse=True)
    assert all(iou(a.box, b.box) <= NMS_IOU for i, a in enumerate(got) for b in got[i + 1:])


def test_possible_knots_are_the_kept_knot_boxes_below_the_threshold(heldout_scenes):
    """The reply's possible knots are the knot boxes kept at the possible-knot floor that score
    below the threshold; listing them leaves the boxes at the threshold as they were. None with
    the floor at 1. (The initial states' knots score 0.99 or more, so a stricter threshold makes
    some possible.)"""
    from services.detection.detector import Detector

    floor, n_possible = 0.3, 0
    assert Detector().possible_floor == floor  # the service's default
    for thr in (0.99, 0.9999):
        with_possible, without = Detector(threshold=thr, possible_floor=floor), Detector(threshold=thr, possible_floor=1.0)
        for frame, _, _ in heldout_scenes:
            rgb, depth = frame.image(), frame.depth_m()
            boxes, possible = with_possible.detect_with_possible(rgb, depth)
            assert without.detect_with_possible(rgb, depth) == (boxes, [])
            at_floor = with_possible.detect(rgb, depth, threshold=floor)
            assert [b for b in at_floor if b.cls == "knot" and b.score < thr] == possible
            assert [b for b in at_floor if b.score >= thr] == boxes
            assert all(b.cls == "knot" and floor <= b.score < thr for b in possible)
            n_possible += len(possible)
    assert n_possible >= 1


def test_overlapping_knot_boxes_keep_the_best():

    boxes = [(0, 0, 10, 10), (1, 1, 11, 11), (30, 30, 40, 40), (0, 0, 10, 5)]
    # the second overlaps the first at IoU 0.68; the fourth overlaps the first at 0.5 and the
    # second at 0.32; the third stands alone
    assert suppress_overlaps(boxes, np.array([0.6, 0.9, 0.1, 0.2])).tolist() == [1, 3, 2]
    assert suppress_overlaps(boxes, np.array([0.9, 0.6, 0.1, 0.2])).tolist() == [0, 2]
    assert suppress_overlaps([], np.array([])).tolist() == []


def test_cumulative_calibration_steps_where_the_boxes_above_are_true_often_enough():
    """--cumulative-at 0.9: scores reach 0.9 from the lowest raw score of a true box at which
    90% of the boxes at or above it are true; the isotonic curve alone steps where the local
    rate does."""
    from services.detection.model import Calibration
    from services.detection.train import isotonic, lowest_raw_at_precision, with_step_at

    # 18 true boxes from raw 0.95 down, one false at 0.7, one true at 0.6, then four false
    raw = np.array([0.95 - 0.01 * i for i in range(18)] + [0.7, 0.6, 0.5, 0.4, 0.3, 0.2])
    y = np.array([True] * 18 + [False, True, False, False, False, False])
    at = lowest_raw_at_precision(raw, y, 0.9)
    assert at == pytest.approx(0.6)  # 19 of the 20 boxes from 0.6 up are true; from 0.4, 19 of 22
    assert lowest_raw_at_precision(np.array([0.9, 0.8]), np.array([False, True]), 0.9) is None
    iso = isotonic(raw, y)
    cal = Calibration({"knot": with_step_at(iso, at, 0.9)})
    plain = Calibration({"knot": iso})
    assert float(plain("knot", np.array([0.6]))[0]) < 0.9  # the isotonic curve leaves 0.6 below
    scores = cal("knot", np.array(sorted(raw)))
    assert np.all(np.diff(scores) >= 0)  # still monotone
    assert all((s >= 0.9) == (r >= at) for r, s in zip(sorted(raw), scores))
    assert (scores[raw >= at - 1e-9].size, int(y[raw >= at - 1e-9].sum())) == (20, 19)
    # above the step the curve is never lowered, below it never raised
    grid = np.linspace(0, 1, 101)
    assert np.all(cal("knot", grid[grid >= at]) >= plain("knot", grid[grid >= at]))
    assert np.all(cal("knot", grid[grid < at]) <= plain("knot", grid[grid < at]))


def test_a_grown_detector_answers_as_the_one_it_grew_from():
    """`sgtm train detection --add-stage`: the new deepest stage starts out silent, so training
    starts from the old network's answers; then it is a network like any other."""
    import torch

    torch.manual_seed(0)
    small = detection_model.CenterNetLite(detection_model.DetectorConfig(widths=(8, 16), stem_ch=4, dec_ch=8)).eval()
    big = detection_model.grown(small, 24)
    assert big.cfg.widths == (8, 16, 24) and big.body.strides[-1] == 2 * small.body.strides[-1] and not big.training
    x = torch.randn(1, 2, 96, 128)
    with torch.no_grad():
        a, b = small(x), big(x)
        assert all(torch.equal(a[k], b[k]) for k in a)
        big.body.lateral[-1].bias.fill_(0.1)  # once trained, the stage is heard
        assert not torch.equal(big(x)["heat"], a["heat"])


def test_a_deepened_detector_answers_as_the_one_it_grew_from_and_loads_back(tmp_path):
    """`sgtm train detection --add-blocks`: each new block starts as the identity; saved, the
    weights load back into the deeper network they are."""
    import torch

    torch.manual_seed(0)
    small = detection_model.CenterNetLite(detection_model.DetectorConfig(widths=(8, 16, 24), stem_ch=4, dec_ch=8)).eval()
    deep = detection_model.deepened(small, (16, 16, 8))
    assert [len(st) for st in deep.body.stages] == [2, 3, 4] and deep.cfg.depths == (2, 3, 4)  # strides 4, 8, 16
    x = torch.randn(1, 2, 96, 128)
    with torch.no_grad():
        a, b = small(x), deep(x)
        assert all(torch.equal(a[k], b[k]) for k in a)
        detection_model.save(deep, detection_model.Calibration(), tmp_path / "d.safetensors", {})
        back, _, _ = detection_model.load(tmp_path / "d.safetensors")
        assert all(torch.equal(back(x)[k], b[k]) for k in b)
        deep.body.stages[1][-1].b[1].weight.fill_(0.5)  # once trained, the block is heard
        assert not torch.equal(deep(x)["heat"], a["heat"])
    with pytest.raises(ValueError, match="stride 64"):
        detection_model.deepened(small, (64,))


def test_height_channel_reads_the_cable_above_the_table(heldout_scenes):
    """The PhoXi looks down at a slant (8 degrees across the frame) with a few millimetres of
    depth scatter and holes: the table plane under the cable is fitted, the table reads about
    zero around the cable and a strand its own height above it (the cable is 7 mm thick)."""
    import cv2

    from services.nets import frame_maps
    from services.vision.cable import cable_mask

    for frame, _, px in heldout_scenes[:3]:
        rgb, depth = frame.image(), frame.depth_m()
        _, h = frame_maps(rgb, depth, "table")
        h_mm = h * 50.0
        mask = cable_mask(rgb)
        away = cv2.distanceTransform((1 - mask).astype(np.uint8), cv2.DIST_L2, 3)
        beside = (away > 6) & (away < 30) & (depth > 0)  # the table around the cable, where there is depth
        assert abs(float(np.median(h_mm[beside]))) < 1.0
        assert float(np.mean(np.abs(h_mm[beside]) < 8.0)) > 0.9  # ~2 sigma of the foam's 3.7 mm scatter
        uv = np.round(px).astype(int)
        uv = uv[(uv[:, 0] >= 0) & (uv[:, 0] < rgb.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < rgb.shape[0])]
        uv = uv[depth[uv[:, 1], uv[:, 0]] > 0]
        on = h_mm[uv[:, 1], uv[:, 0]]
        assert len(on) > 50 and 4.0 < float(np.median(on)) < 10.0
    with pytest.raises(ValueError, match="height_ref"):
        frame_maps(rgb, depth, "floor")


def test_weights_say_what_their_height_channel_is_measured_from():
    # as the shipped ones were trained: the detector (and its verifier) on "table", the cage-pinch ensemble on "median"
    assert detection_model.load()[0].cfg.height_ref == "table" and cagepinch_model.load().height_ref == "median"
    assert detection_model.CenterNetLite().cfg.height_ref == "table"


# Floors that catch broken weights, below the measured figures (`sgtm eval perception --n 200` at
# the PhoXi camera, docs/perception.md: endpoint recall 0.940, knot recall 0.393 at the 0.99
# threshold, short of their targets; 10 of 11 endpoints and 7 of 12 knots on these six frames).
FLOOR_ENDPOINT_RECALL = 0.85
FLOOR_KNOT_RECALL = 0.3


def test_detection_service_with_the_verifier_over_the_bus(router, heldout_scenes):
    """`python -m services.detection --verifier` answers with the verifier's knot scores."""
    from services.bus import Bus
    from services.detection import verifier
    from services.detection.detector import Detector

    procs = [spawn([PY, "-m", "services.detection", "--cell", "pv", "--verifier"], endpoint=router)]
    try:
        with Bus(router, cell="pv", name="t") as bus:
            wait_services(bus, ["detection"], procs, timeout=120)
            frame, _, _ = heldout_scenes[3]
            r = bus.call("detection", s.DetectRequest(id="v:1", frame=frame, threshold=0.0), timeout=60)
            want = Detector(verifier=verifier.WEIGHTS).detect(frame.image(), frame.depth_m(), threshold=0.0,
                                                              fx=frame.intrinsics.fx)
            got, want = [b for b in r.boxes if b.cls == "knot"], [b for b in want if b.cls == "knot"]
            # the same boxes and scores (up to float sums over torch's thread counts, 1 in the service)
            assert len(got) == len(want) > 0 and [b.box for b in got] == [b.box for b in want]
            assert np.allclose([b.score for b in got], [b.score for b in want], atol=1e-3)
    finally:
        for p in procs:
            stop(p)
