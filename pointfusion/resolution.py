"""The working resolution of :func:`pointfusion.predict` and :func:`pointfusion.inference.run_model`: which longer
side(s) a model runs at (:func:`working_side`, :func:`working_sides`, ``max_side``, :data:`DEFAULT_MAX_SIDE` and
:data:`DEFAULT_SIDES`), the size of an image brought there (:func:`working_size`; its intrinsics:
:func:`pointfusion.data.resize_intrinsics`), and the way back to the input's resolution (:func:`upsample_depth`,
joint bilateral). Why and when: the "Large images" paragraph of :mod:`pointfusion.inference`, which re-exports the
public names.
"""
from __future__ import annotations

from typing import Optional, Tuple, Union

import torch
from torch import Tensor, nn

__all__ = ["DEFAULT_MAX_SIDE", "DEFAULT_SIDES", "check_max_side", "working_side", "working_sides", "working_size",
           "upsample_depth"]

DEFAULT_MAX_SIDE = 320
"""Working resolution (longer side, pixels) of ``max_side="auto"`` for a model that does not record the size it was
trained at (:func:`pointfusion.load_model` records it as ``model.trained_image_size``); see
:mod:`pointfusion.inference`."""


DEFAULT_SIDES = ("auto", 640)
"""The default ``max_side`` of :func:`pointfusion.predict`, :func:`pointfusion.inference.run_model` and
``pointfusion eval`` (CLI: ``--max-side auto,640``): the model runs at the side it was trained at and with the
longer side at 640 px (full size for VGA frames and anything smaller), and the two depths are averaged in log (for
the fill model: the fill times exp of the mean of the two corrections). The trained side sees the points as sparse
as in training; the larger run keeps the image's detail (far and small structures). Measured on the shipped small
model (docs/results.md, session 7): against ``"auto"`` alone the mean RMSE over the four real RGB-D sets (640 x 480)
went from 7.7% to 9.5% below linear interpolation (4.2% to 6.5% at 200 points), the model beat the fill in 28 of 32
cells instead of 24, and at 2000 points on every set; it is a little worse with 32 points. The second run is capped
at 640 px because a full-size run of a 1920 x 1440 image takes ~17 s and 2 GB on one CPU thread."""


def check_max_side(max_side, who: str) -> None:
    """ValueError (its message starting with ``who``) unless ``max_side`` is ``"auto"``, an integer >= 8, None / 0
    (full size), or a non-empty tuple / list of those (a multi-resolution run, :func:`working_sides`)."""
    if isinstance(max_side, (tuple, list)):
        if not max_side:
            raise ValueError(f"{who}: max_side is an empty {type(max_side).__name__}; give at least one side")
        for side in max_side:
            if isinstance(side, (tuple, list)):
                raise ValueError(f"{who}: max_side {max_side!r}: a list of sides cannot be nested")
            check_max_side(side, who)
        return
    if max_side == "auto" or max_side is None:
        return
    if isinstance(max_side, bool) or not isinstance(max_side, int) or max_side < 0 or 0 < max_side < 8:
        raise ValueError(f"{who}: max_side must be 'auto', an integer >= 8, None / 0 for full size, or a list of "
                         f"those, got {max_side!r}")


def working_size(H: int, W: int, side: int) -> tuple:
    """(h, w) of an H x W image brought to a longer side of ``side`` pixels."""
    s = side / max(H, W)
    return max(1, round(H * s)), max(1, round(W * s))


def working_side(model: nn.Module, max_side: Union[int, str, None]) -> Optional[int]:
    """The longer side, in pixels, that :func:`pointfusion.inference.run_model` runs ``model`` at for one
    ``max_side`` (not a list: see :func:`working_sides`); None: full size."""
    check_max_side(max_side, "pointfusion.run_model")
    if isinstance(max_side, (tuple, list)):
        raise ValueError(f"pointfusion.run_model: working_side takes one max_side, got the list {max_side!r} (use "
                         "working_sides)")
    if max_side == "auto":
        size = getattr(model, "trained_image_size", None)
        return max(size) if size else DEFAULT_MAX_SIDE
    return max_side or None


