"""A tiny run of the whole perception data and training path: datagen on two world seeds,
a few detector steps, one step of a two-member cage-pinch ensemble; the weights load and
answer. (Full training: `sgtm train ...`, out of the default test run.)"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from tests.conftest import PY, REPO


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    # seeds 8 and 9: one for training, one (seed % 10 == 9) held out
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--n", "4", "--seed", "8", "--out", str(out),
                        "--states-per-seed", "1", "--renders-per-state", "2"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return out


def test_datagen_writes_coco_and_labels(tiny_data):
    coco = json.loads((tiny_data / "annotations.json").read_text())
    labels = [json.loads(x) for x in (tiny_data / "labels.jsonl").read_text().splitlines()]
    assert len(coco["images"]) == len(labels) == 4
    assert {c["name"] for c in coco["categories"]} == {"endpoint", "knot"}
    assert any(a["category_id"] == 2 for a in coco["annotations"])
    s = labels[0]
    assert s["seed"] < 1_000_000 and len(s["centerline"]) == 141 and s["knots"][0]["kind"] in ("overhand", "figure8")
    assert (tiny_data / s["image"]).exists() and (tiny_data / s["depth"]).exists()
    meta = json.loads((tiny_data / "meta.json").read_text())  # how it was made
    assert meta["n"] == 4 and meta["seeds"] == [8, 9]


def test_datagen_during_makes_one_state_per_seed_as_the_evaluation_does(tmp_path):
    """--during 1: each seed's one state is the one after a random primitive, executed once
    whatever its status (a chain would retry a refused one); a share outside [0, 1] is refused."""
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--n", "2", "--seed", "10", "--out", str(tmp_path / "d"),
                        "--during", "1", "--renders-per-state", "1"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    labels = [json.loads(x) for x in (tmp_path / "d" / "labels.jsonl").read_text().splitlines()]
    assert [s["seed"] for s in labels] == [10, 11] and all(s["state"] == 0 for s in labels)
    assert all(s["after"] != "initial" and ":" in s["after"] for s in labels)
    assert json.loads((tmp_path / "d" / "meta.json").read_text())["during"] == 1.0
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--n", "2", "--seed", "10", "--out", str(tmp_path / "e"),
                        "--during", "1.5"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--during" in p.stderr


def test_datagen_refuses_evaluation_seeds(tmp_path):
    # two world seeds from 999999: the second would be an evaluation seed
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--n", "4", "--seed", "999999", "--out", str(tmp_path),
                        "--states-per-seed", "1", "--renders-per-state", "1"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "below 1,000,000" in p.stderr


def test_tiny_training_runs_end_to_end(tiny_data, tmp_path):
    from services.cagepinch import model as cagepinch_model
    from services.detection import model as detection_model
    from services.nets.datasets import read_frame

    det = tmp_path / "det.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(tiny_data), "--steps", "2",
                        "--batch", "2", "--crop", "128", "--out", str(det)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    model, calib, meta = detection_model.load(det)
    assert meta["steps"] == 2 and "val_at_0.99" in meta and not meta["calibrated_on_kept_boxes"]
    assert model.cfg.height_ref == "table" and meta["height_ref"] == "table"
    # calibrated again, on the knot boxes the service keeps and by cumulative precision: how the
    # weights were trained is kept
    again = tmp_path / "det_kept.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(tiny_data), "--steps", "0",
                        "--init", str(det), "--calibrate-kept", "--cumulative-at", "0.99", "--out", str(again)], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    meta2 = detection_model.load(again)[2]
    assert meta2["calibrated_on_kept_boxes"] and meta2["steps"] == 0 and meta2["trained"]["steps"] == 2
    assert meta2["cumulative_at"] == 0.99
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(tiny_data), "--steps", "0",
                        "--init", str(det), "--cumulative-at", "1.5", "--out", str(tmp_path / "no.safetensors")], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "precision in (0, 1)" in p.stderr and not (tmp_path / "no.safetensors").exists()
    # grown by a stage and trained on
    grown = tmp_path / "det_grown.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(tiny_data), "--steps", "1",
                        "--batch", "2", "--crop", "128", "--init", str(det), "--add-stage", "32", "--height-ref", "median",
                        "--out", str(grown)],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    model3, _, meta3 = detection_model.load(grown)
    assert model3.cfg.widths == tuple(model.cfg.widths) + (32,) and meta3["added_stage"] == 32 and meta3["init_meta"]["steps"] == 2
    assert model3.cfg.height_ref == "median"  # --height-ref overrides the reference of the --init weights ("table")
    cp = tmp_path / "cp.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "cagepinch", "--data", str(tiny_data), "--steps", "1",
                        "--batch", "2", "--members", "2", "--out", str(cp)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    ens = cagepinch_model.load(cp)
    assert len(ens.members) == 2 and ens.kappa == cagepinch_model.PAPER_KAPPA
    # trained on from those weights (as the served members cannot be: BatchNorm is folded)
    cp2 = tmp_path / "cp2.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "cagepinch", "--data", str(tiny_data), "--steps", "1", "--batch", "2",
                        "--members", "2", "--init", str(cp), "--out", str(cp2)], cwd=REPO, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    assert cagepinch_model.load(cp2).meta["init"] == str(cp)
    p = subprocess.run([PY, "-m", "sgtm", "train", "cagepinch", "--data", str(tiny_data), "--steps", "1", "--members", "3",
                        "--init", str(cp), "--out", str(tmp_path / "no_cp.safetensors")], cwd=REPO, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 2 and "2 member(s)" in p.stderr
    s = json.loads((tiny_data / "labels.jsonl").read_text().splitlines()[0])
    rgb, depth = read_frame(s | {"_root": str(tiny_data)})
    k = s["knots"][0]
    assert ens.height_ref == "table"  # fresh weights see the height above the table
    o = ens(cagepinch_model.crop_input(rgb, depth, cagepinch_model.crop_geometry(k["box"]), np.asarray(s["centerline"])[:5], ens.height_ref))
    assert o.heatmaps.shape == (2, cagepinch_model.CROP, cagepinch_model.CROP) and 0.0 <= o.cage_score <= 1.0
    # the knot verifier, on the shipped detector's proposals, then in the detector
    from services.detection import verifier
    from services.detection.detector import Detector

    ver = tmp_path / "ver.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "verifier", "--data", str(tiny_data), "--val", str(tiny_data),
                        "--steps", "2", "--batch", "4", "--cumulative-at", "0.99", "--out", str(ver)], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    v = verifier.Verifier(ver)
    assert v.meta["steps"] == 2 and v.meta["train_proposals"] > 0 and "calibration_at_0.99" in v.meta
    assert v.meta["cumulative_at"] == 0.99 and "cumulative_step_at_probability" in v.meta
    p = subprocess.run([PY, "-m", "sgtm", "train", "verifier", "--data", str(tiny_data), "--cumulative-at", "0",
                        "--out", str(tmp_path / "no_ver.safetensors")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "precision in (0, 1)" in p.stderr and not (tmp_path / "no_ver.safetensors").exists()
    boxes = Detector(verifier=ver).detect(rgb, depth, threshold=0.0)
    assert all(0.0 <= b.score <= 1.0 for b in boxes)
    # it crops the detector's input: beside a detector of another height channel it is refused
    assert v.height_ref == detection_model.load()[0].cfg.height_ref
    other = det if v.height_ref == "median" else grown
    with pytest.raises(ValueError, match="train the verifier again"):
        Detector(other, verifier=ver)


def test_datagen_from_recordings_renders_recorded_training_states_only(tmp_path):
    """States met in a recorded rollout become labelled frames; evaluation seeds never do."""
    from schemas import Array, encode, keys
    from schemas import messages as m
    from services.recorder.mcap_sink import McapSink
    from sgtm.datagen import generate_from_recordings
    from services.world.world import World

    w = World()
    w.reset(1, 5)
    rec = tmp_path / "train_rollout.mcap"
    sink = McapSink(str(rec))
    for seed in (5, 1_000_005):  # one training seed, one evaluation seed
        st = m.SimState(seq=1, sim_time_s=0.0, tier=1, seed=seed, cable=Array.of(w.cable_points()),
                        state={k: Array.of(np.asarray(v)) for k, v in w.get_state().items()})
        sink.write(keys.key("default", "motion", "state"), encode(st), 1, 1)
    sink.close()
    meta = generate_from_recordings([str(rec)], str(tmp_path / "out"), renders_per_state=2, progress=False)
    assert meta["n"] == 2  # the training state, twice; the evaluation one skipped
    labels = [json.loads(line) for line in (tmp_path / "out" / "labels.jsonl").read_text().splitlines()]
    assert {x["seed"] for x in labels} == {5} and len(labels[0]["knots"]) == 1
    assert (tmp_path / "out" / labels[0]["image"]).stat().st_size > 10_000


def test_held_out_split_is_by_world_seed_and_takes_extra_seeds():
    from services.nets.training import split_held_out

    frames = [{"seed": s, "i": i} for s in (0, 9, 19, 900010, 900013) for i in range(2)]
    tr, va = split_held_out(frames, [], also=(900013,))
    assert {f["seed"] for f in va} == {9, 19, 900013} and {f["seed"] for f in tr} == {0, 900010}
    assert len(tr) + len(va) == len(frames)
    tr, va = split_held_out(frames, [{"seed": 5}])  # a validation folder replaces the rule
    assert tr == frames and va == [{"seed": 5}]


def test_datagen_resume_keeps_the_whole_seeds_and_makes_the_rest(tiny_data, tmp_path):
    """An interrupted datagen (a line cut short, a seed half written) resumed gives the folder a
    single run gives; other options are refused."""
    import shutil

    out = tmp_path / "d"
    shutil.copytree(tiny_data, out)
    whole = (tiny_data / "labels.jsonl").read_text().splitlines()
    (out / "labels.jsonl").write_text("\n".join(whole[:3]) + "\n" + whole[3][:50])  # seed 9's second frame cut
    (out / "options.json").write_text(json.dumps({"seed": 8, "states_per_seed": 1, "renders_per_state": 2, "camera": "phoxi",
                                                  "width": None, "height": None, "decoys": 0.0, "during": None}))
    args = ["--n", "4", "--seed", "8", "--out", str(out), "--states-per-seed", "1", "--renders-per-state", "2", "--resume"]
    p = subprocess.run([PY, "-m", "sgtm", "datagen", *args], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert (out / "labels.jsonl").read_text().splitlines() == whole
    assert json.loads((out / "annotations.json").read_text()) == json.loads((tiny_data / "annotations.json").read_text())
    for s in map(json.loads, whole):
        assert (out / s["image"]).read_bytes() == (tiny_data / s["image"]).read_bytes()
    p = subprocess.run([PY, "-m", "sgtm", "datagen", *args[:-3], "--renders-per-state", "1", "--resume"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "made with other options" in p.stderr


def test_training_resumes_from_its_checkpoint_to_the_same_weights(tiny_data, tmp_path):
    """Detection: a run stopped after its checkpoint and resumed ends with the weights of an
    uninterrupted run; the checkpoint is gone when the run ends."""
    import torch
    from safetensors.torch import load_file

    from services.detection import train as detection_train
    from services.nets import training

    common = dict(data=str(tiny_data), val=None, steps=4, batch=2, crop=96, lr=1e-3, seed=3, threads=1, log=lambda *a: None)
    straight = tmp_path / "straight.safetensors"
    detection_train.train(out=straight, **common)
    resumed = tmp_path / "resumed.safetensors"
    every, training.CHECKPOINT_EVERY = training.CHECKPOINT_EVERY, 2
    detection_train.CHECKPOINT_EVERY = 2
    try:
        real_step = detection_train.train_step

        def stop_after_checkpoint(opt, sched, loss, ema):
            if training.checkpoint_path(resumed).exists():
                raise KeyboardInterrupt  # killed after step 2's checkpoint
            return real_step(opt, sched, loss, ema)

        detection_train.train_step = stop_after_checkpoint
        with pytest.raises(KeyboardInterrupt):
            detection_train.train(out=resumed, **common)
        detection_train.train_step = real_step
        assert training.checkpoint_path(resumed).exists() and not resumed.exists()
        with pytest.raises(ValueError, match="another training run"):
            detection_train.train(out=resumed, **(common | {"lr": 2e-3}), resume=True)
        detection_train.train(out=resumed, **common, resume=True)
    finally:
        training.CHECKPOINT_EVERY = detection_train.CHECKPOINT_EVERY = every
        detection_train.train_step = real_step
    assert not training.checkpoint_path(resumed).exists()
    a, b = (load_file(p) for p in (straight, resumed))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_knot_boxes_round_the_crossings_are_relabelled_learned_recorded_and_judged(tiny_data, tmp_path):
    """Every label holds both knot boxes; `--relabel --knot-boxes crossings` makes `box` the one
    round the knot's own crossings (inside the arc's), the trainer records which kind it learned
    and refuses frames of both, and the evaluation's true boxes follow the kind."""
    import shutil

    from services.detection import model as detection_model
    from services.world import truth as world_truth
    from sgtm.datagen import pinhole
    from sgtm.eval_perception import Scene, with_knot_boxes

    arc = [json.loads(x) for x in (tiny_data / "labels.jsonl").read_text().splitlines()]
    assert all(s["knot_boxes"] == "arc" and all(k["box"] == k["box_arc"] for k in s["knots"]) for s in arc)
    cross = tmp_path / "cross"
    shutil.copytree(tiny_data, cross)
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--relabel", str(cross), "--knot-boxes", "crossings"], cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    labels = [json.loads(x) for x in (cross / "labels.jsonl").read_text().splitlines()]
    knots = [k for s in labels for k in s["knots"]]
    assert knots and all(s["knot_boxes"] == "crossings" for s in labels)
    for k in knots:
        a, c = k["box_arc"], k["box_crossings"]
        assert k["box"] == c and a[0] <= c[0] and a[1] <= c[1] and c[2] <= a[2] and c[3] <= a[3]
    coco = json.loads((cross / "annotations.json").read_text())
    assert [a["bbox"][2] for a in coco["annotations"] if a["category_id"] == 2] == [
        k["box_crossings"][2] - k["box_crossings"][0] for k in knots]
    # relabelled again without --knot-boxes, each frame keeps its kind
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--relabel", str(cross)], cwd=REPO, capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0 and json.loads((cross / "labels.jsonl").read_text().splitlines()[0])["knot_boxes"] == "crossings"
    p = subprocess.run([PY, "-m", "sgtm", "datagen", "--n", "1", "--seed", "8", "--out", str(tmp_path / "x"),
                        "--knot-boxes", "crossings"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "goes with --relabel" in p.stderr
    det = tmp_path / "det.safetensors"
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(cross), "--steps", "1", "--batch", "2",
                        "--crop", "128", "--out", str(det)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert detection_model.load(det)[2]["knot_boxes"] == "crossings"
    p = subprocess.run([PY, "-m", "sgtm", "train", "detection", "--data", str(cross), str(tiny_data), "--steps", "1",
                        "--out", str(tmp_path / "mixed.safetensors")], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "relabel them alike" in p.stderr
    # the evaluation's truth: the scene's boxes become the crossings' boxes the labels hold
    s = labels[0]
    P, project = np.asarray(s["cable"]), pinhole(s["intrinsics"], s["camera_pose"])
    tr = world_truth.analyse(P)
    gt = world_truth.ground_truth(P, project=project, image_size=(s["width"], s["height"]), truth=tr)
    sc = Scene(1, s["seed"], None, gt, tr, np.asarray(project(P)), {})
    (got,) = with_knot_boxes([sc], "crossings")
    assert [list(k.box_px) for k in got.truth.knot_list] == [k["box_crossings"] for k in s["knots"]]
    assert with_knot_boxes([sc], "arc")[0].truth.knot_list[0].box_px == gt.knot_list[0].box_px == tuple(s["knots"][0]["box_arc"])
