"""Learning-rate schedules: the paper's per-epoch step decay (:class:`PaperLRDecay`) and warm-up + cosine over the
samples seen (:class:`CosineLR`). Both are callable objects, not lambdas, so that ``LambdaLR.state_dict()`` stores
their settings."""
from __future__ import annotations

import math

__all__ = ["PaperLRDecay", "CosineLR", "paper_lr"]


class PaperLRDecay:
    """LR factor of epoch e: 1 before ``start``, then ``decay ** ((e - start) // every + 1)``.

    With the paper's (0.94, 5, 10): epochs 0-9 x1, 10-14 x0.94, 15-19 x0.94^2, ... A callable object (not a
    lambda) so that ``LambdaLR.state_dict()`` stores its settings.
    """

    def __init__(self, decay: float = 0.94, every: int = 5, start: int = 10):
        self.decay, self.every, self.start = float(decay), int(every), int(start)

    def __call__(self, epoch: int) -> float:
        if epoch < self.start:
            return 1.0
        return self.decay ** ((epoch - self.start) // self.every + 1)


class CosineLR:
    """LR factor after ``samples`` training samples: linear warm-up, then cosine down to ``min_ratio``.

    ``factor = (t + 1) / warmup`` for ``t = samples - start < warmup``, then ``min_ratio + (1 - min_ratio) (1 +
    cos(pi p)) / 2`` with ``p = (t - warmup) / (horizon - warmup)`` clamped to [0, 1]; before ``start`` the
    factor is 1 (a run resumed with a new ``start`` restarts the cycle there).

    With ``horizon_minutes > 0`` the cosine also runs on the clock: ``p`` is the larger of the above and
    ``minutes / horizon_minutes`` (the run's training minutes, passed in), so that a run of a fixed time budget on
    a machine of unknown speed still reaches the floor when its time is up. The warm-up stays in samples.
    """

    def __init__(self, warmup: int, horizon: int, min_ratio: float, start: int = 0, horizon_minutes: float = 0.0):
        self.warmup, self.horizon, self.min_ratio, self.start = int(warmup), int(horizon), float(min_ratio), int(start)
        self.horizon_minutes = float(horizon_minutes)

    def __call__(self, samples: int, minutes: float = 0.0) -> float:
        t = samples - self.start
        if t < 0:
            return 1.0
        if t < self.warmup:
            return (t + 1) / self.warmup
        p = (t - self.warmup) / max(1, self.horizon - self.warmup)
        if self.horizon_minutes > 0:
            p = max(p, minutes / self.horizon_minutes)
        p = min(1.0, max(0.0, p))
        return self.min_ratio + (1 - self.min_ratio) * 0.5 * (1 + math.cos(math.pi * p))


def paper_lr(epoch: int, base: float = 1.2e-4, decay: float = 0.94, every: int = 5, start: int = 10) -> float:
    """The learning rate of (0-based) ``epoch`` under :class:`PaperLRDecay`."""
    return base * PaperLRDecay(decay, every, start)(epoch)
