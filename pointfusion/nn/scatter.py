"""``pointfusion.nn.ScatterToImage`` and ``pointfusion.nn.GatherFromImage``: point features <-> pixels as modules."""
from __future__ import annotations

from typing import Optional, Sequence

import torch
from torch import Tensor

from ..ops.scatter import gather_from_image, scatter_to_image


class ScatterToImage(torch.nn.Module):
    """Scatters point features into an empty image (no parameters).

    Args:
        reduce: ``"sum"``, ``"mean"`` or ``"max"`` over the points of a pixel.

    Shapes: ``forward(features [B, C, N], pix [B, N] int64, image_size (H, W))`` returns [B, C, H, W], 0 where
    no point landed. ``forward(features, pix, like=image)`` takes (H, W) from an image [B, *, H, W] instead.
    See :func:`pointfusion.ops.scatter_to_image`.
    """

    def __init__(self, reduce: str = "sum"):
        super().__init__()
        if reduce not in ("sum", "mean", "max"):
            raise ValueError(f"pointfusion.nn.ScatterToImage: reduce must be 'sum', 'mean' or 'max', got {reduce!r}")
        self.reduce = reduce

    def forward(self, features: Tensor, pix: Tensor, image_size: Optional[Sequence[int]] = None, *,
                like: Optional[Tensor] = None) -> Tensor:
        if (image_size is None) == (like is None):
            raise ValueError("pointfusion.nn.ScatterToImage: pass exactly one of image_size and like")
        size = image_size if like is None else like.shape[-2:]
        return scatter_to_image(features, pix, size, reduce=self.reduce)

    def extra_repr(self) -> str:
        return f"reduce={self.reduce!r}"


class GatherFromImage(torch.nn.Module):
    """Reads image features at the points' pixels (no parameters).

    Shapes: ``forward(image [B, C, H, W], pix [B, N] int64)`` returns [B, C, N], 0 where pix is -1; channels-last
    images are read in place. See :func:`pointfusion.ops.gather_from_image`.
    """

    def forward(self, image: Tensor, pix: Tensor) -> Tensor:
        return gather_from_image(image, pix)
