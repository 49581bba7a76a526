"""Helpers shared by the op wrappers."""
from __future__ import annotations

from typing import Optional

import torch




def value_ranges(*tensors: torch.Tensor) -> list:
    """[(min, max), ...] of non-empty integer tensors as Python ints, read back with one device sync for all of
    them (each int(t.min()) would wait for the device separately)."""
    return torch.stack([torch.stack([t.min(), t.max()]) for t in tensors]).tolist()


def check_lengths_values(op: str, name: str, lengths: Optional[torch.Tensor], size: int, size_name: str) -> None:
    """Value check of a lengths tensor on an accelerator (the C++ CPU kernels check CPU tensors themselves).

    Synchronises with the device, so it is skipped when validation is off and inside torch.compile.
    """
    if lengths is None or lengths.device.type == "cpu" or lengths.numel() == 0:
        return
    (lo, hi), = value_ranges(lengths)
    if lo < 0 or hi > size:
        raise ValueError(f"pointfusion::{op}: {name} must lie in [0, {size_name}] = [0, {size}], "
                         f"got values in [{lo}, {hi}]")


def register_autocast_fp32(op: str) -> None:
    """Under autocast, run ``op`` on float32 inputs (coordinates and depths stay float32, house_style §4.8)."""
    if not hasattr(torch.library, "register_autocast"):  # torch < 2.5: callers cast themselves
        return
    for device_type in ("cuda", "cpu"):
        torch.library.register_autocast(f"pointfusion::{op}", device_type, torch.float32)


def check_pix_values(op: str, pix: torch.Tensor, size: int) -> None:
    """Value check of a pixel-index tensor on an accelerator: every entry in [-1, size) (the C++ CPU kernels check
    CPU tensors themselves). Synchronises with the device: callers skip it when validation is off."""
    if pix.device.type == "cpu" or pix.numel() == 0:
        return
    (lo, hi), = value_ranges(pix)
    if lo < -1 or hi >= size:
        raise ValueError(f"pointfusion::{op}: pix must lie in [-1, H*W) = [-1, {size}), got values in [{lo}, {hi}]")


def image_size_arg(op: str, image_size) -> tuple:
    """(H, W) from a 2-sequence (tuple, list, torch.Size); the op itself checks that both are positive."""
    try:
        H, W = image_size
    except (TypeError, ValueError):
        raise ValueError(f"pointfusion::{op}: image_size must be (H, W), got {image_size!r}") from None
    return H, W
