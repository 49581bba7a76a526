"""pointfusion: one RGB image + sparse 3D points -> dense metric depth, with fast point ops.

The compiled ops are loaded first (their static registrations must precede the Python fake kernels and
autograd in ``pointfusion.ops``).
"""
from __future__ import annotations

from ._loader import load_extension as _load_extension

_C = _load_extension()

from . import ops, nn, reference  # noqa: E402
from ._config import set_use_reference, set_validation, validation, validation_enabled  # noqa: E402
from ._info import info  # noqa: E402

__version__ = "0.1.0"
__all__ = ["ops", "nn", "reference", "info", "set_validation", "validation", "validation_enabled",
           "set_use_reference", "predict", "load_model", "Prediction"]

_LAZY = {"predict": "inference", "load_model": "inference", "Prediction": "inference"}


def __getattr__(name: str):
    # Lazy: `import pointfusion` stays light; the model and checkpoint code load on first use of these names.
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'pointfusion' has no attribute {name!r}")
