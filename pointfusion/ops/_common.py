"""Helpers shared by the op wrappers: argument checks, the opt-in reference fallback, dispatch, autocast.

Every error of an op reads ``pointfusion::<op>: <arg> must <rule>, got <value>``, raised through :class:`Checks`:
``RuntimeError`` for shapes, dtypes and devices, ``ValueError`` for values and scalar arguments
(docs/conventions.md, "Validation and error messages").
"""
from __future__ import annotations

from typing import Callable, NoReturn, Optional, Sequence

import torch

from .. import _config


class Checks:
    """The argument checks of one op; every message is prefixed with ``pointfusion::<op>: ``.

    In fake kernels: ``check(cond, msg)`` raises RuntimeError (shape, dtype, device) unless ``cond``;
    ``check.value(cond, msg)`` raises ValueError (values, scalar arguments). Both go through ``torch._check`` /
    ``torch._check_value``, so ``cond`` may be a SymBool. In wrappers (eager code, which torch.compile traces
    and whose ``torch._check`` closures it cannot convert): ``if bad: check.fail(msg, exc)``, which also builds
    the message only on failure. ``lengths`` and ``image_size`` serve both.

    Example:
        >>> check = Checks("knn")
        >>> check(queries.dim() == 3, f"queries must be [B, M, D], got {list(queries.shape)}")
    """

    def __init__(self, op: str):
        self.op = op
        self.prefix = f"pointfusion::{op}: "

    def __call__(self, cond, msg: str) -> None:
        torch._check(cond, lambda: self.prefix + msg)

    def value(self, cond, msg: str) -> None:
        torch._check_value(cond, lambda: self.prefix + msg)

    def fail(self, msg: str, exc: type = RuntimeError) -> NoReturn:
        raise exc(self.prefix + msg) from None  # from None: a failed conversion's own error is noise

    def lengths(self, name: str, lengths: Optional[torch.Tensor], B, device: torch.device) -> None:
        """A lengths argument (None = all valid): int64 [B] on ``device``. RuntimeError otherwise."""
        if lengths is None:
            return
        if lengths.dtype != torch.int64:
            self.fail(f"{name} must be int64, got {lengths.dtype}")
        if lengths.dim() != 1 or lengths.shape[0] != B:
            self.fail(f"{name} must be [B] = [{B}], got {list(lengths.shape)}")
        if lengths.device != device:
            self.fail(f"{name} must be on {device} like the other inputs, got {lengths.device}")

    def image_size(self, height, width) -> None:
        """Both sizes of an output grid > 0 (ValueError)."""
        self.value(height > 0 and width > 0, f"image_size (H, W) must be positive, got ({height}, {width})")


def reference_fallback(name: str) -> Optional[Callable]:
    """The opt-in fallback: ``pointfusion.reference.<name>`` when the user routed the ops to the pure-PyTorch
    references (``pointfusion.set_use_reference(True)`` or ``POINTFUSION_USE_REFERENCE=1``; warns once), else None
    (docs/conventions.md, "Reference implementations and the fallback").

    The only way product code reaches ``pointfusion.reference`` (imported here on first use): each op wrapper
    starts with ``if (ref := reference_fallback("knn")) is not None: return ref(...)``.
    """
    if not _config.use_reference():
        return None
    from .. import reference
    return getattr(reference, name)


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


def check_ranges(op: str, checks: Sequence[tuple]) -> None:
    """Value checks of integer tensors with one device sync for all of them: each ``(name, t, low, high,
    interval)`` needs every entry of ``t`` in [low, high]; the first bad one (in list order) raises
    ``pointfusion::<op>: <name> must lie in <interval>, got values in [lo, hi]`` (ValueError). Empty tensors and
    None pass."""
    checks = [c for c in checks if c[1] is not None and c[1].numel()]
    if not checks:
        return
    for (name, _, low, high, interval), (lo, hi) in zip(checks, value_ranges(*(c[1] for c in checks))):
        if lo < low or hi > high:
            Checks(op).fail(f"{name} must lie in {interval}, got values in [{lo}, {hi}]", ValueError)


def check_lengths_values(op: str, name: str, lengths: Optional[torch.Tensor], size: int, size_name: str) -> None:
    """Value check of a lengths tensor on an accelerator (the C++ CPU kernels check CPU tensors themselves).

    Synchronises with the device, so it is skipped when value checks are off and inside torch.compile.
    """
    check_lengths_values_all(op, [(name, lengths, size, size_name)])


def check_lengths_values_all(op: str, checks: list) -> None:
    """:func:`check_lengths_values` of several ``(name, lengths, size, size_name)`` at once, with one device sync
    for all of them; the first bad one (in list order) raises."""
    check_ranges(op, [(name, t, 0, size, f"[0, {size_name}] = [0, {size}]") for name, t, size, size_name in checks
                      if t is not None and t.device.type != "cpu"])


def register_autocast_fp32(op: str) -> None:
    """Under autocast, run ``op`` on float32 inputs (coordinates and depths stay float32: docs/conventions.md,
    "Mixed precision")."""
    if not hasattr(torch.library, "register_autocast"):  # torch < 2.5: callers cast themselves
        return
    for device_type in ("cuda", "cpu"):
        torch.library.register_autocast(f"pointfusion::{op}", device_type, torch.float32)


def check_pix_values(op: str, pix: torch.Tensor, size: int) -> None:
    """Value check of a pixel-index tensor on an accelerator: every entry in [-1, size) (the C++ CPU kernels check
    CPU tensors themselves). Synchronises with the device: callers skip it when value checks are off."""
    if pix.device.type != "cpu":
        check_ranges(op, [("pix", pix, -1, size - 1, f"[-1, H*W) = [-1, {size})")])


def image_size_arg(op: str, image_size) -> tuple:
    """(H, W) from a 2-sequence (tuple, list, torch.Size); the op itself checks that both are positive."""
    try:
        H, W = image_size
    except (TypeError, ValueError):
        Checks(op).fail(f"image_size must be (H, W), got {image_size!r}", ValueError)
    return H, W
