"""The paper's training augmentation, keeping points and intrinsics consistent with the transformed image.

Point-Fusion trains with a random rotation (+-5 degrees), horizontal flips, a rectangular window drop and colour
jitter. Here every geometric transform is exact for a pinhole camera, so a camera-frame point still projects onto
the same image content afterwards:

- **Horizontal flip**: ``u -> W - 1 - u`` (pixel centres at integers), so ``cx' = W - 1 - cx`` (skew negated) and
  points ``x -> -x``; depth values are unchanged.
- **Rotation** by ``a`` about the optical axis: the image is warped by the homography ``K R_z(a) K^-1`` (about the
  principal point, in normalised coordinates, so it is exact even when fx != fy) and points become ``R_z(a) p``.
  A rotation about z keeps every z, so depth maps are warped with their values unchanged. Positive angles turn
  the content counter-clockwise as displayed. The training recipe zooms in just enough (focal lengths x s, ``K``
  updated) that no pixel comes from outside the image; with ``fill="zeros"`` ``K`` is unchanged and those corners
  are 0 (black RGB, invalid depth). Points that rotate out of the image are kept (they project outside it).
- **Window drop**: a rectangle of the RGB image is set to a fill value; optionally the points projecting into it
  are removed (the depth maps are left alone: they are supervision).
- **Colour jitter**: brightness, contrast, saturation (and optionally hue) factors on RGB only.

Samples are dicts: ``rgb`` [3, H, W] (or batched [B, 3, H, W]) float in [0, 1], ``intrinsics`` [3, 3] (or
[B, 3, 3]), optional ``points`` [N, 3] (or padded [B, N, 3] with optional ``lengths`` [B]); every other tensor
whose last two dimensions are (H, W) - ``depth``, ``valid``, ``depth_exact``, ``sparse_depth``... - is treated as
a map and resampled with nearest neighbour. Anything else passes through. Functions return a new dict.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor

from .camera import pixel_index, project

__all__ = ["hflip", "rotate", "window_drop", "color_jitter", "Augmentation"]

Sample = Dict[str, object]


def _geometry(sample: Sample, func: str) -> Tuple[bool, int, int]:
    rgb = sample.get("rgb")
    if not isinstance(rgb, Tensor) or rgb.dim() not in (3, 4) or rgb.shape[-3] != 3:
        raise ValueError(f"{func}: sample['rgb'] must be a [3, H, W] or [B, 3, H, W] tensor, got "
                         f"{getattr(rgb, 'shape', type(rgb).__name__)}")
    K = sample.get("intrinsics")
    batched = rgb.dim() == 4
    want = (rgb.shape[0], 3, 3) if batched else (3, 3)
    if not isinstance(K, Tensor) or tuple(K.shape) != want:
        raise ValueError(f"{func}: sample['intrinsics'] must be {list(want)}, got "
                         f"{getattr(K, 'shape', type(K).__name__)}")
    return batched, rgb.shape[-2], rgb.shape[-1]


def _is_map(key: str, v, H: int, W: int) -> bool:
    return key not in ("rgb", "intrinsics", "points", "lengths") and isinstance(v, Tensor) and v.dim() >= 2 \
        and tuple(v.shape[-2:]) == (H, W)


def _per_sample(x, B: int, device, dtype=torch.float32) -> Tensor:
    t = torch.as_tensor(x, dtype=dtype, device=device)
    return t.expand(B) if t.dim() == 0 else t.reshape(B)


# ---- flip ---------------------------------------------------------------------------------------------------
def hflip(sample: Sample, mask: Optional[Tensor] = None) -> Sample:
    """Flip the image, the maps, the intrinsics and the points horizontally.

    Args:
        sample: see the module docstring.
        mask: for a batch, optional bool [B]: flip only these samples (default all).

    Returns:
        New dict: images and maps flipped along W; ``cx' = W - 1 - cx``, skew negated; points ``x -> -x``.
    """
    batched, H, W = _geometry(sample, "hflip")
    rgb = sample["rgb"]
    B = rgb.shape[0] if batched else 1
    sel = torch.ones(B, dtype=torch.bool, device=rgb.device) if mask is None else mask.to(rgb.device).reshape(B)
    out = dict(sample)

    def pick(new: Tensor, old: Tensor) -> Tensor:
        if not batched:
            return new if bool(sel[0]) else old
        return torch.where(sel.reshape((B,) + (1,) * (old.dim() - 1)), new, old)

    for k, v in sample.items():
        if k == "rgb" or _is_map(k, v, H, W):
            out[k] = pick(v.flip(-1), v)
    K = sample["intrinsics"]
    Kf = K.clone()
    Kf[..., 0, 2] = (W - 1) - K[..., 0, 2]
    Kf[..., 0, 1] = -K[..., 0, 1]
    out["intrinsics"] = pick(Kf, K)
    if isinstance(sample.get("points"), Tensor):
        p = sample["points"]
        pf = p * torch.tensor([-1.0, 1.0, 1.0], dtype=p.dtype, device=p.device)
        out["points"] = pick(pf, p)
    return out


# ---- rotation -----------------------------------------------------------------------------------------------
def _rz(angle: Tensor) -> Tensor:
    """[B, 3, 3] rotations about the optical axis; positive = counter-clockwise as displayed (y points down)."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([torch.stack([c, s, z], -1), torch.stack([-s, c, z], -1), torch.stack([z, z, o], -1)], -2)


