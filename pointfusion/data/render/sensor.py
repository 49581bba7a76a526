"""Camera and depth-sensor models: what a real RGB-D camera does to the rendered image and the exact depth.

Both run on the rendering device, batched, with per-image parameters from the "look" vector that scene layout
draws (:data:`LOOK`) and per-pixel randomness from one generator per image on that device (``gens``), so the
noise is reproducible per device.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["LOOK", "LOOK_COLUMN", "camera_effects", "sensor_depth"]

# per-image camera/sensor parameters ("look" vector); LOOK_COLUMN[name] is the column of a scalar
LOOK = ("exposure", "white_balance", "blur", "image_noise", "z_noise_a", "z_noise_b", "edge_threshold",
        "edge_dilation", "edge_hole_p", "dark_threshold", "grazing_cos", "speckle_p", "max_range")
LOOK_COLUMN = {name: i + (2 if i > 1 else 0) for i, name in enumerate(LOOK)}  # white_balance takes 3 columns (1..3)


def camera_effects(rgb: Tensor, look: Tensor, gens: Sequence[torch.Generator]) -> Tensor:
    """Lens blur (per-image Gaussian sigma) and image noise.

    Args:
        rgb: [B, C, H, W] float in [0, 1] (sRGB).
        look: [B, 15] camera/sensor parameters (columns :data:`LOOK_COLUMN`).
        gens: B generators on ``rgb``'s device.

    Returns:
        [B, C, H, W], clamped to [0, 1].
    """
    B, C, H, W = rgb.shape
    sigma = look[:, LOOK_COLUMN["blur"]].clamp_min(1e-3)
    x = torch.arange(-2, 3, device=rgb.device, dtype=rgb.dtype)
    k1 = torch.exp(-0.5 * (x[None] / sigma[:, None]) ** 2)
    k1 = k1 / k1.sum(-1, keepdim=True)  # [B, 5]
    weight = (k1[:, :, None] * k1[:, None, :]).repeat_interleave(C, 0)[:, None]  # [B*C, 1, 5, 5]
    blurred = F.conv2d(F.pad(rgb.reshape(1, B * C, H, W), (2, 2, 2, 2), mode="replicate"), weight,
                       groups=B * C).reshape(B, C, H, W)
    noise = torch.stack([torch.randn(C, H, W, generator=gg, device=rgb.device) for gg in gens])
    return (blurred + noise * look[:, LOOK_COLUMN["image_noise"], None, None, None]).clamp(0, 1)


def _depth_edges(z: Tensor, valid: Tensor, look: Tensor) -> Tensor:
    """Pixels at depth discontinuities, dilated per image, bool [B, 1, H, W].

    Inverse depth is affine in (u, v) on a plane, so its second difference (along rows, columns and both
    diagonals) is 0 on slanted planes at any resolution; requiring a large jump to a neighbour as well leaves
    creases (room corners), where real sensors do fine, alone.
    """
    B, _, H, W = z.shape
    w = torch.where(valid, 1.0 / z.clamp_min(1e-3), torch.zeros_like(z))
    wp = F.pad(w, (1, 1, 1, 1), mode="replicate")
    curv, jump = torch.zeros_like(z), torch.zeros_like(z)
    for (ay, ax), (by, bx) in (((0, 1), (2, 1)), ((1, 0), (1, 2)), ((0, 0), (2, 2)), ((0, 2), (2, 0))):
        a, b = wp[..., ay:ay + H, ax:ax + W], wp[..., by:by + H, bx:bx + W]
        curv = torch.maximum(curv, (a + b - 2 * w).abs())
        jump = torch.maximum(jump, torch.maximum((a - w).abs(), (b - w).abs()))
    thr = look[:, LOOK_COLUMN["edge_threshold"], None, None, None] * w
    edge = valid & (curv > thr) & (jump > 2 * thr)
    for b in range(B):
        k = int(look[b, LOOK_COLUMN["edge_dilation"]])
        if k > 0:
            edge[b] = F.max_pool2d(edge[b:b + 1].float(), 2 * k + 1, 1, k)[0] > 0
    return edge


def sensor_depth(z: Tensor, albedo: Tensor, spec: Tensor, normal: Tensor, d: Tensor, look: Tensor,
                 gens: Sequence[torch.Generator], *, noise: bool, holes: bool) -> Tensor:
    """Sensor-like depth: noise and holes on top of the exact depth.

    Args:
        z: [B, 1, H, W] exact depth, 0 where nothing is hit.
        albedo: [B, H W, 3] linear albedo of the hit surfaces (dark ones return no signal).
        spec: [B, H W] specular term (saturated highlights give holes).
        normal: [B, H W, 3] world normals; d: [B, H W, 3] world ray directions (grazing angles give holes).
        look: [B, 15] camera/sensor parameters (columns :data:`LOOK_COLUMN`).
        gens: B generators on ``z``'s device.
        noise: add noise of sigma = a z + b z^2.
        holes: make holes at depth edges, on dark, shiny and grazing surfaces, at random pixels and beyond the
            maximum range.

    Returns:
        [B, 1, H, W] depth, 0 = invalid.
    """
    B, _, H, W = z.shape
    col = {k: look[:, i, None, None, None] for k, i in LOOK_COLUMN.items()}  # [B, 1, 1, 1] each
    valid = z > 0
    out = z
    if noise:
        eps = torch.stack([torch.randn(1, H, W, generator=gg, device=z.device) for gg in gens])
        sigma = col["z_noise_a"] * z + col["z_noise_b"] * z * z
        out = torch.where(valid, (z + sigma * eps).clamp_min(1e-3), z)
    if not holes:
        return out
    keep = valid & (z <= col["max_range"])
    edge = _depth_edges(z, valid, look)
    rand = torch.stack([torch.rand(2, H, W, generator=gg, device=z.device) for gg in gens])
    keep &= ~(edge & (rand[:, :1] < col["edge_hole_p"]))
    lum = albedo.mean(-1).reshape(B, 1, H, W)
    keep &= lum >= col["dark_threshold"] ** 2.2  # dark (low-reflectance) surfaces return no signal
    keep &= spec.reshape(B, 1, H, W) < 0.5  # saturated specular highlights
    cosang = ((normal * F.normalize(d, dim=-1)).sum(-1).abs()).reshape(B, 1, H, W)
    keep &= cosang >= col["grazing_cos"]  # grazing angles
    keep &= rand[:, 1:] >= col["speckle_p"]  # random speckle
    return torch.where(keep, out, torch.zeros_like(out))
