"""References of :func:`pointfusion.ops.project_points` and :func:`pointfusion.ops.sparse_depth`.

Each product and sum is its own op, in the order of csrc/include/pointfusion/projection_common.h, so these
references reproduce the kernels' pixels bit for bit. Invalid entries are sent to an extra pixel P that is cut
off at the end.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._common import length_mask

__all__ = ["project_points", "sparse_depth"]


def project_points(points: Tensor, intrinsics: Tensor, image_size, *, lengths: Optional[Tensor] = None,
                   extrinsics: Optional[Tensor] = None) -> tuple[Tensor, Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.project_points`: points [B, N, 3], intrinsics [B, 3, 3] or [3, 3],
    extrinsics [B, 4, 4] or [4, 4] -> (pix [B, N] int64, uv [B, N, 2], depth [B, N]). Differentiable."""
    B, N = points.shape[0], points.shape[1]
    H, W = image_size
    valid = length_mask(lengths, B, N, points.device) & torch.isfinite(points).all(-1)          # [B, N]
    zero = torch.zeros((), dtype=points.dtype, device=points.device)
    x, y, z = torch.where(valid.unsqueeze(-1), points, zero).unbind(-1)  # finite placeholders: no NaN gradients
    if extrinsics is not None:
        E = extrinsics.expand(B, 4, 4).unsqueeze(-1)                                           # [B, 4, 4, 1]
        x, y, z = [E[:, r, 0] * x + E[:, r, 1] * y + E[:, r, 2] * z + E[:, r, 3] for r in range(3)]
    K = intrinsics.expand(B, 3, 3).unsqueeze(-1)                                               # [B, 3, 3, 1]
    q0, q1, q2 = [K[:, r, 0] * x + K[:, r, 1] * y + K[:, r, 2] * z for r in range(3)]
    q2 = torch.where(valid, q2, torch.ones_like(q2))
    u, v = q0 / q2, q1 / q2
    fu, fv = torch.floor(u + 0.5), torch.floor(v + 0.5)
    inside = valid & (z > 0) & (fu >= 0) & (fu < W) & (fv >= 0) & (fv < H)
    pix = torch.where(inside, torch.where(inside, fv, zero).long() * W + torch.where(inside, fu, zero).long(), -1)
    uv = torch.stack([torch.where(valid, u, zero), torch.where(valid, v, zero)], -1)
    return pix, uv, torch.where(valid, z, zero)


def sparse_depth(pix: Tensor, depth: Tensor, image_size, *, reduce: str = "min") -> tuple[Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.sparse_depth`: ``scatter_reduce`` ("amin" or "mean") of the valid
    depths (finite, > 0, pix in [0, H*W)) -> (depth_map [B, 1, H, W], mask [B, 1, H, W] bool).

    Its "min" gradient is torch's (shared among equal depths), not the op's (to the lowest point index)."""
    B, N = pix.shape
    H, W = image_size
    P = H * W
    ok = (pix >= 0) & (pix < P) & torch.isfinite(depth) & (depth > 0)
    idx = torch.where(ok, pix, P)
    out = depth.new_zeros(B, P + 1).scatter_reduce(1, idx, depth, "amin" if reduce == "min" else "mean",
                                                   include_self=False)
    count = torch.zeros(B, P + 1, dtype=torch.int64, device=pix.device).scatter_reduce(
        1, idx, torch.ones_like(idx), "sum")
    return out[:, :P].reshape(B, 1, H, W), (count[:, :P] > 0).reshape(B, 1, H, W)
