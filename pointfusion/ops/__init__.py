"""The custom ops (``torch.ops.pointfusion.*``) with their Python wrappers, fake kernels and autograd.

Importing this package loads the compiled ops (``pointfusion._C``: their static registrations come first), then
runs every Python-side registration (fake kernels, autograd, autocast).
"""
from .. import _load_extension

_load_extension()

# ruff: noqa: E402
from .densify import Densified, densify, densify_uv
from .fkaconv import fkaconv
from .knn import KNN, knn
from .projection import Projection, SparseDepthMap, project_points, scale_intrinsics, sparse_depth
from .sampling import sample_support
from .scatter import gather_from_image, scatter_to_image

__all__ = ["KNN", "knn", "Projection", "SparseDepthMap", "project_points", "scale_intrinsics", "sparse_depth",
           "scatter_to_image", "gather_from_image", "fkaconv", "sample_support",
           "Densified", "densify", "densify_uv"]