def _zoom_to_fill(K: Tensor, R: Tensor, H: int, W: int, max_zoom: float = 2.0) -> Tensor:
    """[B] smallest zoom s >= 1 (focal lengths x s about the principal point) for which every output pixel of the
    rotation reads inside the source image. Source positions move towards the principal point c as 1 / s, so each
    output corner q (source position at s = 1) needs s >= (q - c) / (bound - c) per axis."""
    B = K.shape[0]
    corners = torch.tensor([[0, 0, 1], [W - 1, 0, 1], [0, H - 1, 1], [W - 1, H - 1, 1]], dtype=K.dtype,
                           device=K.device)
    q = corners.expand(B, 4, 3) @ (K @ R.transpose(1, 2) @ torch.linalg.inv(K)).transpose(1, 2)
    q = q[..., :2] / q[..., 2:]
    c = K[:, None, :2, 2]                                              # [B, 1, 2]
    d = q - c
    hi = torch.tensor([W - 1, H - 1], dtype=K.dtype, device=K.device) - c
    lo = -c
    need = torch.where(d > 0, d / hi.clamp_min(1e-9), torch.where(d < 0, d / lo.clamp_max(-1e-9), 0.0))
    return need.amax((1, 2)).clamp(1.0, max_zoom)


def rotate(sample: Sample, angle: Union[float, Tensor], *, fill: str = "zeros") -> Sample:
    """Rotate the image about the principal point and the points about the optical axis by the same angle.

    Args:
        sample: see the module docstring.
        angle: degrees, a float or (for a batch) a tensor [B]; positive = counter-clockwise as displayed.
        fill: ``"zeros"``: the corners that come from outside the image are 0 (black, invalid depth), K is
            unchanged. ``"zoom"``: zoom in about the principal point just enough that no pixel comes from outside
            (focal lengths x s, s = 1.11 at 5 degrees on a 4:3 image); the intrinsics change accordingly and the
            points stay consistent with the image. Training uses "zoom", so no pixel is left without supervision
            (a network never supervised at the corners predicts anything there).

    Returns:
        New dict: ``rgb`` warped bilinearly and maps with nearest neighbour by ``K' R_z K^-1`` (0 outside the
        source image), ``points`` rotated by ``R_z``, ``intrinsics`` K' (K unless ``fill="zoom"``).
    """
    if fill not in ("zeros", "zoom"):
        raise ValueError(f"rotate: fill must be 'zeros' or 'zoom', got {fill!r}")
    batched, H, W = _geometry(sample, "rotate")
    rgb = sample["rgb"]
    B = rgb.shape[0] if batched else 1
    dev = rgb.device
    a = torch.deg2rad(_per_sample(angle, B, dev, torch.float64))
    K = sample["intrinsics"].to(dev, torch.float64).reshape(B, 3, 3)
    R = _rz(a)
    # output camera K' = K diag(s, s, 1); output pixel x' reads the source at K R^T K'^-1 x'
    zoom = _zoom_to_fill(K, R, H, W) if fill == "zoom" else torch.ones(B, dtype=K.dtype, device=dev)
    Z = torch.diag_embed(torch.stack([zoom, zoom, torch.ones_like(zoom)], -1))
    K_out = K @ Z
    Hs = K @ R.transpose(1, 2) @ torch.linalg.inv(K_out)
    v, u = torch.meshgrid(torch.arange(H, device=dev, dtype=torch.float64),
                          torch.arange(W, device=dev, dtype=torch.float64), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], -1).reshape(1, -1, 3)
    src = pix @ Hs.transpose(1, 2)
    src = src[..., :2] / src[..., 2:]
    grid = torch.stack([2 * src[..., 0] / max(W - 1, 1) - 1, 2 * src[..., 1] / max(H - 1, 1) - 1], -1)
    grid = grid.reshape(B, H, W, 2)  # align_corners=True: -1 and 1 are the centres of the border pixels

    def warp(x: Tensor, mode: str) -> Tensor:
        work = x.reshape(B, -1, H, W)  # B = 1 for a single sample
        if not x.dtype.is_floating_point:  # masks, integer maps: nearest on floats, then back
            work = work.float()
        y = F.grid_sample(work, grid.to(work.dtype), mode=mode, padding_mode="zeros", align_corners=True)
        if not x.dtype.is_floating_point:
            y = y.round().to(x.dtype)
        return y.reshape(x.shape)

    out = dict(sample)
    for k, v in sample.items():
        if k == "rgb":
            out[k] = warp(v, "bilinear").clamp(0, 1)
        elif _is_map(k, v, H, W):
            out[k] = warp(v, "nearest")
    if isinstance(sample.get("points"), Tensor):
        p = sample["points"]
        Rp = R.to(p.dtype)
        out["points"] = p @ Rp.transpose(1, 2) if batched else p @ Rp[0].T
    if fill == "zoom":
        Ks = sample["intrinsics"]
        out["intrinsics"] = K_out.to(Ks.dtype).reshape(Ks.shape)
    return out


