"""``pointfusion.nn.KNN``: the kNN op as a module."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ..ops.knn import KNN as KNNResult
from ..ops.knn import knn


class KNN(torch.nn.Module):
    """k nearest neighbours as a module (no parameters).

    Args:
        k: number of neighbours (> 0).

    Shapes: ``forward(queries [B, M, D], points [B, N, D], queries_lengths=None, points_lengths=None)`` returns
    ``KNN(dist [B, M, k], idx [B, M, k] int64)``; see :func:`pointfusion.ops.knn`.
    """

    def __init__(self, k: int):
        super().__init__()
        if not isinstance(k, int) or k <= 0:
            raise ValueError(f"pointfusion.nn.KNN: k must be a positive int, got {k!r}")
        self.k = k

    def forward(self, queries: Tensor, points: Tensor, queries_lengths: Optional[Tensor] = None,
                points_lengths: Optional[Tensor] = None) -> KNNResult:
        return knn(queries, points, self.k, queries_lengths=queries_lengths, points_lengths=points_lengths)

    def extra_repr(self) -> str:
        return f"k={self.k}"
