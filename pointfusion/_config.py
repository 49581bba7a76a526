"""Global switches: value validation and the pure-PyTorch reference fallback (docs/conventions.md: "Validation and
error messages", "Reference implementations and the fallback")."""
from __future__ import annotations

import contextlib
import os
import warnings

import torch

_validation = os.environ.get("POINTFUSION_VALIDATE", "1") not in ("0", "false", "False")
_use_reference = os.environ.get("POINTFUSION_USE_REFERENCE", "0") not in ("0", "", "false", "False")
_warned_reference = False


def set_validation(enabled: bool) -> None:
    """Turns on/off the value checks that need a device sync (e.g. CUDA ``lengths`` within [0, N]).

    On by default (env ``POINTFUSION_VALIDATE=0`` turns it off). Shape, dtype and device checks always run;
    CPU value checks always run; inside ``torch.compile`` the synchronising checks are skipped anyway. With
    validation off, out-of-range values are clamped by the kernels (memory-safe, but the result is then
    defined by the clamping, not by your intent).
    """
    global _validation
    _validation = bool(enabled)


def validation_enabled() -> bool:
    return _validation


def syncing_checks_active() -> bool:
    """Whether to run checks that synchronise with the device now (never while tracing for torch.compile)."""
    return _validation and not torch.compiler.is_compiling()


@contextlib.contextmanager
def validation(enabled: bool):
    """Context manager form of :func:`set_validation`."""
    previous = _validation
    set_validation(enabled)
    try:
        yield
    finally:
        set_validation(previous)


def set_use_reference(enabled: bool) -> None:
    """Routes every op to its pure-PyTorch reference in ``pointfusion.reference`` (slow; for debugging, or to
    run on a device the kernels were not built for). Off by default; env ``POINTFUSION_USE_REFERENCE=1``."""
    global _use_reference
    _use_reference = bool(enabled)


def reference_requested() -> bool:
    return _use_reference


def use_reference() -> bool:
    """True when ops must run their reference; warns once so the fallback is never silent."""
    global _warned_reference
    if _use_reference and not _warned_reference:
        _warned_reference = True
        warnings.warn("pointfusion: running the pure-PyTorch reference ops instead of the compiled kernels "
                      "(POINTFUSION_USE_REFERENCE / set_use_reference).", RuntimeWarning,
                      stacklevel=4)  # the user's line: caller -> op wrapper -> reference_fallback -> here
    return _use_reference
