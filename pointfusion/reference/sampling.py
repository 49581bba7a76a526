"""Reference of :func:`pointfusion.ops.sample_support`: quantized / random / farthest-point support sampling.

Quantized sampling follows ``quantized_pick_knn`` of LightConvPoint v0.2 (``lightconvpoint/src/knn_quantized.cxx``);
docs/fkaconv.md describes the samplers. Index selection on the CPU, one cloud after the other.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from ._common import lengths_or_full

__all__ = ["sample_support"]


def _quantized_order(p, count, n):
    """First ``count`` picks of LightConvPoint's voxel scheme on points already in scan order.

    Args:
        p: [V, 3] finite points, in the random scan order; ``count <= V``.
        count: number of picks.
        n: requested number of support points (sets the initial voxel size).

    Returns:
        int64 [count], positions into ``p``, distinct.
    """
    voxel = float(torch.linalg.vector_norm(p.amax(0) - p.amin(0))) / math.sqrt(n)
    remaining = list(range(p.shape[0]))
    chosen = []
    while len(chosen) < count:
        # C++ int() truncates toward zero, so the cells touching 0 are twice as wide. Keys stay
        # floats (no int32 overflow for tiny voxels); a zero voxel (all points coincide, or underflow
        # after many halvings) is the limit where every distinct position is its own voxel.
        pr = p[remaining]
        keys = (torch.trunc(pr / voxel) if voxel > 0 else pr).tolist()
        seen = set()
        kept = []
        for pos_i, key in zip(remaining, keys):
            key = tuple(key)
            if key in seen:
                kept.append(pos_i)
                continue
            seen.add(key)
            chosen.append(pos_i)
            if len(chosen) == count:
                break
        # Every round picks at least the first remaining point (the key set is fresh each round),
        # so the loop ends after at most `count` rounds.
        remaining = kept
        voxel /= 2
    return torch.tensor(chosen, dtype=torch.int64)


def _fps_order(p, count):
    """Farthest point sampling from ``p[0]``; ties go to the earliest position.

    Args:
        p: [V, 3] finite points; ``1 <= count <= V``.

    Returns:
        int64 [count], distinct positions into ``p``.
    """
    chosen = torch.empty(count, dtype=torch.int64)
    dist = torch.full((p.shape[0],), float("inf"), dtype=p.dtype)
    last = 0
    for i in range(count):
        chosen[i] = last
        dist = torch.minimum(dist, (p - p[last]).square().sum(1))
        dist[last] = -1.0  # below every real distance: never picked again
        last = int(dist.argmax())
    return chosen


def sample_support(points: Tensor, n: int, *, lengths: Optional[Tensor] = None, method: str = "quantized",
                   seed: Optional[int] = None) -> Tensor:
    """Chooses n support points per cloud among its valid points.

    A point is valid when its index is below ``lengths[b]`` and its coordinates are finite; only valid
    points are ever selected. Each cloud's valid points are first put in a random order drawn from a
    ``torch.Generator`` seeded with ``seed`` (one generator for the whole batch, used sample after
    sample), then:

    * ``"quantized"`` (LightConvPoint ``quantized_pick_knn``): voxel size v = (bounding-box diagonal of
      the valid points) / sqrt(n); scan the points in random order and select each point whose voxel
      key ``trunc(p / v)`` (truncation toward zero, like the C++ int cast, no offset by the box
      minimum) has not been seen yet in this round, stopping at n; if short, halve v and rescan the
      points not yet selected with a fresh key set. The output lists the points in selection order.
    * ``"random"``: the first n points of the random order (uniform, without replacement).
    * ``"fps"``: farthest point sampling (Euclidean) starting from the first point of the random order.

    Deviation from LightConvPoint: a cloud with fewer than n valid points returns all of them (in the
    method's order) followed by -1, where LightConvPoint repeats its selections cyclically (q mod
    #selected) to fill n. With at least n valid points both return n distinct points: in
    LightConvPoint the halving always ends with n picks, since each round selects at least one point.
    Keys are computed in the dtype of ``points``; the C++ computes them in float32 over all N points
    (padding included) and draws its order with ``std::random_shuffle``, so selections are not
    bit-identical to LightConvPoint's.

    Args:
        points: [B, N, 3] float, padded point layout (not channel-first).
        n: number of support points per cloud, >= 0.
        lengths: optional int [B], valid points per cloud (default N).
        method: "quantized", "random" or "fps".
        seed: int for a reproducible result; None draws from PyTorch's global generator.

    Returns:
        [B, n] int64 on ``points.device``, indices into each cloud, -1 = none.
    """
    op = "sample_support"
    if points.dim() != 3 or points.shape[2] != 3:
        raise ValueError(f"{op}: points must be [B, N, 3], got {tuple(points.shape)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"{op}: n must be an int >= 0, got {n!r}")
    if method not in ("quantized", "random", "fps"):
        raise ValueError(f"{op}: method must be 'quantized', 'random' or 'fps', got {method!r}")
    B, N, _ = points.shape
    lengths = lengths_or_full(lengths, B, N, "lengths", op)
    pts = points.detach().cpu()
    generator = None if seed is None else torch.Generator().manual_seed(seed)

    # The scan-order setup below repeats pointfusion/ops/sampling.py on purpose: this is the test oracle, kept
    # independent of the product code so that a bug there cannot pass its own check.
    valid = torch.isfinite(pts).all(2) & (torch.arange(N) < lengths[:, None])  # [B, N]
    out = torch.full((B, n), -1, dtype=torch.int64)
    for b in range(B):
        ids = valid[b].nonzero().squeeze(1)
        ids = ids[torch.randperm(ids.numel(), generator=generator)]
        count = min(n, ids.numel())
        if count == 0:
            continue
        if method == "random":
            picked = ids[:count]
        elif method == "fps":
            picked = ids[_fps_order(pts[b, ids], count)]
        else:
            picked = ids[_quantized_order(pts[b, ids], count, n)]
        out[b, :count] = picked
    return out.to(points.device)
