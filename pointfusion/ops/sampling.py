"""``pointfusion.ops.sample_support``: support-point selection for FKAConv (LightConvPoint's samplers)."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .. import reference

__all__ = ["sample_support"]

_METHODS = ("quantized", "random", "fps")


def sample_support(points: Tensor, n: int, *, lengths: Optional[Tensor] = None, method: str = "quantized",
                   seed: Optional[int] = None) -> Tensor:
    """Chooses ``n`` support points per cloud among its valid points (index below ``lengths[b]``, finite).

    Each cloud's valid points are first put in a random order (one ``torch.Generator`` seeded with ``seed``,
    used sample after sample), then:

    * ``"quantized"`` (LightConvPoint ``quantized_pick_knn``, fkaconv_spec §1.5): voxel size v = bounding-box
      diagonal / sqrt(n); scanning in the random order, the first point of each new voxel ``trunc(p / v)`` is
      selected until n are; if short, v is halved and the unselected points are rescanned. Spatially even.
    * ``"random"``: uniform without replacement.
    * ``"fps"``: farthest point sampling from the first point of the random order.

    A cloud with fewer than n valid points returns all of them followed by -1 (LightConvPoint repeats its
    picks instead). This is index selection, run on the CPU by the pure-PyTorch implementation
    (``pointfusion.reference.sample_support``); it is not a hot path (LightConvPoint runs it in the data
    loader).

    Args:
        points: [B, N, 3] float coordinates, padded layout (not channel-first).
        n: number of support points per cloud, >= 0.
        lengths: optional int [B], valid points per cloud (default N).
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
        raise ValueError(f"pointfusion::sample_support: points must be [B, N, 3], got {list(points.shape)}")
    if not points.dtype.is_floating_point:
        raise ValueError(f"pointfusion::sample_support: points must be a floating-point tensor, got {points.dtype}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"pointfusion::sample_support: n must be an int >= 0, got {n!r}")
    if method not in _METHODS:
        raise ValueError(f"pointfusion::sample_support: method must be one of {_METHODS}, got {method!r}")
    B, N = points.shape[0], points.shape[1]
    if lengths is not None:
        if lengths.dtype != torch.int64 or tuple(lengths.shape) != (B,):
            raise ValueError(f"pointfusion::sample_support: lengths must be int64 [B] = [{B}], got "
                             f"{list(lengths.shape)} {lengths.dtype}")
        if lengths.numel() and (int(lengths.min()) < 0 or int(lengths.max()) > N):
            raise ValueError(f"pointfusion::sample_support: lengths must lie in [0, N] = [0, {N}], got "
                             f"{lengths.tolist()}")
    return reference.sample_support(points, n, lengths=lengths, method=method, seed=seed)
