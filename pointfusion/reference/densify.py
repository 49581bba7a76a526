"""Reference of :func:`pointfusion.ops.densify_uv` (and so of ``densify``): sector-nearest inverse-distance
weighting over all pixel-point pairs.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._common import length_mask

__all__ = ["densify"]


def densify(uv: Tensor, depth: Tensor, image_size, *, lengths: Optional[Tensor] = None, sectors: int = 4,
            power: float = 2.0, chunk: int = 4096) -> tuple[Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.densify`: sector-nearest inverse-distance weighting, all pairs.

    For every pixel centre q = (j, i) of an H x W grid and every valid point p (inside ``lengths``, ``uv`` and
    ``depth`` finite, ``depth > 0``, ``uv`` inside the pixel area ``[-0.5, W - 0.5) x [-0.5, H - 0.5)``), with
    ``dx = u_p - j``, ``dy = v_p - i``, ``d2 = dx^2 + dy^2``:

    - the sector of p around q: ``sectors=1``: 0; ``4``: ``(dx < 0) + 2 (dy < 0)``; ``8``: twice the quadrant
      plus ``(|dx| < |dy|)`` (exact comparisons, so every backend puts a point in the same sector);
    - per sector, the valid point of smallest ``d2`` (ties: the lower index);
    - ``dense = sum_s w_s z_s / sum_s w_s`` over the sectors that have a point, ``w_s = (d2_s + 1e-12)^(-power/2)``
      (a point on the pixel centre reproduces its depth to float precision), computed as
      ``((min_s d2_s + 1e-12) / (d2_s + 1e-12))^(power/2)`` (the same ratio; it cannot overflow for a large power)
      and summed in sector order;
    - ``distance = sqrt(min_s d2_s)``, in pixels.

    Pixels of a cloud without a valid point get ``dense = 0`` and ``distance = inf``.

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
    for c0 in range(0, H * W, chunk):
        qj, qi = gj[c0:c0 + chunk].view(1, -1, 1), gi[c0:c0 + chunk].view(1, -1, 1)
        dx, dy = u.unsqueeze(1) - qj, v.unsqueeze(1) - qi                                        # [B, P, N]
        d2 = torch.where(ok.unsqueeze(1), dx * dx + dy * dy, inf)
        if sectors == 1:
            sec = torch.zeros_like(d2, dtype=torch.long)
        else:
            sec = (dx < 0).long() + 2 * (dy < 0).long()
            if sectors == 8:
                sec = 2 * sec + (dx.abs() < dy.abs()).long()
        ms, zs = [], []
        for s in range(sectors):
            ds = torch.where(sec == s, d2, inf)
            m, i = ds.min(-1)                                  # min returns the first (lowest) index of ties
            ms.append(m)
            zs.append(z.gather(1, i))
        best = torch.stack(ms).amin(0)
        # w_s = (d2_s + eps)^(-power/2), divided by the nearest point's (the same ratio; no overflow for a large
        # power): ((best + eps) / (d2_s + eps))^(power/2), summed in sector order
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
