"""pointfusion: one RGB image + sparse 3D points -> dense metric depth, with fast point ops.

``import pointfusion`` is light (it imports neither torch nor the compiled ops), so ``pointfusion --help``
answers at once. The compiled ops (``pointfusion._C``) load with ``pointfusion.ops``, which every part of the
package that computes imports: their static registrations must precede the Python fake kernels and autograd
registered there. Every public name below loads on first use.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"
__all__ = ["ops", "nn", "reference", "info", "set_value_checks", "value_checks", "value_checks_enabled",
           "set_use_reference", "predict", "load_model", "Prediction"]

_SUBMODULES = ("ops", "nn", "reference", "models", "losses", "metrics", "baselines", "data", "training",
               "evaluate", "inference", "checkpoint", "cli")
_NAMES = {"predict": "inference", "load_model": "inference", "Prediction": "inference", "info": "_info",
          "set_use_reference": "_config", "set_value_checks": "_config", "value_checks": "_config",
          "value_checks_enabled": "_config"}
# the value-check switch's old names (pointfusion._config.DEPRECATED_NAMES): they work, and warn once
_DEPRECATED = ("set_validation", "validation", "validation_enabled")


def _load_extension():
    """Loads ``pointfusion._C`` once (``pointfusion.ops`` calls this before registering anything)."""
    if "_C" not in globals():
        from ._loader import load_extension

        globals()["_C"] = load_extension()
    return globals()["_C"]


def __getattr__(name: str):
    if name == "_C":
        return _load_extension()
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _NAMES:
        return getattr(importlib.import_module(f".{_NAMES[name]}", __name__), name)
    if name in _DEPRECATED:
        return importlib.import_module("._config", __name__).deprecated_alias(name)
    raise AttributeError(f"module 'pointfusion' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__) | set(_SUBMODULES))
