"""Global switches: the value checks of op inputs that need a device sync, and the pure-PyTorch reference fallback
(docs/conventions.md: "Validation and error messages", "Reference implementations and the fallback").

Words: a *value check* reads an op input's values (``lengths`` within [0, N], indices within [-1, N), finite
intrinsics); shape, dtype and device checks read none. *Validation* is the training's evaluation on the
validation frames (``pointfusion.training``), never these checks; ``set_validation`` / ``validation`` /
``validation_enabled`` and ``POINTFUSION_VALIDATE`` are the old, deprecated names of the switch below.
"""
from __future__ import annotations

import contextlib
import functools
import os
import warnings
from typing import Callable, Mapping

import torch

# old name -> new name of the value-check switch (the old ones still work, with a DeprecationWarning once each)
DEPRECATED_NAMES = {"set_validation": "set_value_checks", "validation": "value_checks",
                    "validation_enabled": "value_checks_enabled"}
_ENV, _OLD_ENV = "POINTFUSION_VALUE_CHECKS", "POINTFUSION_VALIDATE"
_warned_deprecated: set[str] = set()


def _warn_deprecated(old: str, new: str, stacklevel: int = 3) -> None:
    """One DeprecationWarning per old name and process (``stacklevel`` 3: the line that used the old name)."""
    if old not in _warned_deprecated:
        _warned_deprecated.add(old)
        warnings.warn(f"{old} is deprecated, use {new} (the same switch; docs/conventions.md, validation and "
                      "error messages)", DeprecationWarning, stacklevel=stacklevel)


def _value_checks_from_env(environ: Mapping[str, str]) -> bool:
    """The switch's initial state: ``POINTFUSION_VALUE_CHECKS=0`` (or ``false``) turns the checks off; default on.
    The deprecated ``POINTFUSION_VALIDATE`` is read when the new variable is unset, and warns once."""
    if _OLD_ENV in environ:
        _warn_deprecated(_OLD_ENV, _ENV, stacklevel=2)
    value = environ.get(_ENV, environ.get(_OLD_ENV, "1"))
    return value not in ("0", "false", "False")


_value_checks = _value_checks_from_env(os.environ)
_use_reference = os.environ.get("POINTFUSION_USE_REFERENCE", "0") not in ("0", "", "false", "False")
_warned_reference = False


def set_value_checks(enabled: bool) -> None:
    """Turns on/off the value checks of op inputs that need a device sync (e.g. CUDA ``lengths`` within [0, N]).

    On by default (env ``POINTFUSION_VALUE_CHECKS=0`` turns it off). Shape, dtype and device checks always run;
    value checks of CPU tensors always run (reading them back is no sync); inside ``torch.compile`` the
    synchronising checks are skipped anyway. With the checks off, out-of-range values are clamped by the kernels
    (memory-safe, but the result is then defined by the clamping, not by your intent).
    """
    global _value_checks
    _value_checks = bool(enabled)


def value_checks_enabled() -> bool:
    """Whether the value checks that need a device sync are on (:func:`set_value_checks`)."""
    return _value_checks


def syncing_checks_active() -> bool:
    """Whether to run checks that synchronise with the device now (never while tracing for torch.compile)."""
    return _value_checks and not torch.compiler.is_compiling()


@contextlib.contextmanager
def value_checks(enabled: bool):
    """Context manager form of :func:`set_value_checks`: ``with pointfusion.value_checks(False): ...``."""
    previous = _value_checks
    set_value_checks(enabled)
    try:
        yield
    finally:
        set_value_checks(previous)


@functools.cache
def deprecated_alias(old: str) -> Callable:
    """The function behind a deprecated public name (``pointfusion.set_validation`` etc., DEPRECATED_NAMES): the new
    function, after a DeprecationWarning the first time any such name is called."""
    new = DEPRECATED_NAMES[old]
    target = globals()[new]

    @functools.wraps(target)
    def alias(*args, **kwargs):
        _warn_deprecated(f"pointfusion.{old}", f"pointfusion.{new}")
        return target(*args, **kwargs)

    alias.__name__ = alias.__qualname__ = old
    alias.__doc__ = f"Deprecated name of :func:`{new}` (warns once).\n\n{target.__doc__}"
    return alias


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
