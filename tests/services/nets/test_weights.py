"""Weight files as safetensors (services/nets/weights.py): the shipped ones, the conversion of the
earlier torch pickles (`python -m sgtm.convert_weights`) to models that answer bit for
bit as the pickled ones, the refusal of a pickle, and resume checkpoints read with
`weights_only=True`."""

from __future__ import annotations

import json
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from services.cagepinch import model as cagepinch_model
from services.detection import model as detection_model
from services.detection import verifier
from services.nets import for_inference, weights
from tests.conftest import PY, REPO

SHIPPED = {detection_model.WEIGHTS: "detector", verifier.WEIGHTS: "knot_verifier", cagepinch_model.WEIGHTS: "cagepinch"}


def test_the_shipped_weights_are_safetensors_of_their_kind_and_packaged():
    assert not list(REPO.glob("services/*/weights/*.pt"))
    data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for path, kind in SHIPPED.items():
        assert path.suffix == ".safetensors" and path.read_bytes()[8:9] == b"{"  # a safetensors header, not a pickle
        tensors, fields = weights.load(path, kind)
        assert tensors and "meta" in fields
        assert path.stat().st_mode & 0o044 == 0o044  # readable by the image's unprivileged user
        package = ".".join(path.relative_to(REPO).parts[:2])
        assert any(path.match(f"{package.replace('.', '/')}/{g}") for g in data[package]), (path, data.get(package))


def random_bn(model: torch.nn.Module) -> torch.nn.Module:
    """BatchNorm statistics away from their fresh values, so that a conversion dropping them shows."""
    g = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)
            m.num_batches_tracked.fill_(7)
    return model.eval()


def calibration(n: int) -> list[tuple[float, np.float64]]:
    """Isotonic steps as the trainers leave them: numpy scalars among the floats."""
    xs = np.sort(np.random.default_rng(n).random(n))
    return [(float(x), np.float64(x) ** 2) for x in xs]


