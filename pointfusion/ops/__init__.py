"""The custom ops (``torch.ops.pointfusion.*``) with their Python wrappers, fake kernels and autograd.

Importing this package runs every Python-side registration; ``pointfusion/__init__`` loads ``_C`` first.
"""
from .knn import KNN, knn

__all__ = ["KNN", "knn"]
