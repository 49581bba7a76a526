"""Reference of :func:`pointfusion.ops.knn`: all B x M x N distances, then a stable sort."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._common import length_mask

__all__ = ["knn"]


def knn(queries: Tensor, points: Tensor, k: int, *, queries_lengths: Optional[Tensor] = None,
        points_lengths: Optional[Tensor] = None) -> tuple[Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.knn`: all distances by explicit differences, then a stable sort.

    Args/returns as :func:`pointfusion.ops.knn`: queries [B, M, D], points [B, N, D] -> (dist, idx) [B, M, k].
    A pair is a candidate when the query and the point are valid (inside their lengths, all coordinates
    finite) and their squared distance is finite; candidates are ordered by distance, ties by lower index.
    Differentiable w.r.t. queries and points.
    """
    B, M, D = queries.shape
    N = points.shape[1]
    compute = torch.float64 if queries.dtype == torch.float64 else torch.float32
    q, p = queries.to(compute), points.to(compute)
    q_ok = length_mask(queries_lengths, B, M, q.device) & torch.isfinite(q).all(-1)      # [B, M]
    p_ok = length_mask(points_lengths, B, N, p.device) & torch.isfinite(p).all(-1)       # [B, N]
    d = ((q.unsqueeze(2) - p.unsqueeze(1)) ** 2).sum(-1)                                   # [B, M, N]
    ok = q_ok.unsqueeze(2) & p_ok.unsqueeze(1) & torch.isfinite(d)
    key = torch.where(ok, d.detach(), torch.full_like(d, float("nan")))  # sort puts NaN (= no candidate) last
    order = torch.sort(key, dim=-1, stable=True).indices[..., :k]                         # [B, M, min(k, N)]
    found = ok.gather(-1, order)
    dist = torch.where(found, d.gather(-1, order), torch.full_like(order, float("inf"), dtype=compute))
    idx = torch.where(found, order, torch.full_like(order, -1))
    if order.shape[-1] < k:  # fewer points than k: pad
        pad = k - order.shape[-1]
        dist = torch.cat([dist, dist.new_full((B, M, pad), float("inf"))], -1)
        idx = torch.cat([idx, idx.new_full((B, M, pad), -1)], -1)
    return dist.to(queries.dtype), idx