# ---- window drop --------------------------------------------------------------------------------------------
def window_drop(sample: Sample, box: Union[Sequence[int], Tensor], *, fill: float = 0.0,
                drop_points: bool = False) -> Sample:
    """Set a rectangle of the RGB image to ``fill``; optionally remove the points that project into it.

    Args:
        sample: see the module docstring.
        box: (top, left, height, width) in pixels, or for a batch an int tensor [B, 4].
        fill: the value written into the rectangle (all channels).
        drop_points: also remove points whose pixel is inside the rectangle. Single samples get a shorter
            [N', 3]; batches are compacted to the front of each cloud with ``lengths`` updated.

    Returns:
        New dict.
    """
    batched, H, W = _geometry(sample, "window_drop")
    rgb = sample["rgb"]
    B = rgb.shape[0] if batched else 1
    bx = torch.as_tensor(box, device=rgb.device).reshape(B, 4).long()
    v = torch.arange(H, device=rgb.device)[None, :, None]
    u = torch.arange(W, device=rgb.device)[None, None, :]
    inside = ((v >= bx[:, 0, None, None]) & (v < (bx[:, 0] + bx[:, 2])[:, None, None])
              & (u >= bx[:, 1, None, None]) & (u < (bx[:, 1] + bx[:, 3])[:, None, None]))  # [B, H, W]
    out = dict(sample)
    m = inside[:, None] if batched else inside
    out["rgb"] = torch.where(m, torch.full_like(rgb, fill), rgb)
    p = sample.get("points")
    if drop_points and isinstance(p, Tensor):
        K = sample["intrinsics"]
        pb = p if batched else p[None]
        Kb = K if batched else K[None]
        uv, z = project(pb, Kb)
        pix = pixel_index(torch.nan_to_num(uv, nan=-1.0).clamp(-1, max(H, W)))
        on = (z > 0) & (pix[..., 0] >= 0) & (pix[..., 0] < W) & (pix[..., 1] >= 0) & (pix[..., 1] < H)
        flat = (pix[..., 1].clamp(0, H - 1) * W + pix[..., 0].clamp(0, W - 1))
        hit = on & torch.gather(inside.reshape(B, -1), 1, flat)
        N = pb.shape[1]
        lengths = sample.get("lengths")
        lengths = torch.full((B,), N, device=p.device) if lengths is None else lengths.to(p.device)
        keep = ~hit & (torch.arange(N, device=p.device)[None] < lengths[:, None])
        if batched:
            order = torch.argsort((~keep).to(torch.uint8), dim=1, stable=True)
            q = torch.gather(pb, 1, order[..., None].expand(-1, -1, 3))
            new_len = keep.sum(1)
            valid = torch.arange(N, device=p.device)[None] < new_len[:, None]
            out["points"] = torch.where(valid[..., None], q, torch.zeros_like(q))
            out["lengths"] = new_len
        else:
            out["points"] = p[keep[0]]
    return out