def working_sides(model: nn.Module, max_side, image_hw: Optional[Tuple[int, int]] = None) -> Tuple[Optional[int], ...]:
    """The working sides of ``max_side`` (one value or a list of them), each as :func:`working_side` gives it,
    without repeats, in the given order. With ``image_hw`` (H, W), the runs of :func:`pointfusion.inference.run_model`
    on such an image: a side at or above its longer side is None too (the model runs on the image as it is)."""
    sides = max_side if isinstance(max_side, (tuple, list)) else (max_side,)
    check_max_side(max_side, "pointfusion.run_model")
    runs = (working_side(model, side) for side in sides)
    if image_hw is not None:
        runs = (side if side and max(image_hw) > side else None for side in runs)
    return tuple(dict.fromkeys(runs))


@torch.no_grad()
def upsample_depth(depth: Tensor, guide_lo: Tensor, guide: Tensor, *, others=(), sigma_color: float = 0.1,
                   pixels_per_chunk: int = 1 << 21):
    """Joint bilateral upsampling (Kopf et al., SIGGRAPH 2007) of a low-resolution depth map to the resolution
    of its guide image: each output pixel averages its 2 x 2 nearest low-resolution depths with their bilinear
    weights, each multiplied by how alike the guide's colour at the output pixel is to the low-resolution
    guide's colour there (Gaussian, ``sigma_color`` in [0, 1] units, summed over RGB). A depth edge that lies on a
    colour edge stays sharp instead of being smeared across it as bilinear upsampling does; in flat colour it
    is bilinear upsampling.

    Args:
        depth: [h, w] float. guide_lo: [3, h, w] the image the depth was computed from. guide: [3, H, W].
        others: more [h, w] maps upsampled with the same weights (e.g. the confidence).
        pixels_per_chunk: output pixels per step (bounds the memory: about 100 bytes per pixel of a chunk;
            few large steps are much faster than many small ones on a busy CPU).

    Returns:
        [H, W] float32 (a tuple with the upsampled ``others`` after it when they are given).
    """
    h, w = depth.shape
    H, W = guide.shape[-2:]
    maps = torch.stack([depth.float()] + [o.float() for o in others])  # [M, h, w]
    M = maps.shape[0]
    lo = torch.cat([guide_lo.float(), maps])  # colour and maps gathered together: [3 + M, h, w]
    out = torch.empty(M, H, W)
    xl = (torch.arange(W, dtype=torch.float32) + 0.5) * (w / W) - 0.5
    x0 = torch.floor(xl).long()
    fx = xl - x0
    inv2c = 1.0 / (2 * sigma_color ** 2)
    rows = max(1, pixels_per_chunk // max(W, 1))
    for r0 in range(0, H, rows):
        r1 = min(H, r0 + rows)
        yl = (torch.arange(r0, r1, dtype=torch.float32) + 0.5) * (h / H) - 0.5
        y0 = torch.floor(yl).long()
        fy = yl - y0
        g = guide[:, r0:r1].float()
        den = torch.zeros(r1 - r0, W)
        num = torch.zeros(M, r1 - r0, W)
        for dy in (0, 1):
            lo_rows = lo.index_select(1, (y0 + dy).clamp(0, h - 1))  # [3 + M, R, w]
            wy = (fy if dy else 1 - fy)[:, None]
            for dx in (0, 1):
                q = lo_rows.index_select(2, (x0 + dx).clamp(0, w - 1))  # [3 + M, R, W]
                wx = (fx if dx else 1 - fx)[None]
                # a small floor keeps the weights from vanishing where no neighbour has the pixel's colour
                wgt = torch.exp((g - q[:3]).square_().sum(0).mul_(-inv2c)).add_(1e-4).mul_(wy * wx)
                den += wgt
                num += wgt * q[3:]
        out[:, r0:r1] = num / den
    return out[0] if not others else tuple(out)
