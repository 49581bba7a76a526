"""Dense fill of sparse depth: ``densify_uv`` (points given in pixel coordinates) and ``densify`` (3D points).

Sector-nearest inverse-distance weighting in the image plane (the method and its measurements:
docs/ops_densify.md). Pixel convention of every pointfusion op: pixel centres sit at integer coordinates, pixel
(i, j) (row i, column j) covers u in [j - 0.5, j + 0.5) and v in [i - 0.5, i + 0.5).
"""
from __future__ import annotations

import math
import operator
from typing import NamedTuple, Optional, Sequence

import torch
from torch import Tensor

from .. import _config
from ._common import Checks, check_lengths_values, image_size_arg, reference_fallback, register_autocast_fp32
from .projection import project_points

__all__ = ["Densified", "densify", "densify_uv"]

_CHECK = Checks("densify")


class Densified(NamedTuple):
    """Result of :func:`densify_uv` and :func:`densify`.

    Attributes:
        depth: [B, 1, H, W] the dense fill; 0 in the images of clouds without a valid point.
        distance: [B, 1, H, W] distance in pixels from each pixel centre to the nearest valid point; ``inf`` in
            the images of clouds without a valid point.
    """

    depth: Tensor
    distance: Tensor


def densify_uv(uv: Tensor, depth: Tensor, image_size: Sequence[int], *, lengths: Optional[Tensor] = None,
               sectors: int = 4, power: float = 2.0) -> Densified:
    """Dense depth of an H x W grid from sparse points given in pixel coordinates.

    Per pixel centre q and per angular sector around q (``sectors`` = 1, 4 quadrants or 8 octants) the nearest
    valid point is found, and the sector's depth is its depth, blended continuously with the sector's points whose
    squared distance d2 is within a band of the nearest's d1 (weights ``clamp(1 - (d2 - d1) / (d1 / 16 + 1 / 16),
    0, 1)``; an exact tie gives the mean), so that the fill does not jump where two points swap places as the
    nearest. The sectors are taken around q shifted by ``(2^-6, 2^-7)`` px (distances stay those to q), so that
    points on the pixel grid never sit on a sector boundary. The pixel's depth is the inverse-distance weighted mean
    of the (at most ``sectors``) sector depths, with weights ``(d1 + 1e-12)^(-power / 2)`` (d1 in squared pixels),
    so a point on a pixel centre reproduces its depth (unless another point of its sector lies within 0.25 px).
    Exact rules: :func:`pointfusion.reference.densify`, which the opt-in reference fallback
    (``pointfusion.set_use_reference(True)``) runs instead.

    A point is valid when it lies inside ``lengths``, ``uv`` and ``depth`` are finite, ``depth > 0`` and ``uv``
    is inside the pixel area ``[-0.5, W - 0.5) x [-0.5, H - 0.5)``; other points are ignored (not an error).

    Args:
        uv: [B, N, 2] pixel coordinates (u column, v row), float16/bfloat16/float32/float64 (half types are
            computed in float32).
        depth: [B, N] depths, same dtype and device.
        image_size: (H, W) of the output grid, both > 0.
        lengths: optional int64 [B], valid points per cloud (default N).
        sectors: 1 (the nearest point, i.e. a nearest-neighbour fill, with near ties blended), 4 or 8.
        power: the inverse-distance exponent, finite and >= 0 (0: the mean of the sector depths).

    Returns:
        :class:`Densified` ``(depth [B, 1, H, W], distance [B, 1, H, W])``, dtype of ``uv``. **Not
        differentiable**: no gradient flows to ``uv`` or ``depth`` (the outputs are detached).

    Example:
        >>> uv = torch.tensor([[[10.0, 5.0], [40.0, 20.0]]]); z = torch.tensor([[1.0, 3.0]])
        >>> fill, dist = pointfusion.ops.densify_uv(uv, z, (32, 48))
    """
    H, W = image_size_arg("densify", image_size)
    if (ref := reference_fallback("densify")) is not None:
        return Densified(*ref(uv, depth, (H, W), lengths=lengths, sectors=sectors, power=power))
    if _config.syncing_checks_active() and isinstance(uv, Tensor) and uv.dim() == 3:
        check_lengths_values("densify", "lengths", lengths, uv.shape[1], "N")
    if isinstance(power, bool) or not isinstance(power, (int, float)):
        _CHECK.fail(f"power must be a finite number >= 0, got {power!r}", ValueError)
    try:
        if isinstance(sectors, bool):
            raise TypeError
        sectors = operator.index(sectors)                  # int, numpy and 0-dim torch integers
    except TypeError:
        _CHECK.fail(f"sectors must be 1, 4 or 8, got {sectors!r}", ValueError)
    with torch.no_grad():
        dense, dist = torch.ops.pointfusion.densify.default(uv.detach(), depth.detach(), lengths, H, W, sectors,
                                                            float(power))
    return Densified(dense, dist)


