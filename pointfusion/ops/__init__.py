"""The custom ops (``torch.ops.pointfusion.*``) with their Python wrappers, fake kernels and autograd.

Importing this package runs every Python-side registration; ``pointfusion/__init__`` loads ``_C`` first.
"""
from .knn import KNN, knn
from .projection import Projection, SparseDepthMap, project_points, scale_intrinsics, sparse_depth
from .scatter import gather_from_image, scatter_to_image

__all__ = ["KNN", "knn"]
__all__ += ["Projection", "SparseDepthMap", "project_points", "scale_intrinsics", "sparse_depth",
            "scatter_to_image", "gather_from_image"]
