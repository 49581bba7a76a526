"""Loads the compiled ops (``pointfusion._C``) with clear errors instead of "undefined symbol"."""
from __future__ import annotations

import importlib
import warnings

import torch

from . import _config


def check_torch_version(built: str, installed: str) -> None:
    """Raises ImportError when ``_C`` was compiled against a different torch than the one installed.

    torch's C++ ABI changes between releases (and between CPU/CUDA builds), so a mismatch would otherwise
    surface as an opaque "undefined symbol" error or, worse, a crash.
    """
    if built != installed:
        raise ImportError(
            f"pointfusion._C was built against torch {built}, but torch {installed} is installed. "
            "The compiled ops only work with the torch they were built for: rebuild them with "
            "`pip install --no-build-isolation -e .` (or `make setup`) in the pointfusion checkout, "
            "or reinstall pointfusion. To run without the compiled ops (slow pure-PyTorch reference), "
            "set POINTFUSION_USE_REFERENCE=1."
        )


def load_extension():
    """Imports and returns ``pointfusion._C`` (running its op registrations), or None when the user asked for
    the reference fallback and the extension cannot be loaded."""
    try:
        build_config = importlib.import_module("pointfusion._build_config")
        check_torch_version(build_config.TORCH_VERSION, torch.__version__)
        return importlib.import_module("pointfusion._C")
    except ImportError as err:
        if _config.reference_requested():
            warnings.warn(f"pointfusion: compiled ops unavailable ({err}); using the pure-PyTorch reference "
                          "because POINTFUSION_USE_REFERENCE is set.", RuntimeWarning, stacklevel=3)
            return None
        if isinstance(err, ModuleNotFoundError) and err.name in ("pointfusion._C", "pointfusion._build_config"):
            raise ImportError(
                "pointfusion: the compiled ops (pointfusion._C) are not built. Build them with "
                "`pip install --no-build-isolation -e .` (or `make setup`) from the pointfusion checkout. "
                "To run without them (slow pure-PyTorch reference), set POINTFUSION_USE_REFERENCE=1."
            ) from err
        if "pointfusion._C was built against" in str(err):
            raise
        raise ImportError(f"pointfusion: cannot load the compiled ops (pointfusion._C): {err}. "
                          "Rebuild with `pip install --no-build-isolation -e .` against the installed torch "
                          f"({torch.__version__}).") from err


def build_facts() -> dict:
    """The facts recorded when ``_C`` was built (empty when it is not available)."""
    try:
        cfg = importlib.import_module("pointfusion._build_config")
    except ImportError:
        return {}
    return {k.lower(): getattr(cfg, k) for k in dir(cfg) if k.isupper()}