def densify(points: Tensor, intrinsics: Tensor, image_size: Sequence[int], *, lengths: Optional[Tensor] = None,
            sectors: int = 4, power: float = 2.0) -> Densified:
    """Dense depth of an H x W grid from sparse 3D points: :func:`project_points`, then :func:`densify_uv`.

    Args:
        points: [B, N, 3] in the camera frame (x right, y down, z forward), float16/bfloat16/float32/float64.
        intrinsics: [B, 3, 3] or [3, 3] K of the output grid (see :func:`scale_intrinsics`), same device.
        image_size: (H, W), both > 0.
        lengths: optional int64 [B], valid points per cloud (default N).
        sectors, power: as :func:`densify_uv`.

    Returns:
        :class:`Densified` ``(depth [B, 1, H, W], distance [B, 1, H, W])``, dtype of ``points``; not
        differentiable. The fill's depth is the camera-frame z; points behind the camera, non-finite or outside
        the grid are ignored.
    """
    H, W = image_size_arg("densify", image_size)
    if not isinstance(points, Tensor) or points.dim() != 3 or points.shape[2] != 3:
        _CHECK.fail("points must be a [B, N, 3] tensor, got "
                    f"{list(points.shape) if isinstance(points, Tensor) else type(points).__name__}", ValueError)
    out_dtype = points.dtype
    compute = torch.float64 if points.dtype == torch.float64 else torch.float32
    with torch.no_grad():
        proj = project_points(points.detach().to(compute), intrinsics.detach().to(compute), (H, W), lengths=lengths)
        res = densify_uv(proj.uv, proj.depth, (H, W), lengths=lengths, sectors=sectors, power=power)
    if out_dtype != compute:
        res = Densified(res.depth.to(out_dtype), res.distance.to(out_dtype))
    return res


# ---- fake kernel: the same checks as csrc/densify.cpp, then the output shapes --------------------------------------
@torch.library.register_fake("pointfusion::densify")
def _densify_fake(uv, depth, lengths, height, width, sectors, power):
    check = _CHECK
    check(uv.dim() == 3 and uv.shape[2] == 2, f"uv must be [B, N, 2], got {list(uv.shape)}")
    check(uv.dtype.is_floating_point, f"uv must be float16, bfloat16, float32 or float64, got {uv.dtype}")
    B, N = uv.shape[0], uv.shape[1]
    check(depth.dim() == 2 and depth.shape[0] == B and depth.shape[1] == N,
          f"depth must be [B, N] = [{B}, {N}] like uv, got {list(depth.shape)}")
    check(depth.dtype == uv.dtype, f"uv and depth must have the same dtype, got {uv.dtype} and {depth.dtype}")
    check(depth.device == uv.device, f"uv and depth must be on the same device, got {uv.device} and {depth.device}")
    check.lengths("lengths", lengths, B, uv.device)
    check.image_size(height, width)
    check.value(sectors in (1, 4, 8), f"sectors must be 1, 4 or 8, got {sectors}")
    check.value(math.isfinite(power) and power >= 0, f"power must be a finite number >= 0, got {power}")
    return uv.new_empty((B, 1, height, width)), uv.new_empty((B, 1, height, width))


register_autocast_fp32("densify")