# ---- colour -------------------------------------------------------------------------------------------------
def color_jitter(rgb: Tensor, brightness: Union[float, Tensor] = 1.0, contrast: Union[float, Tensor] = 1.0,
                 saturation: Union[float, Tensor] = 1.0, hue: Union[float, Tensor] = 0.0) -> Tensor:
    """Apply colour factors (in this order) to RGB in [0, 1].

    Args:
        rgb: [3, H, W] or [B, 3, H, W] float in [0, 1].
        brightness: multiplies the image (1 = unchanged).
        contrast: scales around the mean grey level.
        saturation: scales the distance to the pixel's grey level.
        hue: rotation of the chroma, in turns (0.5 = half a turn; 0 = unchanged).
        Each factor is a float or a tensor [B].

    Returns:
        The jittered image, clamped to [0, 1], same shape and dtype.
    """
    if rgb.dim() not in (3, 4) or rgb.shape[-3] != 3:
        raise ValueError(f"color_jitter: rgb must be [3, H, W] or [B, 3, H, W], got {list(rgb.shape)}")
    x = rgb[None] if rgb.dim() == 3 else rgb
    B = x.shape[0]

    def f(v) -> Tensor:
        return _per_sample(v, B, x.device, x.dtype).reshape(B, 1, 1, 1)

    def grey(img: Tensor) -> Tensor:
        return 0.299 * img[:, 0:1] + 0.587 * img[:, 1:2] + 0.114 * img[:, 2:3]

    x = (x * f(brightness)).clamp(0, 1)
    mean = grey(x).mean((-2, -1), keepdim=True)
    x = ((x - mean) * f(contrast) + mean).clamp(0, 1)
    g = grey(x)
    x = ((x - g) * f(saturation) + g).clamp(0, 1)
    h = f(hue)
    if bool((h != 0).any()):
        # rotate the (I, Q) chroma plane of YIQ
        M = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]],
                         dtype=x.dtype, device=x.device)
        yiq = torch.einsum("ij,bjhw->bihw", M, x)
        c, s = torch.cos(2 * math.pi * h), torch.sin(2 * math.pi * h)
        i2 = yiq[:, 1:2] * c - yiq[:, 2:3] * s
        q2 = yiq[:, 1:2] * s + yiq[:, 2:3] * c
        x = torch.einsum("ij,bjhw->bihw", torch.linalg.inv(M), torch.cat([yiq[:, :1], i2, q2], 1)).clamp(0, 1)
    return x[0] if rgb.dim() == 3 else x


