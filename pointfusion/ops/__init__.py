"""The custom ops (``torch.ops.pointfusion.*``) with their Python wrappers, fake kernels and autograd.

Importing this package runs every Python-side registration; ``pointfusion/__init__`` loads ``_C`` first.
"""
from .knn import KNN, knn
from .fkaconv import fkaconv
from .sampling import sample_support

__all__ = ["KNN", "knn", "fkaconv", "sample_support"]
