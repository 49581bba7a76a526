"""Pure-PyTorch references of every pointfusion op: the readable spec and the test oracle (house_style §4.6).

They favour clarity over speed and memory (e.g. ``knn`` materialises all B x M x N distances). They are used
in place of the compiled kernels only when asked for (``pointfusion.set_use_reference(True)`` or
``POINTFUSION_USE_REFERENCE=1``), with a warning.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._reference_fkaconv import LCPFKAConv, fkaconv, lcp_gather, lcp_weights, sample_support  # noqa: F401

__all__ = ["knn", "fkaconv", "sample_support", "LCPFKAConv", "lcp_gather", "lcp_weights"]


def _length_mask(lengths: Optional[Tensor], B: int, size: int, device) -> Tensor:
    """[B, size] bool: True for the first lengths[b] entries of each row (all of them when lengths is None)."""
    ar = torch.arange(size, device=device).expand(B, size)
    if lengths is None:
        return torch.ones(B, size, dtype=torch.bool, device=device)
    return ar < lengths.to(device).view(B, 1)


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
    q_ok = _length_mask(queries_lengths, B, M, q.device) & torch.isfinite(q).all(-1)      # [B, M]
    p_ok = _length_mask(points_lengths, B, N, p.device) & torch.isfinite(p).all(-1)       # [B, N]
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
