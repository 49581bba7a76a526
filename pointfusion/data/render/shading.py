"""Shading: procedural (and photo) textures, the sky, and direct lighting with a shadowing key light.

Colours are linear (sRGB-ish material colours are raised to 2.2 here; the renderer applies exposure, white
balance and the inverse gamma). Batched on the rendering device; ``R`` below is the number of rays of a chunk.
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

from .raycast import Group, hit_groups
from .slots import EPS, N_PATTERNS, PHOTO

__all__ = ["texture", "sky", "direct_light"]


def _hash(ix: Tensor, iy: Tensor, salt: Tensor) -> Tensor:
    """Pseudo-random value in [0, 1) per integer lattice point (float sine hash: cheap, device-agnostic code)."""
    return torch.frac(torch.sin(ix * 127.1 + iy * 311.7 + salt * 74.7) * 43758.5453).abs()


def _fbm(p: Tensor, salt: Tensor, octaves: int) -> Tensor:
    """Fractal value noise in [0, 1] at 2D points p [..., 2]."""
    total, amp, norm = torch.zeros_like(p[..., 0]), 1.0, 0.0
    for o in range(octaves):
        q = p * (2.0 ** o)
        i = torch.floor(q)
        f = q - i
        f = f * f * (3 - 2 * f)
        s = salt + o * 13.0
        a = _hash(i[..., 0], i[..., 1], s)
        b = _hash(i[..., 0] + 1, i[..., 1], s)
        c = _hash(i[..., 0], i[..., 1] + 1, s)
        e = _hash(i[..., 0] + 1, i[..., 1] + 1, s)
        val = a + (b - a) * f[..., 0] + (c - a) * f[..., 1] + (a - b - c + e) * f[..., 0] * f[..., 1]
        total = total + amp * val
        norm += amp
        amp *= 0.5
    return total / norm


def _photo_colour(atlas: Tensor, rot: Tensor, m: Tensor, col_a: Tensor,
                  dtype: torch.dtype) -> Tuple[Tensor, Tensor]:
    """The photo colours [B R, 3] at pattern coordinates ``rot`` [B, R, 2] and their tint [B, R, 3] (colour A).

    ``atlas`` [3, S, T S] holds T photos side by side; the material's last column picks one.
    """
    T = atlas.shape[-1] // atlas.shape[-2]
    which = (m[..., 12] * T).floor().clamp(0, T - 1)
    # one photo per 4 pattern periods; stay half a texel inside each photo so neighbours never bleed in
    half = 0.5 / atlas.shape[-2]
    fu = torch.frac(torch.frac(rot[..., 0] / 4) + 1).clamp(half, 1 - half)
    fv = torch.frac(torch.frac(rot[..., 1] / 4) + 1).clamp(half, 1 - half)
    grid = torch.stack([(which + fu) / T * 2 - 1, fv * 2 - 1], -1).reshape(1, -1, 1, 2)
    photo = F.grid_sample(atlas[None].to(dtype), grid, align_corners=False)[0, :, :, 0].T
    tint = 0.75 + 0.25 * col_a / col_a.amax(-1, keepdim=True).clamp_min(1e-3)
    return photo, tint


def texture(uv: Tensor, m: Tensor, idx: Tensor, seeds: Tensor,
            atlas: Optional[Tensor]) -> Tuple[Tensor, Tensor, Tensor]:
    """Albedo [B, R, 3] (linear), specular strength [B, R] and exponent [B, R] from the slot materials.

    Args:
        uv: [B, R, 2] texture coordinates (metres) of the hits.
        m: [B, R, M] material rows of the slots hit; idx: [B, R] the slots (they salt the noise).
        seeds: [B] int64 image seeds (they salt the noise too).
        atlas: [3, S, T S] holds T photos side by side (or None: photo slots get value noise instead).
    """
    pattern = m[..., 0].round().long()
    photo_slot = pattern == PHOTO
    pattern = torch.where(photo_slot, torch.full_like(pattern, 3), pattern)
    col_a, col_b = m[..., 1:4], m[..., 4:7]
    freq, ang = m[..., 7:8], m[..., 8]
    rot = torch.stack([torch.cos(ang) * uv[..., 0] - torch.sin(ang) * uv[..., 1],
                       torch.sin(ang) * uv[..., 0] + torch.cos(ang) * uv[..., 1]], -1) * freq
    salt = (idx.to(uv.dtype) * 17.13 + (seeds.to(uv.device) % 9973).to(uv.dtype)[:, None] * 0.731)
    n1 = _fbm(rot, salt, octaves=3)
    su, sv = rot[..., 0], rot[..., 1]
    checker = ((torch.floor(su) + torch.floor(sv)) % 2)
    stripes = (torch.floor(su) % 2)
    grad = 0.5 + 0.5 * torch.sin(su * 0.5)
    marble = 0.5 + 0.5 * torch.sin(su * 2.0 + 6.0 * n1)
    fu, fv = su - torch.floor(su), sv - torch.floor(sv)
    tiles = ((fu < 0.06) | (fv < 0.06)).to(uv.dtype)
    mix = torch.stack([torch.zeros_like(su), checker, stripes, n1, grad, marble, tiles], -1)
    w = torch.gather(mix, -1, pattern[..., None].clamp(0, N_PATTERNS - 1))
    col = col_a + (col_b - col_a) * w
    fine = _fbm(rot * 8.0 + 3.7, salt + 5.0, octaves=1) - 0.5
    if atlas is not None and bool(photo_slot.any()):
        photo, tint = _photo_colour(atlas, rot, m, col_a, uv.dtype)
        col = torch.where(photo_slot[..., None], photo.reshape(col.shape) * tint, col)
    col = (col * (1.0 + m[..., 11:12] * 2.0 * fine[..., None])).clamp(0, 1)
    return col ** 2.2, m[..., 9], m[..., 10]


def sky(d: Tensor, sky_colours: Tensor) -> Tensor:
    """Sky colour [B, R, 3] (linear) by ray elevation; black for indoor scenes (never visible there).

    ``d`` [B, R, 3] are world ray directions, ``sky_colours`` [B, 6] the top and bottom colours (sRGB-ish).
    """
    up = (F.normalize(d, dim=-1)[..., 1:2]).clamp(0, 1)
    top, bottom = sky_colours[:, None, 0:3], sky_colours[:, None, 3:6]
    return (bottom + (top - bottom) * up.sqrt()) ** 2.2


def direct_light(pos: Tensor, normal: Tensor, d: Tensor, t: Tensor, albedo: Tensor, spec: Tensor,
                 shininess: Tensor, ambient: Tensor, lights: Tensor, shadow_groups: Optional[List[Group]],
                 shadow_lights: int) -> Tuple[Tensor, Tensor]:
    """Ambient, Lambertian and Blinn-Phong light at the hits.

    Args:
        pos: [B, R, 3] hit points; normal: [B, R, 3] unit normals facing the camera; d: [B, R, 3] ray directions;
            t: [B, R] ray parameters (1 where nothing is hit, so that every number stays finite).
        albedo: [B, R, 3] linear; spec, shininess: [B, R] from :func:`texture`.
        ambient: [B, 3]; lights: [B, 4, 8] rows as in :mod:`.slots`.
        shadow_groups: the slots that cast shadows (:func:`.raycast.slot_groups`), or None for no shadows.
        shadow_lights: the first this many lights cast shadows (each costs a pass of intersections).

    Returns:
        radiance [B, R, 3] (the specular term included) and the specular term [B, R].
    """
    view = -F.normalize(d, dim=-1)
    radiance = albedo * ambient[:, None, :]
    spec_total = torch.zeros_like(t)
    pos_off = pos + normal * (EPS + 1e-4 * t[..., None])  # shadow rays start just off the surface
    for li in range(lights.shape[1]):
        L = lights[:, li]
        on = L[:, 0] > 0
        if not bool(on.any()):
            continue
        point = (L[:, 0] == 1)[:, None]
        to_light = torch.where(point[..., None], L[:, None, 1:4] - pos, -L[:, None, 1:4].expand_as(pos))
        dist = to_light.norm(dim=-1).clamp_min(1e-6)
        ldir = to_light / dist[..., None]
        atten = torch.where(point, 1.0 / (1.0 + (dist / L[:, 7, None].clamp_min(1e-3)) ** 2),
                            torch.ones_like(dist))
        ndotl = (normal * ldir).sum(-1).clamp_min(0)
        w = on[:, None].float() * atten
        if shadow_groups is not None and li < shadow_lights:
            ray = torch.where(point[..., None], to_light, ldir * 1e4)  # t < 1: occluded before the light
            occl, _ = hit_groups(pos_off, ray, shadow_groups)
            if occl.shape[1]:
                w = w * (occl.amin(1) >= 1.0).float()
        radiance = radiance + albedo * (w * ndotl)[..., None] * L[:, None, 4:7]
        half = F.normalize(ldir + view, dim=-1)
        s_term = spec * (normal * half).sum(-1).clamp_min(0) ** shininess * w * (ndotl > 0).float()
        spec_total = spec_total + s_term * L[:, 4:7].mean(-1, keepdim=True)
    return radiance + spec_total[..., None], spec_total
