"""What the perception training scripts share: the schedule, the held-out split, the options."""

from __future__ import annotations

import argparse
import math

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


def add_common_args(p: argparse.ArgumentParser, weights: str, steps: int, batch: int) -> None:
    p.add_argument("--data", required=True, nargs="+", metavar="DIR",
                   help="training frames: one or more `sgtm datagen` folders")
    p.add_argument("--val", default=None, nargs="+", metavar="DIR",
                   help="held-out frames (default: every tenth world seed of --data)")
    p.add_argument("--hold-out", type=int, nargs="+", default=(), metavar="SEED",
                   help="world seeds held out besides every tenth (e.g. one of a few rollout seeds)")
    p.add_argument("--out", default=weights, help="where to write the weights")
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--batch", type=int, default=batch)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads (more only on an idle machine: busy OpenMP threads on shared cores slow each other many times over)")


def step(opt: torch.optim.Optimizer, sched, loss: torch.Tensor, ema: float | None) -> float:
    """One optimiser step; returns the running mean of the loss shown on the progress bar."""
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    return loss.item() if ema is None else 0.95 * ema + 0.05 * loss.item()
