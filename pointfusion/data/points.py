"""Sparse point patterns sampled from a depth map, as camera-frame 3D points.

Three patterns, as the sensors that give sparse depth:

- :func:`uniform_points`: exactly n points drawn uniformly without replacement among the valid pixels (the
  paper's "random" points; NLSPN's ``randperm`` protocol, not sparse-to-dense's Bernoulli one whose count varies).
- :func:`sfm_points`: an SfM-like pattern (COLMAP-style): points at corners and textured areas, uneven, absent
  from textureless regions and from random unreconstructed parts, with depth noise proportional to depth and a few
  gross outliers.
- :func:`lidar_points`: a spinning-LiDAR pattern: scan lines at the elevations of ``beams`` lasers, one return
  every azimuth step.

:func:`sample_points` picks one of them by name; :func:`draw_points` is what training, validation and the
evaluation sweep draw per frame (a named pattern, the LiDAR model and tilt drawn at random too, from one CPU
generator).

Shapes: a single depth map ([H, W] or [1, H, W]) gives points [N, 3]; a batch [B, 1, H, W] gives padded points
[B, N, 3] (zeros after each cloud's length) and ``lengths`` int64 [B]. ``K`` is [3, 3] or [B, 3, 3]. Points are
back-projected at pixel centres (docs/data.md#conventions), so a noise-free point projects exactly onto the pixel it was
sampled from. Randomness comes from ``generator`` (a ``torch.Generator``; on another device than the depth map,
numbers are drawn there and moved).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from .camera import backproject, depth_to_points, pixel_index, points_to_depth, project

__all__ = ["uniform_points", "sfm_points", "lidar_points", "sample_points", "draw_points", "PATTERNS", "LIDAR_PRESETS",
           "project", "backproject", "pixel_index", "depth_to_points", "points_to_depth"]

PATTERNS = ("uniform", "sfm", "lidar")
# Vertical fields of view (degrees, low to high) of common spinning LiDARs.
LIDAR_PRESETS = {
    "hdl64": {"beams": 64, "vertical_fov": (-24.8, 2.0)},  # Velodyne HDL-64E (KITTI)
    "hdl32": {"beams": 32, "vertical_fov": (-30.67, 10.67)},
    "vlp16": {"beams": 16, "vertical_fov": (-15.0, 15.0)},
}

# the presets in the order draw_points indexes them with its random draw (fixed: it decides which LiDAR a seed gets)
_LIDAR_DRAW_ORDER = ("hdl64", "hdl32", "vlp16")

Points = Union[Tensor, Tuple[Tensor, Tensor]]


# ---- helpers ------------------------------------------------------------------------------------------------
def _batch(depth: Tensor, K: Tensor, func: str) -> Tuple[Tensor, Tensor, bool]:
    """depth as [B, 1, H, W] and K as [B, 3, 3]; whether the input was batched."""
    if depth.dim() == 2:
        d, batched = depth[None, None], False
    elif depth.dim() == 3 and depth.shape[0] == 1:
        d, batched = depth[None], False
    elif depth.dim() == 4 and depth.shape[1] == 1:
        d, batched = depth, True
    else:
        raise ValueError(f"{func}: depth must be [H, W], [1, H, W] or [B, 1, H, W], got {list(depth.shape)}")
    if not d.is_floating_point():
        raise ValueError(f"{func}: depth must be a float tensor (metres), got {d.dtype}")
    B = d.shape[0]
    if K.shape == (3, 3):
        Kb = K.expand(B, 3, 3)
    elif K.dim() == 3 and K.shape[1:] == (3, 3) and K.shape[0] == B:
        Kb = K
    else:
        raise ValueError(f"{func}: K must be [3, 3] or [B, 3, 3] with B = {B}, got {list(K.shape)}")
    return d, Kb.to(d.device, d.dtype), batched


def _rand(shape, generator: Optional[torch.Generator], device, kind: str = "rand") -> Tensor:
    fn = {"rand": torch.rand, "randn": torch.randn}[kind]
    if generator is None:
        return fn(shape, device=device)
    return fn(shape, generator=generator, device=generator.device).to(device)


def _valid(d: Tensor) -> Tensor:
    return torch.isfinite(d) & (d > 0)


def _gather_points(d: Tensor, K: Tensor, flat: Tensor, ok: Tensor, jitter: Optional[Tensor] = None):
    """Back-project the pixels ``flat`` [B, N] (row-major indices) where ``ok`` [B, N]; zeros elsewhere."""
    B, _, H, W = d.shape
    flat = torch.where(ok, flat, torch.zeros_like(flat))
    z = torch.gather(d.reshape(B, -1), 1, flat)
    u = (flat % W).to(d.dtype)
    v = torch.div(flat, W, rounding_mode="floor").to(d.dtype)
    if jitter is not None:
        u, v = u + jitter[..., 0], v + jitter[..., 1]
    pts = backproject(u, v, z, K)
    return torch.where(ok[..., None], pts, torch.zeros_like(pts))


def _compact(points: Tensor, ok: Tensor) -> Tuple[Tensor, Tensor]:
    """Move the rows where ``ok`` to the front of each cloud (stable); returns (points, lengths)."""
    order = torch.argsort((~ok).to(torch.uint8), dim=1, stable=True)
    pts = torch.gather(points, 1, order[..., None].expand(-1, -1, 3))
    lengths = ok.sum(1)
    keep = torch.arange(points.shape[1], device=points.device)[None] < lengths[:, None]
    return torch.where(keep[..., None], pts, torch.zeros_like(pts)), lengths


def _out(points: Tensor, lengths: Tensor, batched: bool) -> Points:
    if batched:
        return points, lengths
    return points[0, :int(lengths[0])]


def _topk_keys(keys: Tensor, n: int) -> Tuple[Tensor, Tensor]:
    """The n largest keys per row (ties broken by index); rows with fewer finite keys get ``ok`` False."""
    k = min(n, keys.shape[1])
    vals, idx = keys.topk(k, dim=1)
    ok = vals > -math.inf
    if k < n:  # fewer pixels than asked: pad so the padded width is always n
        pad = n - k
        idx = torch.cat([idx, idx.new_zeros(idx.shape[0], pad)], 1)
        ok = torch.cat([ok, ok.new_zeros(ok.shape[0], pad)], 1)
    return idx, ok


# ---- uniform --------------------------------------------------------------------------------------------------
def uniform_points(depth: Tensor, K: Tensor, n: int, *, generator: Optional[torch.Generator] = None,
                   mask: Optional[Tensor] = None) -> Points:
    """Exactly ``n`` points, uniformly without replacement among the valid pixels (all of them if fewer).

    Args:
        depth: [H, W], [1, H, W] or [B, 1, H, W] float metres; 0, negative or non-finite = invalid.
        K: [3, 3] or [B, 3, 3].
        n: number of points per image, >= 0.
        generator: optional ``torch.Generator`` for reproducibility.
        mask: optional bool, same shape as ``depth``: only pixels where it is True are eligible.

    Returns:
        [min(n, valid), 3] points for one image; for a batch ``(points [B, n, 3], lengths [B])``, padded with
        zeros. Points come in random order, at pixel centres, with z = the depth value.
    """
    if n < 0:
        raise ValueError(f"uniform_points: n must be >= 0, got {n}")
    d, Kb, batched = _batch(depth, K, "uniform_points")
    B = d.shape[0]
    valid = _valid(d)
    if mask is not None:
        valid &= mask.reshape(d.shape).to(valid.device)
    keys = _rand(valid.shape, generator, d.device).reshape(B, -1)
    keys = torch.where(valid.reshape(B, -1), keys, torch.full_like(keys, -math.inf))
    idx, ok = _topk_keys(keys, n)
    pts = _gather_points(d, Kb, idx, ok)
    return _out(pts, ok.sum(1), batched)


# ---- SfM-like -----------------------------------------------------------------------------------------------
def _corner_response(rgb: Tensor) -> Tuple[Tensor, Tensor]:
    """Shi-Tomasi response (smallest structure-tensor eigenvalue) and gradient magnitude, [B, 1, H, W] each."""
    grey = (0.299 * rgb[:, 0:1] + 0.587 * rgb[:, 1:2] + 0.114 * rgb[:, 2:3])
    sob = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], device=rgb.device,
                       dtype=rgb.dtype) / 8
    g = F.pad(grey, (1, 1, 1, 1), mode="replicate")
    gx = F.conv2d(g, sob[None, None])
    gy = F.conv2d(g, sob.t()[None, None])
    tensor = torch.cat([gx * gx, gy * gy, gx * gy], 1)
    tensor = F.avg_pool2d(F.pad(tensor, (2, 2, 2, 2), mode="replicate"), 5, 1)  # 5x5 window
    ixx, iyy, ixy = tensor[:, 0:1], tensor[:, 1:2], tensor[:, 2:3]
    lam_min = (ixx + iyy) / 2 - torch.sqrt(((ixx - iyy) / 2) ** 2 + ixy ** 2)
    return lam_min.clamp_min(0), torch.sqrt(gx * gx + gy * gy)


def _smooth_field(B: int, H: int, W: int, cells: int, generator, device, dtype) -> Tensor:
    """A random smooth field in [0, 1], [B, 1, H, W]: bicubic upsampling of a coarse uniform grid."""
    gh, gw = max(2, round(cells * H / max(H, W))), max(2, round(cells * W / max(H, W)))
    coarse = _rand((B, 1, gh, gw), generator, device).to(dtype)
    return F.interpolate(coarse, size=(H, W), mode="bicubic", align_corners=True).clamp(0, 1)


def sfm_points(rgb: Tensor, depth: Tensor, K: Tensor, n: int, *, depth_noise: float = 0.01,
               outlier_ratio: float = 0.02, pixel_noise: float = 0.0, coverage: float = 0.6,
               edge_weight: float = 0.05, generator: Optional[torch.Generator] = None) -> Points:
    """An SfM-like pattern: up to ``n`` points, concentrated on corners and texture, with COLMAP-like errors.

    Pixels are drawn without replacement with probability proportional to a feature score: the Shi-Tomasi corner
    response, boosted at its local maxima (5x5, as keypoint detectors keep), plus ``edge_weight`` times the
    gradient magnitude; textureless pixels score (almost) 0. A random smooth coverage field then removes whole
    regions, as parts of a scene that SfM fails to reconstruct. The chosen points get log-normal depth noise
    (relative std ``depth_noise``, the point slides along its ray), and ``outlier_ratio`` of them a gross error
    (depth times a factor in [1.25, 2.5] or its inverse).

    Args:
        rgb: [3, H, W] or [B, 3, H, W] float in [0, 1] (same batch layout as ``depth``).
        depth: [H, W], [1, H, W] or [B, 1, H, W] float metres; 0 = invalid (never sampled).
        K: [3, 3] or [B, 3, 3].
        n: points per image (fewer where fewer pixels have a feature score).
        depth_noise: relative depth noise std (0.01 = 1 %).
        outlier_ratio: fraction of points with a gross depth error.
        pixel_noise: std in pixels of a reprojection error added before back-projection (0 = on pixel centres).
        coverage: strength of the random removal of regions, in [0, 1] (0 = none).
        edge_weight: weight of plain gradient magnitude against corners.
        generator: optional ``torch.Generator``.

    Returns:
        As :func:`uniform_points`.
    """
    if n < 0:
        raise ValueError(f"sfm_points: n must be >= 0, got {n}")
    if not 0 <= outlier_ratio <= 1 or depth_noise < 0 or pixel_noise < 0 or not 0 <= coverage <= 1:
        raise ValueError(f"sfm_points: need depth_noise >= 0, pixel_noise >= 0, outlier_ratio and coverage in "
                         f"[0, 1]; got {depth_noise}, {pixel_noise}, {outlier_ratio}, {coverage}")
    d, Kb, batched = _batch(depth, K, "sfm_points")
    B, _, H, W = d.shape
    img = rgb[None] if rgb.dim() == 3 else rgb
    if img.shape != (B, 3, H, W):
        raise ValueError(f"sfm_points: rgb must be [3, H, W] / [B, 3, H, W] matching depth {list(d.shape)}, "
                         f"got {list(rgb.shape)}")
    img = img.to(d.device, d.dtype)
    corner, grad = _corner_response(img)
    scale = corner.reshape(B, -1).amax(1).clamp_min(1e-12)[:, None, None, None]
    corner = corner / scale
    peaks = (corner == F.max_pool2d(corner, 5, 1, 2)) & (corner > 0.01)
    gscale = grad.reshape(B, -1).amax(1).clamp_min(1e-12)[:, None, None, None]
    score = corner * (1.0 + 9.0 * peaks) + edge_weight * grad / gscale
    score = torch.where(score > 1e-3, score, torch.zeros_like(score))  # textureless: no points
    if coverage > 0:
        field = _smooth_field(B, H, W, 4, generator, d.device, d.dtype)
        score = score * (1 - coverage + coverage * field) ** 4
    valid = _valid(d) & (score > 0)
    gumbel = -torch.log(-torch.log(_rand(d.shape, generator, d.device).to(d.dtype).clamp(1e-12, 1 - 1e-7)))
    keys = torch.where(valid, torch.log(score.clamp_min(1e-30)) + gumbel, torch.full_like(d, -math.inf))
    idx, ok = _topk_keys(keys.reshape(B, -1), n)  # Gumbel top-k = weighted sampling without replacement
    N = idx.shape[1]
    jitter = _rand((B, N, 2), generator, d.device, "randn").to(d.dtype) * pixel_noise if pixel_noise else None
    pts = _gather_points(d, Kb, idx, ok, jitter)
    factor = torch.exp(_rand((B, N), generator, d.device, "randn").to(d.dtype) * depth_noise)
    outlier = _rand((B, N), generator, d.device) < outlier_ratio
    gross = torch.exp(math.log(1.25) + (math.log(2.5) - math.log(1.25)) * _rand((B, N), generator, d.device))
    gross = torch.where(_rand((B, N), generator, d.device) < 0.5, gross, 1.0 / gross).to(d.dtype)
    factor = torch.where(outlier, factor * gross, factor)
    pts = pts * factor[..., None]  # scaling a camera-frame point moves it along its ray
    return _out(pts, ok.sum(1), batched)


# ---- LiDAR ----------------------------------------------------------------------------------------------------
def lidar_points(depth: Tensor, K: Tensor, *, beams: int = 64, vertical_fov: Tuple[float, float] = (-24.8, 2.0),
                 azimuth_step: float = 0.17, pitch: float = 0.0, beam_jitter: float = 0.0, dropout: float = 0.0,
                 max_range: float = math.inf, generator: Optional[torch.Generator] = None) -> Points:
    """A spinning-LiDAR pattern: one return per (beam, azimuth) that falls in the image.

    The LiDAR sits at the camera centre with its spin axis along the camera's -y (up) axis, tilted by ``pitch``.
    Beam k points at elevation ``e_k`` (evenly spaced over ``vertical_fov``, plus a fixed random offset of std
    ``beam_jitter``), and fires every ``azimuth_step`` degrees (random phase). Each ray's direction is projected,
    rounded to a pixel, and the point is that pixel's depth back-projected at the pixel centre (as KITTI's
    ``velodyne_raw`` maps are made), so every point lies on the scan curve of its beam: the curve
    ``v = cy - fy tan(e) sqrt(1 + ((u - cx)/fx)^2)`` for ``pitch = 0`` (a straight row only at the centre column).
    Pixels hit by two rays give one point.

    Args:
        depth: [H, W], [1, H, W] or [B, 1, H, W] float metres; rays that land on invalid depth give no return.
        K: [3, 3] or [B, 3, 3].
        beams: number of lasers (64, 32, 16...; see :data:`LIDAR_PRESETS`).
        vertical_fov: (lowest, highest) beam elevation in degrees, positive up.
        azimuth_step: horizontal angular resolution in degrees (0.17 is an HDL-64E at 10 Hz; at KITTI's
            resolution that is about every second pixel column).
        pitch: LiDAR tilt relative to the camera about the camera x axis, degrees, positive = LiDAR looks up.
        beam_jitter: std of a random per-beam elevation offset, degrees (real beams are not evenly spaced).
        dropout: probability that a return is missing.
        max_range: returns with z beyond this (metres) are dropped.
        generator: optional ``torch.Generator``.

    Returns:
        As :func:`uniform_points`, but the count is set by the scene: [N, 3] or ``(points [B, Nmax, 3],
        lengths)``. Points are ordered beam by beam, each beam by azimuth.
    """
    if beams < 1 or azimuth_step <= 0 or not vertical_fov[0] <= vertical_fov[1]:
        raise ValueError(f"lidar_points: need beams >= 1, azimuth_step > 0, vertical_fov (low, high) ordered; "
                         f"got {beams}, {azimuth_step}, {vertical_fov}")
    d, Kb, batched = _batch(depth, K, "lidar_points")
    B, _, H, W = d.shape
    dev, dt = d.device, d.dtype
    lo, hi = map(math.radians, vertical_fov)
    elev = torch.linspace(hi, lo, beams, device=dev, dtype=dt) if beams > 1 else torch.tensor([(hi + lo) / 2],
                                                                                               device=dev, dtype=dt)
    elev = elev[None].expand(B, beams)
    if beam_jitter:
        elev = elev + _rand((B, beams), generator, dev, "randn").to(dt) * math.radians(beam_jitter)
    # azimuths spanning the image width (with margin for pitch/roll), random phase
    fx, cx = Kb[:, 0, 0], Kb[:, 0, 2]
    a_lo = torch.atan((-0.5 - cx) / fx).min()
    a_hi = torch.atan((W - 0.5 - cx) / fx).max()
    step = math.radians(azimuth_step)
    span = float(a_hi - a_lo) * 1.1 + 2 * step
    n_az = int(math.ceil(span / step)) + 1
    phase = _rand((B, 1), generator, dev).to(dt) * step
    az = (float(a_lo) - 0.05 * float(a_hi - a_lo) - step) + phase + step * torch.arange(n_az, device=dev, dtype=dt)
    e, a = elev[:, :, None], az[:, None, :]  # [B, beams, 1], [B, 1, n_az]
    dirs = torch.stack([torch.cos(e) * torch.sin(a), -torch.sin(e).expand(-1, -1, n_az), torch.cos(e) * torch.cos(a)],
                       -1).reshape(B, -1, 3)
    if pitch:
        p = math.radians(pitch)
        y, z = dirs[..., 1], dirs[..., 2]
        dirs = torch.stack([dirs[..., 0], math.cos(p) * y - math.sin(p) * z, math.sin(p) * y + math.cos(p) * z], -1)
    uv, z = project(dirs, Kb)
    front = z > 1e-6
    pix = pixel_index(torch.where(front[..., None], uv, torch.full_like(uv, -10.0)))
    inside = front & (pix[..., 0] >= 0) & (pix[..., 0] < W) & (pix[..., 1] >= 0) & (pix[..., 1] < H)
    flat = torch.where(inside, pix[..., 1] * W + pix[..., 0], torch.zeros_like(pix[..., 0]))
    dz = torch.gather(d.reshape(B, -1), 1, flat)
    ok = inside & torch.isfinite(dz) & (dz > 0) & (dz <= max_range)
    # one point per pixel: keep the first ray (in beam, azimuth order) that lands on each pixel
    key = torch.where(ok, flat, torch.full_like(flat, H * W))
    first = torch.full((B, H * W + 1), key.shape[1], dtype=torch.long, device=dev)
    first.scatter_reduce_(1, key, torch.arange(key.shape[1], device=dev).expand_as(key), reduce="amin")
    ok &= torch.gather(first, 1, key) == torch.arange(key.shape[1], device=dev)[None]
    if dropout > 0:  # after de-duplication, so that it removes that fraction of the points
        ok &= _rand(ok.shape, generator, dev) >= dropout
    pts = _gather_points(d, Kb, flat, ok)
    pts, lengths = _compact(pts, ok)
    nmax = int(lengths.max()) if B else 0
    return _out(pts[:, :nmax], lengths, batched)


# ---- dispatcher -----------------------------------------------------------------------------------------------
def sample_points(pattern: str, depth: Tensor, K: Tensor, n: Optional[int] = None, *, rgb: Optional[Tensor] = None,
                  generator: Optional[torch.Generator] = None, **kwargs) -> Points:
    """Sample a named pattern (``"uniform"``, ``"sfm"``, ``"lidar"``); for mixing patterns in training.

    Args:
        pattern: one of :data:`PATTERNS`.
        depth, K: as the samplers.
        n: number of points. Required for ``uniform`` and ``sfm``; for ``lidar`` the scan is thinned to at most
            ``n`` points by a uniform random subset (None = the full scan).
        rgb: required for ``sfm``.
        generator: optional ``torch.Generator``.
        **kwargs: forwarded to the sampler (e.g. ``beams=16``, ``depth_noise=0.02``).

    Returns:
        As the sampler: [N, 3], or ``(points [B, N, 3], lengths [B])`` for a batch.
    """
    if pattern == "uniform":
        if n is None:
            raise ValueError("sample_points: pattern 'uniform' needs n")
        return uniform_points(depth, K, n, generator=generator, **kwargs)
    if pattern == "sfm":
        if n is None or rgb is None:
            raise ValueError("sample_points: pattern 'sfm' needs n and rgb")
        return sfm_points(rgb, depth, K, n, generator=generator, **kwargs)
    if pattern == "lidar":
        out = lidar_points(depth, K, generator=generator, **kwargs)
        if n is None:
            return out
        pts, lengths = out if isinstance(out, tuple) else (out[None], torch.tensor([out.shape[0]]))
        keys = _rand(pts.shape[:2], generator, pts.device)
        valid = torch.arange(pts.shape[1], device=pts.device)[None] < lengths.to(pts.device)[:, None]
        keys = torch.where(valid, keys, torch.full_like(keys, -math.inf))
        idx, ok = _topk_keys(keys, n)
        idx = torch.sort(torch.where(ok, idx, torch.full_like(idx, pts.shape[1])), dim=1).values  # keep scan order
        ok = idx < pts.shape[1]
        sub = torch.gather(pts, 1, idx.clamp_max(max(pts.shape[1] - 1, 0))[..., None].expand(-1, -1, 3)) \
            if pts.shape[1] else pts.new_zeros(pts.shape[0], n, 3)
        sub = torch.where(ok[..., None], sub, torch.zeros_like(sub))
        return (sub, ok.sum(1)) if isinstance(out, tuple) else sub[0, :int(ok.sum())]
    raise ValueError(f"sample_points: pattern must be one of {PATTERNS}, got {pattern!r}")


def draw_points(pattern: str, sample: Dict[str, Tensor], n: int, generator: torch.Generator) -> Tensor:
    """Camera-frame points of one frame in a named pattern, with every random choice drawn from ``generator``.

    ``lidar`` draws its LiDAR model (one of :data:`LIDAR_PRESETS`, uniformly) and a tilt (uniform in +-3 degrees)
    first, then thins the scan to at most ``n`` points; ``uniform`` and ``sfm`` use the samplers' defaults.

    Args:
        pattern: one of :data:`PATTERNS`.
        sample: dict with ``rgb`` [3, H, W] float in [0, 1], ``depth`` [1, H, W] metres (0 = invalid),
            ``intrinsics`` [3, 3].
        n: number of points wanted (>= 0; fewer when the image has fewer valid pixels or features).
        generator: CPU generator, the only source of randomness.

    Returns:
        [N, 3] camera-frame points (x right, y down, z forward), metres, in the depth's dtype and device.
    """
    depth, K = sample["depth"], sample["intrinsics"]
    if n == 0:
        return depth.new_zeros(0, 3)
    if pattern == "lidar":
        preset = _LIDAR_DRAW_ORDER[int(torch.randint(len(_LIDAR_DRAW_ORDER), (1,), generator=generator))]
        pitch = float(torch.empty(1).uniform_(-3.0, 3.0, generator=generator))
        return sample_points("lidar", depth, K, n, generator=generator, pitch=pitch, **LIDAR_PRESETS[preset])
    if pattern not in PATTERNS:
        raise ValueError(f"draw_points: pattern must be one of {PATTERNS}, got {pattern!r}")
    return sample_points(pattern, depth, K, n, rgb=sample["rgb"], generator=generator)
