"""Pure-PyTorch references of every pointfusion op: the readable spec and the test oracle (house_style §4.6).

They favour clarity over speed and memory (e.g. ``knn`` materialises all B x M x N distances). They are used
in place of the compiled kernels only when asked for (``pointfusion.set_use_reference(True)`` or
``POINTFUSION_USE_REFERENCE=1``), with a warning.
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from ._reference_fkaconv import LCPFKAConv, fkaconv, lcp_gather, lcp_weights, sample_support  # noqa: F401

__all__ = ["knn", "fkaconv", "sample_support", "LCPFKAConv", "lcp_gather", "lcp_weights"]
__all__ += ["project_points", "sparse_depth", "scatter_to_image", "gather_from_image", "densify"]


def _length_mask(lengths: Optional[Tensor], B: int, size: int, device) -> Tensor:
    """[B, size] bool: True for the first lengths[b] entries of each row (all of them when lengths is None)."""
    ar = torch.arange(size, device=device).expand(B, size)
    if lengths is None:
        return torch.ones(B, size, dtype=torch.bool, device=device)
    return ar < lengths.to(device).view(B, 1)


def knn(queries: Tensor, points: Tensor, k: int, *, queries_lengths: Optional[Tensor] = None,
        points_lengths: Optional[Tensor] = None) -> tuple[Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.knn`: all distances by explicit differences, then a stable sort.

    Args/returns as :func:`pointfusion.ops.knn`: queries [B, M, D], points [B, N, D] -> (dist, idx) [B, M, k].
    A pair is a candidate when the query and the point are valid (inside their lengths, all coordinates
    finite) and their squared distance is finite; candidates are ordered by distance, ties by lower index.
    Differentiable w.r.t. queries and points.
    """
    B, M, D = queries.shape
    N = points.shape[1]
    compute = torch.float64 if queries.dtype == torch.float64 else torch.float32
    q, p = queries.to(compute), points.to(compute)
    q_ok = _length_mask(queries_lengths, B, M, q.device) & torch.isfinite(q).all(-1)      # [B, M]
    p_ok = _length_mask(points_lengths, B, N, p.device) & torch.isfinite(p).all(-1)       # [B, N]
    d = ((q.unsqueeze(2) - p.unsqueeze(1)) ** 2).sum(-1)                                   # [B, M, N]
    ok = q_ok.unsqueeze(2) & p_ok.unsqueeze(1) & torch.isfinite(d)
    key = torch.where(ok, d.detach(), torch.full_like(d, float("nan")))  # sort puts NaN (= no candidate) last
    order = torch.sort(key, dim=-1, stable=True).indices[..., :k]                         # [B, M, min(k, N)]
    found = ok.gather(-1, order)
    dist = torch.where(found, d.gather(-1, order), torch.full_like(order, float("inf"), dtype=compute))
    idx = torch.where(found, order, torch.full_like(order, -1))
    if order.shape[-1] < k:  # fewer points than k: pad
        pad = k - order.shape[-1]
        dist = torch.cat([dist, dist.new_full((B, M, pad), float("inf"))], -1)
        idx = torch.cat([idx, idx.new_full((B, M, pad), -1)], -1)
    return dist.to(queries.dtype), idx


# ---- projection, sparse depth, scatter and gather (pointfusion.ops.projection / pointfusion.ops.scatter) ----------
# Each product and sum is its own op, in the order of csrc/include/pointfusion/projection_common.h, so these
# references reproduce the kernels' pixels bit for bit. Invalid entries are sent to an extra pixel P that is cut
# off at the end.
def project_points(points: Tensor, intrinsics: Tensor, image_size, *, lengths: Optional[Tensor] = None,
                   extrinsics: Optional[Tensor] = None) -> tuple[Tensor, Tensor, Tensor]:
    """Reference of :func:`pointfusion.ops.project_points`: points [B, N, 3], intrinsics [B, 3, 3] or [3, 3],
    extrinsics [B, 4, 4] or [4, 4] -> (pix [B, N] int64, uv [B, N, 2], depth [B, N]). Differentiable."""
    B, N = points.shape[0], points.shape[1]
    H, W = image_size
    valid = _length_mask(lengths, B, N, points.device) & torch.isfinite(points).all(-1)          # [B, N]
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


# ---- dense fill (pointfusion.ops.densify) -------------------------------------------------------------------------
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
    ok = (_length_mask(lengths, B, N, uv.device) & torch.isfinite(u) & torch.isfinite(v) & torch.isfinite(z)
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
