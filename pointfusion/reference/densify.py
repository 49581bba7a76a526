"""Reference of :func:`pointfusion.ops.densify_uv` (and so of ``densify``): sector-nearest inverse-distance
weighting with a continuous blend of near ties, over all pixel-point pairs.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._common import length_mask

__all__ = ["densify", "SECTOR_ORIGIN", "BAND_TAU", "BAND_DELTA"]

SECTOR_ORIGIN = (2.0 ** -6, 2.0 ** -7)
"""(du, dv) in pixels: the sectors of pixel (i, j) are taken around (j + du, i + dv), not around the pixel centre."""
BAND_TAU = 2.0 ** -4
"""Relative width of a sector's blend band (a fraction of the nearest's squared distance)."""
BAND_DELTA = 2.0 ** -4
"""Absolute width of a sector's blend band, in squared pixels."""


def densify(uv: Tensor, depth: Tensor, image_size, *, lengths: Optional[Tensor] = None, sectors: int = 4,
            power: float = 2.0, chunk: int = 4096) -> tuple[Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.densify`: sector-nearest inverse-distance weighting, all pairs.

    One function on purpose (about 90 lines, half of them this docstring, the definition): the body follows the
    definition step by step, one chunk of pixels at a time, which reads best for an oracle.

    For every pixel centre q = (j, i) of an H x W grid and every valid point p (inside ``lengths``, ``uv`` and
    ``depth`` finite, ``depth > 0``, ``uv`` inside the pixel area ``[-0.5, W - 0.5) x [-0.5, H - 0.5)``), with
    ``dx = u_p - j``, ``dy = v_p - i``, ``d2 = dx^2 + dy^2`` (the distance to the pixel centre itself) and
    ``sx = u_p - (j + 2^-6)``, ``sy = v_p - (i + 2^-7)`` (the offsets from the sector origin, :data:`SECTOR_ORIGIN`:
    a fixed generic sub-pixel shift, so that points on the pixel grid, up to float noise, never sit on a sector
    boundary):

    - the sector of p around q: ``sectors=1``: 0; ``4``: ``(sx < 0) + 2 (sy < 0)``; ``8``: twice the quadrant
      plus ``(|sx| < |sy|)`` (exact comparisons, so every backend puts a point in the same sector);
    - per sector s, the nearest squared distance ``d1_s = min d2`` of its points, and its depth, the band-weighted
      mean ``z_s = sum_p g_p z_p / sum_p g_p`` of its points with
      ``g_p = clamp(1 - (d2_p - d1_s) / (2^-4 d1_s + 2^-4), 0, 1)`` (:data:`BAND_TAU`, :data:`BAND_DELTA`): the
      nearest point (g = 1) and, blended in continuously, the points whose d2 is within 6.25% + 2^-4 px^2 of its
      (~3% in distance), so that the fill is continuous where two points swap places as the nearest (an exact tie
      gives their mean; duplicates, their mean); when no other point is in the band (almost everywhere), ``z_s`` is
      the nearest point's depth;
    - ``dense = sum_s w_s z_s / sum_s w_s`` over the sectors that have a point, ``w_s = (d1_s + 1e-12)^(-power/2)``
      (a point on the pixel centre reproduces its depth to float precision, unless another point of its sector lies
      within ~0.25 px), computed as ``((min_s d1_s + 1e-12) / (d1_s + 1e-12))^(power/2)`` (the same ratio; it
      cannot overflow for a large power) and summed in sector order;
    - ``distance = sqrt(min_s d1_s)``, in pixels.

    Every product, sum and quotient is rounded on its own in the compute dtype (float32, or float64 for float64
    input). Pixels of a cloud without a valid point get ``dense = 0`` and ``distance = inf``.

    Args:
        uv: [B, N, 2] float32/float64 pixel coordinates (u column, v row; pixel centres at integers).
        depth: [B, N] same dtype.
        image_size: (H, W).
        lengths: int64 [B] valid points per cloud (default N).

    Returns:
        (dense [B, 1, H, W], distance [B, 1, H, W]), dtype of ``uv``. No gradient.
    """
    B, N = depth.shape
    H, W = image_size
    compute = torch.float64 if uv.dtype == torch.float64 else torch.float32
    uv, z = uv.detach().to(compute), depth.detach().to(compute)
    u, v = uv[..., 0], uv[..., 1]
    ok = (length_mask(lengths, B, N, uv.device) & torch.isfinite(u) & torch.isfinite(v) & torch.isfinite(z)
          & (z > 0) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5))                  # [B, N]
    gi, gj = torch.meshgrid(torch.arange(H, device=uv.device, dtype=compute),
                            torch.arange(W, device=uv.device, dtype=compute), indexing="ij")
    gj, gi = gj.reshape(-1), gi.reshape(-1)
    dense = uv.new_zeros(B, H * W)
    dist = uv.new_full((B, H * W), float("inf"))
    if N == 0:                                                 # an empty cloud: min over no point is undefined
        return dense.view(B, 1, H, W).to(uv.dtype), dist.view(B, 1, H, W).to(uv.dtype)
    inf = torch.tensor(float("inf"), dtype=compute, device=uv.device)
    zero = torch.tensor(0.0, dtype=compute, device=uv.device)
    zb = torch.where(ok, z, zero).unsqueeze(1)                                                   # [B, 1, N]
    for c0 in range(0, H * W, chunk):
        qj, qi = gj[c0:c0 + chunk].view(1, -1, 1), gi[c0:c0 + chunk].view(1, -1, 1)
        dx, dy = u.unsqueeze(1) - qj, v.unsqueeze(1) - qi                                        # [B, P, N]
        d2 = torch.where(ok.unsqueeze(1), dx * dx + dy * dy, inf)
        if sectors == 1:
            sec = torch.zeros_like(d2, dtype=torch.long)
        else:
            # q + origin is exact (a power of two added to an integer), so sx < 0 iff u < j + 2^-6, exactly
            sx = u.unsqueeze(1) - (qj + SECTOR_ORIGIN[0])
            sy = v.unsqueeze(1) - (qi + SECTOR_ORIGIN[1])
            sec = (sx < 0).long() + 2 * (sy < 0).long()
            if sectors == 8:
                sec = 2 * sec + (sx.abs() < sy.abs()).long()
        ms, zs = [], []
        for s in range(sectors):
            ins = (sec == s) & ok.unsqueeze(1)
            ds = torch.where(ins, d2, inf)
            m = ds.amin(-1)                                                                      # d1_s [B, P]
            width = (m * BAND_TAU + BAND_DELTA).unsqueeze(-1)
            g = (1 - (ds - m.unsqueeze(-1)) / width).clamp(0, 1)
            g = torch.where(ins & torch.isfinite(m).unsqueeze(-1), g, zero)
            gsum = g.sum(-1)
            ms.append(m)
            zs.append(torch.where(gsum > 0, (g * zb).sum(-1) / gsum.clamp_min(1e-30), zero))
        best = torch.stack(ms).amin(0)
        # w_s = (d1_s + eps)^(-power/2), divided by the nearest point's (the same ratio; no overflow for a large
        # power): ((best + eps) / (d1_s + eps))^(power/2), summed in sector order
        num = torch.zeros_like(best)
        den = torch.zeros_like(best)
        for m, zz in zip(ms, zs):
            found = torch.isfinite(m)
            w = torch.where(found, ((best + 1e-12) / (m + 1e-12)) ** (power / 2), torch.zeros_like(m))
            num = num + w * torch.where(found, zz, torch.zeros_like(m))
            den = den + w
        dense[:, c0:c0 + chunk] = torch.where(den > 0, num / den.clamp_min(1.0), torch.zeros_like(num))
        dist[:, c0:c0 + chunk] = best.double().sqrt().to(compute)   # correctly rounded (torch's float32 CPU sqrt
        #                                                             is not always)
    return dense.view(B, 1, H, W).to(uv.dtype), dist.view(B, 1, H, W).to(uv.dtype)
