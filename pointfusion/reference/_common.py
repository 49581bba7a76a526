"""Helpers shared by the references: which entries of a padded batch are inside their cloud's length."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor


def length_mask(lengths: Optional[Tensor], B: int, size: int, device) -> Tensor:
    """[B, size] bool: True for the first lengths[b] entries of each row (all of them when lengths is None)."""
    ar = torch.arange(size, device=device).expand(B, size)
    if lengths is None:
        return torch.ones(B, size, dtype=torch.bool, device=device)
    return ar < lengths.to(device).view(B, 1)


def lengths_or_full(lengths: Optional[Tensor], B: int, size: int, name: str, op: str) -> Tensor:
    """``lengths`` as int64 [B] on the CPU (``size`` everywhere if None), checked in [0, size] (ValueError)."""
    if lengths is None:
        return torch.full((B,), size, dtype=torch.int64)
    if lengths.shape != (B,) or lengths.dtype.is_floating_point or lengths.dtype == torch.bool:
        raise ValueError(f"{op}: {name} must be an integer tensor of shape [{B}], got "
                         f"{tuple(lengths.shape)} {lengths.dtype}")
    lengths = lengths.detach().to("cpu", torch.int64)
    if bool(((lengths < 0) | (lengths > size)).any()):
        raise ValueError(f"{op}: {name} must lie in [0, {size}], got {lengths.tolist()}")
    return lengths
