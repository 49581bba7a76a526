"""Helpers shared by the op wrappers."""
from __future__ import annotations

from typing import Optional

import torch


def _any_requires_grad_py(*args) -> bool:
    return any(isinstance(a, torch.Tensor) and a.requires_grad for a in args)


_any_requires_grad = getattr(torch._C, "_any_requires_grad", _any_requires_grad_py)
_functorch_active = getattr(torch._C, "_are_functorch_transforms_active", lambda: False)


def call_op(op, *args):
    """``op(*args)`` for a pointfusion op whose autograd is registered from Python (``torch.library.
    register_autograd``), without that Python layer when no gradient can be needed.

    torch.library's autograd kernel is Python code that runs on every call, also when nothing requires grad
    (it then only redispatches below autograd): tens of microseconds per call, the largest host cost of a small
    op. When grad mode is off or no tensor argument requires grad, this redispatches below autograd directly,
    exactly what that kernel would do (autocast and every other dispatch key still apply). While tracing for
    torch.compile or under functorch transforms the op is called normally.
    """
    if torch.compiler.is_compiling() or (torch.is_grad_enabled() and _any_requires_grad(*args)) \
            or _functorch_active():
        return op(*args)
    with torch._C._AutoDispatchBelowAutograd():
        return op(*args)


def value_ranges(*tensors: torch.Tensor) -> list:
    """[(min, max), ...] of non-empty integer tensors as Python ints, read back with one device sync for all of
    them (each int(t.min()) would wait for the device separately); one ``aminmax`` pass per tensor."""
    pairs = [torch.stack(torch.aminmax(t)) for t in tensors]
    flat = (pairs[0] if len(pairs) == 1 else torch.cat(pairs)).tolist()
    return [(flat[2 * i], flat[2 * i + 1]) for i in range(len(tensors))]


def check_lengths_values(op: str, name: str, lengths: Optional[torch.Tensor], size: int, size_name: str) -> None:
    """Value check of a lengths tensor on an accelerator (the C++ CPU kernels check CPU tensors themselves).

    Synchronises with the device, so it is skipped when validation is off and inside torch.compile.
    """
    check_lengths_values_all(op, [(name, lengths, size, size_name)])


def check_lengths_values_all(op: str, checks: list) -> None:
    """:func:`check_lengths_values` of several ``(name, lengths, size, size_name)`` at once, with one device sync
    for all of them; the first bad one (in list order) raises."""
    checks = [c for c in checks if c[1] is not None and c[1].device.type != "cpu" and c[1].numel()]
    if not checks:
        return
    for (name, _, size, size_name), (lo, hi) in zip(checks, value_ranges(*(c[1] for c in checks))):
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
