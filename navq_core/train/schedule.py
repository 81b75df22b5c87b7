"""The learning-rate schedule both trainers use: linear warm-up, then cosine decay."""

from __future__ import annotations

import math


def warmup_cosine(t: int, length: int, lr: float, warmup_iters: int, min_lr_ratio: float) -> float:
    """The rate at iteration ``t`` of a phase of ``length`` iterations: warm-up over
    ``warmup_iters`` (at most length - 1), then cosine from ``lr`` down to ``lr * min_lr_ratio``."""
    warmup = min(warmup_iters, max(length - 1, 0))
    if t < warmup:
        return lr * (t + 1) / (warmup + 1)
    progress = (t - warmup) / max(length - warmup, 1)
    min_lr = lr * min_lr_ratio
    return min_lr + 0.5 * (1.0 + math.cos(math.pi * progress)) * (lr - min_lr)
