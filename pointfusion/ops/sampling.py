"""``pointfusion.ops.sample_support``: support-point selection for FKAConv (LightConvPoint's samplers).

Index selection on the CPU, cloud after cloud, in plain PyTorch (not a hot path: LightConvPoint runs it in the data
loader). Its oracle is :func:`pointfusion.reference.sample_support`, which selects the same indices.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from ._common import Checks

__all__ = ["sample_support"]

_METHODS = ("quantized", "random", "fps")
_CHECK = Checks("sample_support")


def sample_support(points: Tensor, n: int, *, lengths: Optional[Tensor] = None, method: str = "quantized",
                   seed: Optional[int] = None) -> Tensor:
    """Chooses ``n`` support points per cloud among its valid points (index below ``lengths[b]``, finite).

    Each cloud's valid points are first put in a random order (one ``torch.Generator`` seeded with ``seed``,
    used sample after sample), then:

    * ``"quantized"`` (LightConvPoint ``quantized_pick_knn``, docs/fkaconv.md): voxel size v = bounding-box
      diagonal / sqrt(n); scanning in the random order, the first point of each new voxel ``trunc(p / v)`` is
      selected until n are; if short, v is halved and the unselected points are rescanned. Spatially even.
    * ``"random"``: uniform without replacement.
    * ``"fps"``: farthest point sampling from the first point of the random order.

    A cloud with fewer than n valid points returns all of them followed by -1 (LightConvPoint repeats its
    picks instead). This is index selection, run on the CPU; it is not a hot path (LightConvPoint runs it in the
    data loader). The opt-in reference fallback does not apply: this op has no compiled kernel.

    Args:
        points: [B, N, 3] float coordinates, padded layout (not channel-first).
        n: number of support points per cloud, >= 0.
        lengths: optional int64 [B], valid points per cloud (default N).
        method: "quantized", "random" or "fps".
        seed: int for a reproducible selection (same seed, same input -> same indices); None draws from
            PyTorch's global generator.

    Returns:
        [B, n] int64 on ``points.device``: indices into each cloud, -1 = none. Gather the support coordinates
        with e.g. ``torch.gather(pos, 2, ids.clamp_min(0)[:, None].expand(-1, 3, -1))`` and pass
        ``support_lengths = (ids >= 0).sum(1)``.

    Raises:
        ValueError: bad shapes, ``n``, ``method`` or ``lengths``.
    """
    if points.dim() != 3 or points.shape[2] != 3:
        _CHECK.fail(f"points must be [B, N, 3], got {list(points.shape)}", ValueError)
    if not points.dtype.is_floating_point:
        _CHECK.fail(f"points must be a floating-point tensor, got {points.dtype}", ValueError)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        _CHECK.fail(f"n must be an int >= 0, got {n!r}", ValueError)
    if method not in _METHODS:
        _CHECK.fail(f"method must be one of {_METHODS}, got {method!r}", ValueError)
    B, N = points.shape[0], points.shape[1]
    if lengths is None:
        lengths = torch.full((B,), N, dtype=torch.int64)
    else:
        if lengths.dtype != torch.int64 or tuple(lengths.shape) != (B,):
            _CHECK.fail(f"lengths must be int64 [B] = [{B}], got {list(lengths.shape)} {lengths.dtype}", ValueError)
        lengths = lengths.detach().cpu()
        if lengths.numel() and (int(lengths.min()) < 0 or int(lengths.max()) > N):
            _CHECK.fail(f"lengths must lie in [0, N] = [0, {N}], got {lengths.tolist()}", ValueError)
    pts = points.detach().cpu()
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    valid = torch.isfinite(pts).all(2) & (torch.arange(N) < lengths[:, None])  # [B, N]
    out = torch.full((B, n), -1, dtype=torch.int64)
    for b in range(B):
        ids = valid[b].nonzero().squeeze(1)
        ids = ids[torch.randperm(ids.numel(), generator=generator)]  # the scan order, one generator for the batch
        count = min(n, ids.numel())
        if count == 0:
            continue
        if method == "random":
            out[b, :count] = ids[:count]
        elif method == "fps":
            out[b, :count] = ids[_farthest_points(pts[b, ids], count)]
        else:
            out[b, :count] = ids[_voxel_picks(pts[b, ids], count, n)]
    return out.to(points.device)


def _voxel_picks(p: Tensor, count: int, n: int) -> Tensor:
    """LightConvPoint's voxel scheme: int64 [count] distinct positions into ``p`` [V, 3] (finite, in scan order,
    count <= V), in selection order.

    Voxel size v = |bbox diagonal| / sqrt(n). Each round keeps, in scan order, the first point of every voxel
    ``trunc(p / v)`` (truncation toward zero like the C++ int cast; float keys, so no overflow for tiny voxels;
    v = 0 makes every distinct position its own voxel) until ``count`` are chosen, then halves v and rescans the
    points not chosen. Each round chooses at least one point, so at most ``count`` rounds run.
    """
    voxel = float(torch.linalg.vector_norm(p.amax(0) - p.amin(0))) / math.sqrt(n)
    remaining = torch.arange(p.shape[0])
    chosen = []
    left = count
    while left > 0:
        pr = p[remaining]
        keys = (torch.trunc(pr / voxel) if voxel > 0 else pr) + 0.0   # + 0.0: -0.0 and 0.0 are one voxel
        order = torch.arange(pr.shape[0])
        for d in (2, 1, 0):                                           # stable: lexicographic, then scan order
            order = order[torch.sort(keys[order, d], stable=True).indices]
        k = keys[order]
        new_voxel = torch.ones(k.shape[0], dtype=torch.bool)
        new_voxel[1:] = (k[1:] != k[:-1]).any(1)
        is_first = torch.zeros(pr.shape[0], dtype=torch.bool)
        is_first[order[new_voxel]] = True                             # the first point of each voxel
        picks = remaining[is_first][:left]
        chosen.append(picks)
        left -= picks.numel()
        remaining = remaining[~is_first]
        voxel /= 2
    return torch.cat(chosen)


def _farthest_points(p: Tensor, count: int) -> Tensor:
    """Farthest point sampling from ``p[0]``: int64 [count] distinct positions into ``p`` [V, 3] (finite,
    1 <= count <= V); ties go to the earliest position."""
    picks = torch.empty(count, dtype=torch.int64)
    nearest = torch.full((p.shape[0],), float("inf"), dtype=p.dtype)   # squared distance to the picked set
    last = 0
    for i in range(count):
        picks[i] = last
        torch.minimum(nearest, (p - p[last]).square().sum(1), out=nearest)
        nearest[last] = -1.0                                          # below every distance: never again
        last = int(nearest.argmax())
    return picks
