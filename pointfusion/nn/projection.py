"""``pointfusion.nn.ProjectPoints`` and ``pointfusion.nn.SparseDepth``: the projection ops as modules."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

from ..ops.projection import Projection, SparseDepthMap, project_points, scale_intrinsics, sparse_depth


class ProjectPoints(torch.nn.Module):
    """Projects points into a grid, optionally a resized one (no parameters).

    Args:
        mode: how the grid was resized from the one ``intrinsics`` belongs to, ``"area"`` or ``"stride"``
            (see :func:`pointfusion.ops.scale_intrinsics`); only used when ``src_size`` is given.

    Shapes: ``forward(points [B, N, 3], intrinsics [B, 3, 3] or [3, 3], image_size (H, W), lengths=None,
    extrinsics=None, src_size=None)`` returns ``Projection(pix [B, N] int64, uv [B, N, 2], depth [B, N])``. With
    ``src_size`` (the size of the grid ``intrinsics`` belongs to), the intrinsics are first scaled to
    ``image_size``; see :func:`pointfusion.ops.project_points`.
    """

    def __init__(self, mode: str = "area"):
        super().__init__()
        if mode not in ("area", "stride"):
            raise ValueError(f"pointfusion.nn.ProjectPoints: mode must be 'area' or 'stride', got {mode!r}")
        self.mode = mode

    def forward(self, points: Tensor, intrinsics: Tensor, image_size: Sequence[int], lengths: Optional[Tensor] = None,
                extrinsics: Optional[Tensor] = None, src_size: Optional[Sequence[int]] = None) -> Projection:
        if src_size is not None:
            intrinsics = scale_intrinsics(intrinsics, src_size, image_size, mode=self.mode)
        return project_points(points, intrinsics, image_size, lengths=lengths, extrinsics=extrinsics)

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}"


class SparseDepth(torch.nn.Module):
    """Sparse depth map of projected points (no parameters).

    Args:
        reduce: ``"min"`` (z-buffer, the nearest point wins) or ``"mean"``.

    Shapes: ``forward(pix [B, N] int64, depth [B, N], image_size (H, W))`` returns
    ``SparseDepthMap(depth_map [B, 1, H, W], mask [B, 1, H, W] bool)``; see :func:`pointfusion.ops.sparse_depth`.
    """

    def __init__(self, reduce: str = "min"):
        super().__init__()
        if reduce not in ("min", "mean"):
            raise ValueError(f"pointfusion.nn.SparseDepth: reduce must be 'min' or 'mean', got {reduce!r}")
        self.reduce = reduce

    def forward(self, pix: Tensor, depth: Tensor, image_size: Sequence[int]) -> SparseDepthMap:
        return sparse_depth(pix, depth, image_size, reduce=self.reduce)

    def extra_repr(self) -> str:
        return f"reduce={self.reduce!r}"
