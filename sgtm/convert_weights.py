"""Convert a torch-pickle weight file of the earlier format to safetensors:

    python -m sgtm.convert_weights IN.pt OUT.safetensors

IN is any weight file the trainers wrote with torch.save (`sgtm train detection`, `verifier`,
`cagepinch`); which of the three it is, is read from its keys. The pickle is read with
`weights_only=True` (numpy scalars allowed, as calibrations hold them), so converting runs no
code from the file. The model is rebuilt from it as `load` would (which also fills in the
defaults of files older than a setting), written by the model's own `save`, read back, and
checked tensor for tensor against the pickle: the converted weights answer bit for bit as the
pickled ones did.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

# what a calibration's numpy scalars unpickle through
NUMPY_SCALARS = [np._core.multiarray.scalar, np.dtype] + [type(np.dtype(t)) for t in
                                                          (np.float16, np.float32, np.float64, np.int32, np.int64, np.bool_)]


def read_pickle(path: str | Path) -> dict:
    with torch.serialization.safe_globals(NUMPY_SCALARS):
        return torch.load(path, map_location="cpu", weights_only=True)


def kind_of(ck: dict) -> str:
    if "members" in ck:
        return "cagepinch"
    if {"config", "state_dict", "calibration"} <= ck.keys():
        return "detector" if isinstance(ck["calibration"], dict) else "knot_verifier"
    raise ValueError(f"not a weight file of the trainers (keys {sorted(ck)})")


def tensors_of(ck: dict, kind: str) -> dict[str, torch.Tensor]:
    """The pickle's tensors under the names the safetensors file gives them."""
    if kind == "cagepinch":
        return {f"members.{i}.{k}": v for i, sd in enumerate(ck["members"]) for k, v in sd.items()}
    return dict(ck["state_dict"])


def convert(src: str | Path, dst: str | Path) -> str:
    """Write `src` (a torch pickle) as the safetensors file `dst`; returns the kind of model."""
    from services.cagepinch import model as cagepinch_model
    from services.detection import model as detection_model
    from services.detection import verifier
    from services.nets import weights

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: write the converted file beside the pickle, not over it")
    ck = read_pickle(src)
    kind = kind_of(ck)
    meta = json.loads(ck.get("meta", "{}"))
    if kind == "detector":
        model, calib, _ = detection_model.build(ck["config"], ck["state_dict"], ck["calibration"], meta, src)
        detection_model.save(model, calib, dst, meta)
    elif kind == "knot_verifier":
        net, calibration, _ = verifier.build(ck["config"], ck["state_dict"], ck["calibration"], meta)
        verifier.save(net, calibration, dst, meta)
    else:
        ens = cagepinch_model.build(ck | {"meta": meta}, ck["members"], src)
        cagepinch_model.save(ens.members, dst, ens.kappa, meta, ens.height_ref, ens.mm_per_px)
    back, _ = weights.load(dst, kind)
    want = tensors_of(ck, kind)
    if back.keys() != want.keys() or not all(back[k].dtype == v.dtype and torch.equal(back[k], v) for k, v in want.items()):
        dst.unlink()
        raise RuntimeError(f"{dst}: the tensors read back differ from {src}'s; removed")
    return kind


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sgtm.convert_weights", description=__doc__.split("\n\n")[0])
    p.add_argument("src", metavar="IN.pt", help="a torch-pickle weight file of the trainers")
    p.add_argument("dst", metavar="OUT.safetensors")
    args = p.parse_args(argv)
    try:
        kind = convert(args.src, args.dst)
    except Exception as e:  # noqa: BLE001 (one line for a file it cannot convert)
        print(f"convert_weights: {e}", file=sys.stderr)
        return 1
    print(f"{args.src} -> {args.dst} ({kind})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
