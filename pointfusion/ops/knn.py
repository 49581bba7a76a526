"""``pointfusion.ops.knn``: exact k nearest neighbours of padded, variable-length point clouds."""
from __future__ import annotations

from typing import NamedTuple, Optional

import torch
from torch import Tensor

from .. import _config
from ._common import Checks, call_op, check_lengths_values_all, reference_fallback, register_autocast_fp32

__all__ = ["KNN", "knn"]


class KNN(NamedTuple):
    """Result of :func:`knn`.

    Attributes:
        dist: [B, M, k] squared Euclidean distances, ascending; ``inf`` where ``idx`` is -1. Differentiable
            w.r.t. queries and points.
        idx: [B, M, k] int64 indices into each cloud's points; -1 where the cloud has fewer than k valid points.
    """

    dist: Tensor
    idx: Tensor


def knn(queries: Tensor, points: Tensor, k: int, *, queries_lengths: Optional[Tensor] = None,
        points_lengths: Optional[Tensor] = None) -> KNN:
    """Exact k nearest neighbours of each query among the points of its own cloud.

    Args:
        queries: [B, M, D] float16/bfloat16/float32/float64 (D = 3 is the fast path; any small D works).
        points: [B, N, D], same dtype and device.
        k: number of neighbours, > 0. May exceed the number of valid points: the rest is -1 / inf.
        queries_lengths: optional int64 [B], valid queries per cloud (default M); later rows get -1 / inf.
        points_lengths: optional int64 [B], valid points per cloud (default N); later points are never found.

    Returns:
        :class:`KNN` ``(dist, idx)``, both [B, M, k], sorted by distance; ties broken by the lower point index.

    Points and queries with a NaN/inf coordinate are invalid: never neighbours; an invalid query gets -1 / inf.
    A query that is also a point finds itself at distance 0. float16/bfloat16 inputs are computed in float32;
    under autocast the op runs in float32. Forward and backward are deterministic on the CPU; on CUDA the
    forward is deterministic and the backward uses ``index_add_`` (deterministic when
    ``torch.use_deterministic_algorithms(True)``). With the opt-in reference fallback
    (``pointfusion.set_use_reference(True)``) it runs :func:`pointfusion.reference.knn` instead.

    Example:
        >>> pts = torch.rand(2, 1000, 3)
        >>> dist, idx = pointfusion.ops.knn(pts, pts, 16)   # self included, at distance 0
    """
    if (ref := reference_fallback("knn")) is not None:
        return KNN(*ref(queries, points, k, queries_lengths=queries_lengths, points_lengths=points_lengths))
    if _config.syncing_checks_active() and queries.dim() == 3 and points.dim() == 3:
        check_lengths_values_all("knn", [("queries_lengths", queries_lengths, queries.shape[1], "M"),
                                         ("points_lengths", points_lengths, points.shape[1], "N")])
    dist, idx = call_op(torch.ops.pointfusion.knn.default, queries, points, queries_lengths, points_lengths, k)
    return KNN(dist, idx)


# ---- fake kernel: the same checks as csrc/knn.cpp, then the output shapes ---------------------------------------
@torch.library.register_fake("pointfusion::knn")
def _knn_fake(queries, points, queries_lengths, points_lengths, k):
    check = Checks("knn")
    check(queries.dim() == 3, f"queries must be [B, M, D], got {list(queries.shape)}")
    check(points.dim() == 3, f"points must be [B, N, D], got {list(points.shape)}")
    check(queries.shape[0] == points.shape[0],
           f"queries and points must have the same batch size B, got {queries.shape[0]} and {points.shape[0]}")
    check(queries.shape[2] == points.shape[2],
           f"queries and points must have the same point dimension D, got {queries.shape[2]} and {points.shape[2]}")
    check(queries.shape[2] >= 1, f"point dimension D must be >= 1, got {queries.shape[2]}")
    check(queries.dtype.is_floating_point, f"queries must be a floating-point tensor, got {queries.dtype}")
    check(queries.dtype == points.dtype,
           f"queries and points must have the same dtype, got {queries.dtype} and {points.dtype}")
    check(queries.device == points.device,
           f"queries and points must be on the same device, got {queries.device} and {points.device}")
    check.value(k > 0, f"k must be > 0, got {k}")
    check.lengths("queries_lengths", queries_lengths, queries.shape[0], queries.device)
    check.lengths("points_lengths", points_lengths, queries.shape[0], queries.device)
    B, M = queries.shape[0], queries.shape[1]
    return queries.new_empty((B, M, k)), queries.new_empty((B, M, k), dtype=torch.int64)


# ---- autograd: dist = |q - p[idx]|^2, so the backward is a gather and an index_add (pure PyTorch, hence
# itself differentiable: double backward works) --------------------------------------------------------------------
def knn_dist_backward(queries: Tensor, points: Tensor, idx: Tensor, grad_dist: Tensor) -> tuple[Tensor, Tensor]:
    """Gradients of ``dist`` w.r.t. queries [B, M, D] and points [B, N, D], given idx/grad_dist [B, M, k]."""
    B, M, K = idx.shape
    N, D = points.shape[1], points.shape[2]
    valid = (idx >= 0).unsqueeze(-1)
    idx_c = idx.clamp_min(0)
    nbr = torch.gather(points, 1, idx_c.reshape(B, M * K, 1).expand(B, M * K, D)).reshape(B, M, K, D)
    diff = queries.unsqueeze(2) - nbr
    g = torch.where(valid, 2 * diff * grad_dist.unsqueeze(-1).to(diff.dtype), torch.zeros((), dtype=diff.dtype,
                                                                                         device=diff.device))
    grad_queries = g.sum(2)
    flat = (idx_c + torch.arange(B, device=idx.device).view(B, 1, 1) * N).reshape(-1)
    grad_points = torch.zeros(B * N, D, dtype=points.dtype, device=points.device).index_add(
        0, flat, -g.reshape(-1, D).to(points.dtype)).reshape(B, N, D)
    return grad_queries, grad_points


def _knn_setup_context(ctx, inputs, output):
    queries, points, _, _, _ = inputs
    _, idx = output
    ctx.save_for_backward(queries, points, idx)


def _knn_backward(ctx, grad_dist, grad_idx):
    queries, points, idx = ctx.saved_tensors
    if grad_dist is None:
        return None, None, None, None, None
    grad_queries, grad_points = knn_dist_backward(queries, points, idx, grad_dist)
    return (grad_queries if ctx.needs_input_grad[0] else None,
            grad_points if ctx.needs_input_grad[1] else None, None, None, None)


torch.library.register_autograd("pointfusion::knn", _knn_backward, setup_context=_knn_setup_context)
register_autocast_fp32("knn")
