"""References of :func:`pointfusion.ops.scatter_to_image` and :func:`pointfusion.ops.gather_from_image`.

Invalid entries are sent to an extra pixel P that is cut off at the end.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["scatter_to_image", "gather_from_image"]


def scatter_to_image(features: Tensor, pix: Tensor, image_size, *, reduce: str = "sum") -> Tensor:
    """Reference of :func:`pointfusion.ops.scatter_to_image`: ``scatter_reduce`` (include_self=False) of
    features [B, C, N] into a zero image [B, C, H, W]; float16/bfloat16 in float32. Differentiable."""
    B, C, N = features.shape
    H, W = image_size
    P = H * W
    idx = torch.where((pix >= 0) & (pix < P), pix, P).unsqueeze(1).expand(B, C, N)
    compute = torch.float64 if features.dtype == torch.float64 else torch.float32
    out = torch.zeros(B, C, P + 1, dtype=compute, device=features.device).scatter_reduce(
        2, idx, features.to(compute), {"sum": "sum", "mean": "mean", "max": "amax"}[reduce], include_self=False)
    return out[..., :P].reshape(B, C, H, W).to(features.dtype)


def gather_from_image(image: Tensor, pix: Tensor) -> Tensor:
    """Reference of :func:`pointfusion.ops.gather_from_image`: image [B, C, H, W] read at pix [B, N] -> [B, C, N],
    0 where pix is -1. Differentiable (its backward is torch's scatter-add)."""
    B, C, H, W = image.shape
    P = H * W
    flat = torch.cat([image.reshape(B, C, P), image.new_zeros(B, C, 1)], 2)
    idx = torch.where((pix >= 0) & (pix < P), pix, P)
    return flat.gather(2, idx.unsqueeze(1).expand(B, C, pix.shape[1]))