# ---- the recipe ---------------------------------------------------------------------------------------------
class Augmentation:
    """The paper's augmentation with random parameters per sample.

    Args:
        flip_p: probability of a horizontal flip.
        max_rotation: rotation angle drawn uniformly in [-max_rotation, max_rotation] degrees.
        rotation_fill: ``"zoom"`` (zoom in so that the rotated image has no empty corners; intrinsics updated)
            or ``"zeros"`` (black, invalid corners); see :func:`rotate`.
        window_p: probability of a window drop.
        window_size: (min, max) side of the window as a fraction of the image side.
        drop_points: the window drop also removes the points that project into it.
        brightness, contrast, saturation: jitter factors drawn in [1 - x, 1 + x] (0 = off).
        hue: hue rotation drawn in [-hue, hue] turns (0 = off).

    Call with a sample dict (single or batched, see the module docstring) and an optional ``torch.Generator``;
    returns the augmented dict. The transforms run in the order flip, rotation, window
    drop, colour jitter.
    """

    def __init__(self, *, flip_p: float = 0.5, max_rotation: float = 5.0, window_p: float = 0.5,
                 window_size: Tuple[float, float] = (0.1, 0.4), drop_points: bool = False, brightness: float = 0.4,
                 contrast: float = 0.4, saturation: float = 0.4, hue: float = 0.0, rotation_fill: str = "zoom"):
        for name, v in (("flip_p", flip_p), ("window_p", window_p)):
            if not 0 <= v <= 1:
                raise ValueError(f"Augmentation: {name} must be in [0, 1], got {v}")
        if not (0 <= window_size[0] <= window_size[1] <= 1):
            raise ValueError(f"Augmentation: window_size must be 0 <= min <= max <= 1, got {window_size}")
        if min(brightness, contrast, saturation, hue, max_rotation) < 0:
            raise ValueError("Augmentation: jitter strengths and max_rotation must be >= 0")
        self.flip_p, self.max_rotation, self.window_p, self.window_size = flip_p, max_rotation, window_p, window_size
        if rotation_fill not in ("zeros", "zoom"):
            raise ValueError(f"Augmentation: rotation_fill must be 'zeros' or 'zoom', got {rotation_fill!r}")
        self.drop_points, self.rotation_fill = drop_points, rotation_fill
        self.brightness, self.contrast, self.saturation, self.hue = brightness, contrast, saturation, hue

    def __call__(self, sample: Sample, generator: Optional[torch.Generator] = None) -> Sample:
        batched, H, W = _geometry(sample, "Augmentation")
        B = sample["rgb"].shape[0] if batched else 1
        dev = sample["rgb"].device

        def rand(*shape) -> Tensor:
            where = generator.device if generator is not None else dev
            return torch.rand(shape, generator=generator, device=where).to(dev)

        out = hflip(sample, rand(B) < self.flip_p)
        if self.max_rotation > 0:
            out = rotate(out, (2 * rand(B) - 1) * self.max_rotation, fill=self.rotation_fill)
        use = rand(B) < self.window_p
        if bool(use.any()):
            lo, hi = self.window_size
            hw = torch.stack([H * (lo + (hi - lo) * rand(B)), W * (lo + (hi - lo) * rand(B))], -1).round().long()
            hw = torch.where(use[:, None], hw, torch.zeros_like(hw))
            top = (rand(B) * (H - hw[:, 0] + 1).float()).floor().long()
            left = (rand(B) * (W - hw[:, 1] + 1).float()).floor().long()
            out = window_drop(out, torch.stack([top, left, hw[:, 0], hw[:, 1]], -1), drop_points=self.drop_points)

        def factor(x: float) -> Tensor:
            return 1 + (2 * rand(B) - 1) * x

        out["rgb"] = color_jitter(out["rgb"], factor(self.brightness), factor(self.contrast),
                                  factor(self.saturation), (2 * rand(B) - 1) * self.hue)
        return out
