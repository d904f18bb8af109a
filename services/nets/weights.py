"""Weight files: safetensors, so loading one runs no code (a torch pickle can run any).

A file holds a model's tensors, and in its metadata (string to string) the `kind` of model it
is and, as JSON, everything the model is rebuilt from: its config, its score calibration, how
it was trained. Torch pickles of the earlier format are converted with
`python -m sgtm.convert_weights IN.pt OUT.safetensors`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

KIND = "sgtm.kind"  # the metadata key that names what model the file holds
CONVERT = "python -m sgtm.convert_weights {path} {out}"


def _plain(o):
    """JSON for the numpy scalars and arrays that calibrations hold (exact: float32 and float64
    both become the Python float of the same value)."""
    if isinstance(o, (np.generic, np.ndarray)):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON")


def save(path: str | Path, kind: str, tensors: dict[str, torch.Tensor], fields: dict) -> None:
    """Write `tensors` and `fields` (each as JSON) whole or not at all: a trainer's output often
    replaces the shipped weights, and a kill mid-write must not leave half a file there."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {KIND: kind} | {k: json.dumps(v, default=_plain) for k, v in fields.items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous() for k, v in tensors.items()}, str(tmp), metadata=metadata)
    os.chmod(tmp, 0o644)  # safetensors writes 0600: shipped so, the image's unprivileged user could not read it
    os.replace(tmp, path)


def load(path: str | Path, kind: str) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, fields) of a weight file of `kind`; a torch pickle is refused with the command
    that converts it."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(9)
    # safetensors: the header's length (8 bytes), then its JSON; torch: a zip file, or a bare pickle
    if head[8:9] != b"{" and (head[:4] == b"PK\x03\x04" or head[:1] == b"\x80"):
        out = path.with_suffix(".safetensors")
        raise ValueError(f"{path}: a torch pickle, not safetensors; convert it: {CONVERT.format(path=path, out=out)}")
    try:
        with safe_open(str(path), "pt") as f:
            metadata = f.metadata() or {}
        tensors = load_file(str(path))
    except SafetensorError as e:
        raise ValueError(f"{path}: not a safetensors weight file ({e})") from None
    if metadata.get(KIND) != kind:
        raise ValueError(f"{path}: holds {metadata.get(KIND) or 'no sgtm model'!r} weights, not {kind!r}")
    return tensors, {k: json.loads(v) for k, v in metadata.items() if k != KIND}
