"""What the perception training scripts share: the schedule, the held-out split, the options."""

from __future__ import annotations

import math
import os
from pathlib import Path

import torch


def cosine_with_warmup(opt: torch.optim.Optimizer, steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over the first 5% of the steps, then cosine decay to zero."""
    warm = max(1, steps // 20)
    return torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: min(1.0, (k + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))


def split_held_out(train: list[dict], val: list[dict], also: tuple[int, ...] = ()) -> tuple[list[dict], list[dict]]:
    """Without a validation folder, every tenth world seed (seed % 10 == 9) and the seeds in
    `also` are held out, so no held-out frame shares a world with a training frame."""
    if val:
        return train, val
    held = lambda s: s["seed"] % 10 == 9 or s["seed"] in also  # noqa: E731
    return [s for s in train if not held(s)], [s for s in train if held(s)]


def step(opt: torch.optim.Optimizer, sched, loss: torch.Tensor, ema: float | None) -> float:
    """One optimiser step; returns the running mean of the loss shown on the progress bar."""
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    return loss.item() if ema is None else 0.95 * ema + 0.05 * loss.item()


CHECKPOINT_EVERY = 250  # training steps between checkpoints (a few minutes of CPU)


def checkpoint_path(out) -> Path:
    """Where a training run writing `out` keeps its checkpoint (removed when the run ends)."""
    out = Path(out)
    return out.with_name(out.name + ".resume")


def save_checkpoint(out, step: int, **state) -> None:
    """The run's state after `step` steps (models, optimiser, schedule, random streams), written
    whole or not at all (a kill while writing leaves the previous checkpoint)."""
    path = checkpoint_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"step": step, "torch_rng": torch.get_rng_state(), **state}, tmp)
    os.replace(tmp, path)


def load_checkpoint(out, signature: dict) -> dict | None:
    """The checkpoint of an interrupted run writing `out`, if its options (`signature`) are this
    run's; None when there is none. A checkpoint of other options is refused, not mixed in."""
    path = checkpoint_path(out)
    if not path.exists():
        return None
    ck = torch.load(path, map_location="cpu", weights_only=True)  # tensors, numbers, strings: nothing to run
    if ck.get("signature") != signature:
        raise ValueError(f"{path}: a checkpoint of another training run (other options); remove it to start afresh")
    torch.set_rng_state(ck["torch_rng"])
    return ck