def convert(tmp_path: Path, ck: dict) -> Path:
    src, dst = tmp_path / "old.pt", tmp_path / "new.safetensors"
    torch.save(ck, src)  # as the trainers wrote them until the weights became safetensors
    out = subprocess.run([PY, "-m", "sgtm.convert_weights", str(src), str(dst)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return dst


def test_an_old_detector_pickle_converts_to_a_detector_that_answers_bit_for_bit(tmp_path):
    torch.manual_seed(0)
    cfg = detection_model.DetectorConfig(widths=(8, 16, 24), stem_ch=4, dec_ch=8)
    model = random_bn(detection_model.CenterNetLite(cfg))
    cal = {"endpoint": calibration(50), "knot": calibration(30)}
    # an early file: no height_ref or mm_per_px in its config (load reads them as "median", None)
    config = {k: v for k, v in cfg.__dict__.items() if k not in ("height_ref", "mm_per_px")}
    dst = convert(tmp_path, {"config": config, "state_dict": model.state_dict(), "calibration": cal,
                             "meta": json.dumps({"steps": 3})})
    new, new_cal, meta = detection_model.load(dst)
    assert meta == {"steps": 3} and new.cfg.height_ref == "median" and new.cfg.mm_per_px is None
    x = torch.randn(1, 2, 96, 128)
    with torch.no_grad():
        a, b = model(x), new(x)
    assert all(torch.equal(a[k], b[k]) for k in a)
    raw = np.random.default_rng(2).random(200)
    old_cal = detection_model.Calibration({k: [tuple(p) for p in v] for k, v in cal.items()})
    assert all(np.array_equal(old_cal(c, raw), new_cal(c, raw)) for c in cal)


def test_an_old_verifier_pickle_converts_to_a_verifier_that_answers_bit_for_bit(tmp_path):
    torch.manual_seed(0)
    net = random_bn(verifier.KnotVerifier(verifier.VerifierConfig(widths=(8, 16))))
    cal = calibration(40)
    dst = convert(tmp_path, {"config": net.cfg.__dict__, "state_dict": net.state_dict(), "calibration": cal,
                             "meta": json.dumps({"height_ref": "table"})})
    v = verifier.Verifier(dst)
    crops, raw = torch.randn(3, 2, verifier.CROP, verifier.CROP), torch.tensor([0.2, 0.5, 0.9])
    with torch.no_grad():
        assert torch.equal(for_inference(net)(crops, raw), v.net(crops, raw))
    p = np.random.default_rng(3).random(100)
    assert np.array_equal(detection_model.Calibration({"knot": cal})("knot", p), v.calib("knot", p))
    assert v.height_ref == "table"


def test_an_old_cagepinch_pickle_converts_to_an_ensemble_that_answers_bit_for_bit(tmp_path):
    torch.manual_seed(0)
    members = [random_bn(cagepinch_model.CagePinchFCN((8, 16), 8)) for _ in range(2)]
    dst = convert(tmp_path, {"widths": (8, 16), "dec_ch": 8, "kappa": 0.3, "height_ref": "table", "mm_per_px": 1.5,
                             "members": [m.state_dict() for m in members], "meta": json.dumps({"members": 2})})
    old = cagepinch_model.Ensemble([for_inference(m) for m in members], 0.3, {"members": 2}, "table", 1.5)
    new = cagepinch_model.load(dst)
    x = np.random.default_rng(4).standard_normal((3, cagepinch_model.CROP, cagepinch_model.CROP)).astype(np.float32)
    a, b = old(x), new(x)
    assert np.array_equal(a.heatmaps, b.heatmaps) and (a.cage, a.pinch) == (b.cage, b.pinch)
    assert (new.kappa, new.height_ref, new.mm_per_px, new.meta, len(new.members)) == (0.3, "table", 1.5, {"members": 2}, 2)
    trainable = cagepinch_model.load(dst, trainable=True).members[1].state_dict()
    assert all(torch.equal(trainable[k], v) for k, v in members[1].state_dict().items())


def test_a_pickle_is_refused_with_the_command_that_converts_it(tmp_path):
    old = tmp_path / "detector.pt"
    torch.save({"config": {}, "state_dict": {}, "calibration": {}}, old)
    with pytest.raises(ValueError, match=r"torch pickle.*python -m sgtm.convert_weights .*detector.pt .*detector.safetensors"):
        detection_model.load(old)
    with pytest.raises(ValueError, match="holds 'detector' weights, not 'cagepinch'"):
        cagepinch_model.load(detection_model.WEIGHTS)
    out = subprocess.run([PY, "-m", "sgtm.convert_weights", str(detection_model.WEIGHTS), str(tmp_path / "x.safetensors")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and out.stderr.startswith("convert_weights: ") and "Traceback" not in out.stderr


def test_a_resume_checkpoint_is_read_with_weights_only(tmp_path):
    from services.nets import training

    out = tmp_path / "w.safetensors"
    net = torch.nn.Linear(2, 2)
    opt = torch.optim.AdamW(net.parameters())
    net(torch.ones(1, 2)).sum().backward()
    opt.step()
    rng = np.random.default_rng(5)
    training.save_checkpoint(out, 3, signature={"lr": 1e-3, "data": ["d"]}, model=net.state_dict(), opt=opt.state_dict(),
                             rng=rng.bit_generator.state, ema=0.5)
    ck = training.load_checkpoint(out, {"lr": 1e-3, "data": ["d"]})
    assert ck["step"] == 3 and ck["rng"] == rng.bit_generator.state and torch.equal(ck["model"]["weight"], net.weight)
    # anything beyond tensors and plain data would run code on load: refused
    torch.save({"step": 1, "signature": {}, "torch_rng": torch.get_rng_state(), "x": Path("p")}, training.checkpoint_path(out))
    with pytest.raises(Exception, match="[Ww]eights only load failed"):
        training.load_checkpoint(out, {})
