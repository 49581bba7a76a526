"""Ray casting against the packed scene: camera rays, culling, analytic ray-primitive intersections, surfaces.

Batched on the rendering device. Rays are ``o + t d`` with ``d`` not normalised: camera rays have camera-frame
z = 1, so the ray parameter ``t`` of a hit is its depth. ``t`` is ``inf`` where a ray misses. The primitive tests
broadcast over [B, objects, rays]; they are most of the rendering time (memory-bound elementwise passes).
"""
from __future__ import annotations

from typing import List, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor

from .slots import BOX, CYL, EPS, G, INF, INNER_CYL, SPHERE

__all__ = ["camera_rays", "in_frustum", "slot_groups", "first_hit", "hit_groups", "surface"]

# a group of slots of one type: (type, geometry rows [B, n, G], slot indices [B, n])
Group = Tuple[int, Tensor, Tensor]


# ---- camera rays and culling ----------------------------------------------------------------------------------
def camera_rays(K: Tensor, R: Tensor, image_size: Tuple[int, int]) -> Tensor:
    """World directions [B, H W, 3] of the rays through the pixel centres (row-major), with camera-frame z = 1.

    ``K`` [B, 3, 3] and ``R`` [B, 3, 3] (camera to world) are float32 on the rendering device.
    """
    H, W = image_size
    dev = K.device
    v, u = torch.meshgrid(torch.arange(H, device=dev, dtype=torch.float32),
                          torch.arange(W, device=dev, dtype=torch.float32), indexing="ij")
    u, v = u.reshape(1, -1), v.reshape(1, -1)
    xn = (u - K[:, 0, 2, None]) / K[:, 0, 0, None]
    yn = (v - K[:, 1, 2, None]) / K[:, 1, 1, None]
    d_cam = torch.stack([xn, yn, torch.ones_like(xn)], -1)  # [B, R, 3], z = 1 so that t is the depth
    return d_cam @ R.transpose(1, 2)  # world directions


def in_frustum(geo: Tensor, cam: Tensor, R: Tensor, K: Tensor, image_size: Tuple[int, int]) -> Tensor:
    """Whether each slot's bounding sphere may reach the view frustum, bool [B, P] (conservative)."""
    H, W = image_size
    c = (geo[..., 1:4] - cam[:, None]) @ R  # camera frame: R's columns are the camera axes
    rad = geo[..., 4:7].norm(dim=-1)
    xs = torch.stack([(-0.5 - K[:, 0, 2]) / K[:, 0, 0], (W - 0.5 - K[:, 0, 2]) / K[:, 0, 0]], -1)
    ys = torch.stack([(-0.5 - K[:, 1, 2]) / K[:, 1, 1], (H - 0.5 - K[:, 1, 2]) / K[:, 1, 1]], -1)
    inside = c[..., 2] > -rad
    for axis, bounds in ((0, xs), (1, ys)):
        for side, sign in ((0, -1.0), (1, 1.0)):
            e = bounds[:, side, None]  # the plane coordinate = e z, outward normal (sign, -sign e)
            dist = (sign * c[..., axis] - sign * e * c[..., 2]) / torch.sqrt(1 + e * e)
            inside &= dist <= rad
    return inside


def slot_groups(geo: Tensor, use: Tensor, n_env: int, max_objects: Sequence[int]) -> List[Group]:
    """Per object type, the slots to intersect: rows [B, n, G] and their slot indices [B, n].

    Slots where ``use`` [B, P] is False are moved to the back and cut, down to the largest count of the
    batch (padding rows are inactive), so culled and inactive objects cost nothing. ``n_env`` environment slots
    come first (never grouped).
    """
    groups, start = [], n_env
    for kind, n in zip((BOX, CYL, SPHERE), max_objects):
        if n:
            u = use[:, start:start + n]
            keep = int(u.sum(1).max())
            if keep:
                order = torch.argsort((~u).to(torch.uint8), dim=1, stable=True)[:, :keep] + start
                rows = torch.gather(geo, 1, order[..., None].expand(-1, -1, G)).clone()
                rows[..., 11] = torch.gather(use, 1, order).to(rows.dtype)
                groups.append((kind, rows, order))
        start += n
    return groups


# ---- primitive intersections (broadcast over [B, P, R]) -----------------------------------------------------
def _safe(d: Tensor) -> Tensor:
    """d with exact zeros nudged away from 0 (keeping the sign), so 1/d is a large finite number."""
    return torch.where(d.abs() < 1e-12, torch.where(d < 0, -1e-12, 1e-12) + torch.zeros_like(d), d)


def _hit_box(o, d, c, h, yaw, active) -> Tensor:
    """Slab test in the box's frame (rotated by -yaw about y)."""
    rel = o - c
    cs, sn = torch.cos(yaw), torch.sin(yaw)
    ox, oy, oz = cs * rel[..., 0] - sn * rel[..., 2], rel[..., 1], sn * rel[..., 0] + cs * rel[..., 2]
    dx, dy, dz = cs * d[..., 0] - sn * d[..., 2], d[..., 1], sn * d[..., 0] + cs * d[..., 2]
    t_near = torch.full(torch.broadcast_shapes(ox.shape, dx.shape), -INF, device=d.device, dtype=d.dtype)
    t_far = torch.full_like(t_near, INF)
    for oo, dd, hh in ((ox, dx, h[..., 0]), (oy, dy, h[..., 1]), (oz, dz, h[..., 2])):
        inv = dd.reciprocal()  # 1/0 = inf gives the right slab answer; a NaN (0 * inf) just misses
        t1, t2 = (-hh - oo) * inv, (hh - oo) * inv
        t_near = torch.maximum(t_near, torch.minimum(t1, t2))
        t_far = torch.minimum(t_far, torch.maximum(t1, t2))
    ok = (t_far >= t_near) & (t_near > EPS) & active
    return torch.where(ok, t_near, torch.full_like(t_near, INF))


def _hit_cylinder(o, d, c, h, active) -> Tensor:
    """A vertical cylinder of radius h[0], half height h[1]: side, then both caps."""
    rel = o - c
    r, hh = h[..., 0], h[..., 1]
    a = (d[..., 0] ** 2 + d[..., 2] ** 2).clamp_min(1e-12)
    b = rel[..., 0] * d[..., 0] + rel[..., 2] * d[..., 2]
    cc = rel[..., 0] ** 2 + rel[..., 2] ** 2 - r * r
    disc = b * b - a * cc
    t_side = (-b - torch.sqrt(disc.clamp_min(0))) / a
    y = rel[..., 1] + t_side * d[..., 1]
    t = torch.where((disc >= 0) & (t_side > EPS) & (y.abs() <= hh), t_side, torch.full_like(t_side, INF))
    for cap in (hh, -hh):
        tc = (cap - rel[..., 1]) / _safe(d[..., 1])
        x, z = rel[..., 0] + tc * d[..., 0], rel[..., 2] + tc * d[..., 2]
        t = torch.where((tc > EPS) & (x * x + z * z <= r * r) & (tc < t), tc, t)
    return torch.where(active, t, torch.full_like(t, INF))


def _hit_sphere(o, d, c, r, active) -> Tensor:
    rel = o - c
    a = (d * d).sum(-1)
    b = (rel * d).sum(-1)
    cc = (rel * rel).sum(-1) - r * r
    disc = b * b - a * cc
    t = (-b - torch.sqrt(disc.clamp_min(0))) / a
    return torch.where((disc >= 0) & (t > EPS) & active, t, torch.full_like(t, INF))


def _hit_env(o: Tensor, d: Tensor, geo: Tensor, indoor: bool) -> Tensor:
    """Room faces (indoor: 6 slots) or ground + background (outdoor: 2 slots), [B, E, R]; the camera is inside."""
    if indoor:
        # the room spans [0, size] on each axis; the side-1 faces' centres hold the size on their axis
        size = torch.stack([geo[:, 1, 1], geo[:, 3, 2], geo[:, 5, 3]], -1)
        bound = torch.where(d > 0, size[:, None, :], torch.zeros_like(d))
        t_axes = (bound - o) / _safe(d)  # [B, R, 3]
        t_axes = torch.where(t_axes > 0, t_axes, torch.full_like(t_axes, INF))
        t_min, axis = t_axes.min(-1)
        slot = 2 * axis + (torch.gather(d, -1, axis[..., None])[..., 0] > 0).long()
        faces = torch.arange(6, device=d.device)[None, :, None]
        return torch.where(slot[:, None, :] == faces, t_min[:, None, :], torch.full_like(t_min[:, None], INF))
    ground = torch.where(d[..., 1] < -1e-9, -o[..., 1] / _safe(d[..., 1]), torch.full_like(d[..., 1], INF))
    c, h = geo[:, 1, 1:4], geo[:, 1, 4:7]
    rel = o - c[:, None]
    a = d[..., 0] ** 2 + d[..., 2] ** 2
    b = rel[..., 0] * d[..., 0] + rel[..., 2] * d[..., 2]
    cc = rel[..., 0] ** 2 + rel[..., 2] ** 2 - h[:, None, 0] ** 2
    t_bg = (-b + torch.sqrt((b * b - a * cc).clamp_min(0))) / a.clamp_min(1e-12)
    y = o[..., 1] + t_bg * d[..., 1]
    t_bg = torch.where((y >= 0) & (y <= 2 * h[:, None, 1]), t_bg, torch.full_like(t_bg, INF))
    return torch.stack([ground, t_bg], 1)


def hit_groups(o: Tensor, d: Tensor, groups: List[Group]) -> Tuple[Tensor, Tensor]:
    """Ray parameter t [B, n, r] of the first hit with each object of ``groups`` (inf = miss) and the slots [B, n].

    ``o`` is [B, 1, 3] (camera rays) or [B, r, 3] (shadow rays); ``d`` is [B, r, 3] (not normalised).
    """
    o4, d4 = o[:, None], d[:, None]  # [B, 1, r|1, 3]
    ts, slots = [], []
    for kind, rows, slot in groups:
        gr = rows[:, :, None]  # [B, n, 1, G]
        active = gr[..., 11] > 0
        if kind == BOX:
            ts.append(_hit_box(o4, d4, gr[..., 1:4], gr[..., 4:7], gr[..., 7], active))
        elif kind == CYL:
            ts.append(_hit_cylinder(o4, d4, gr[..., 1:4], gr[..., 4:7], active))
        else:
            ts.append(_hit_sphere(o4, d4, gr[..., 1:4], gr[..., 4], active))
        slots.append(slot)
    if not ts:
        B, r = d.shape[:2]
        return d.new_zeros(B, 0, r), torch.zeros(B, 0, dtype=torch.long, device=d.device)
    return torch.cat(ts, 1), torch.cat(slots, 1)


def first_hit(o: Tensor, d: Tensor, geo: Tensor, groups: List[Group], indoor: bool) -> Tuple[Tensor, Tensor]:
    """The nearest hit of each ray among the environment and ``groups``.

    Args:
        o: [B, 1, 3] ray origins (the cameras); d: [B, r, 3] directions.
        geo: [B, P, G] all slots (for the environment); groups: from :func:`slot_groups`.
        indoor: whether the environment is a room (6 slots) or a street (2).

    Returns:
        t [B, r] (inf = no hit) and the slot hit [B, r] int64 (meaningless where t is inf).
    """
    t_env = _hit_env(o, d, geo, indoor)
    t_obj, slot_obj = hit_groups(o, d, groups)
    t, j = torch.cat([t_env, t_obj], 1).min(1)
    E = t_env.shape[1]
    slot = torch.where(j < E, j, torch.gather(slot_obj, 1, (j - E).clamp_min(0)) if slot_obj.shape[1] else j)
    return t, slot


# ---- surfaces -----------------------------------------------------------------------------------------------
def _drop_axis(p: Tensor, axis: Tensor) -> Tensor:
    """The two coordinates of p [..., 3] other than ``axis`` [...] (the face normal's axis), [..., 2]."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    u = torch.where(axis == 0, z, x)
    v = torch.where(axis == 1, z, y)
    return torch.stack([u, v], -1)


def surface(pos: Tensor, g: Tensor) -> Tuple[Tensor, Tensor]:
    """World unit normal [B, R, 3] (not yet turned to the camera) and texture coordinates [B, R, 2] (metres).

    ``pos`` [B, R, 3] are the hit points, ``g`` [B, R, G] the geometry rows of the slots hit.
    """
    kind = g[..., 0].round().long()
    c, h, yaw = g[..., 1:4], g[..., 4:7], g[..., 7]
    rel = pos - c
    cs, sn = torch.cos(yaw), torch.sin(yaw)
    # box: local frame (rotation by -yaw about y), face = the axis closest to the boundary
    loc = torch.stack([cs * rel[..., 0] - sn * rel[..., 2], rel[..., 1], sn * rel[..., 0] + cs * rel[..., 2]], -1)
    q = loc / h.clamp_min(1e-6)
    ax = q.abs().argmax(-1)
    n_loc = F.one_hot(ax, 3).to(pos.dtype) * torch.sign(torch.gather(q, -1, ax[..., None]))
    n_box = torch.stack([cs * n_loc[..., 0] + sn * n_loc[..., 2], n_loc[..., 1],
                         -sn * n_loc[..., 0] + cs * n_loc[..., 2]], -1)
    uv_box = _drop_axis(loc, ax)
    # planes: stored normal, texture = the two other world coordinates
    n_plane = g[..., 8:11]
    uv_plane = _drop_axis(pos, n_plane.abs().argmax(-1))
    # cylinders: side or cap, whichever surface the point is closer to
    radial = torch.sqrt(rel[..., 0] ** 2 + rel[..., 2] ** 2).clamp_min(1e-9)
    r = h[..., 0]
    side = (radial - r).abs() <= (rel[..., 1].abs() - h[..., 1]).abs()
    n_side = torch.stack([rel[..., 0] / radial, torch.zeros_like(radial), rel[..., 2] / radial], -1)
    n_cap = torch.stack([torch.zeros_like(radial), torch.sign(rel[..., 1]), torch.zeros_like(radial)], -1)
    angle = torch.atan2(rel[..., 2], rel[..., 0])
    uv_round = torch.stack([angle * r, rel[..., 1]], -1)
    n_cyl = torch.where(side[..., None], n_side, n_cap)
    uv_cyl = torch.where(side[..., None], uv_round, torch.stack([rel[..., 0], rel[..., 2]], -1))
    n_sph = rel / h[..., :1].clamp_min(1e-6)
    uv_sph = torch.stack([angle * r, torch.asin((rel[..., 1] / r.clamp_min(1e-6)).clamp(-1, 1)) * r], -1)
    n_in = -n_side
    normal = torch.where((kind == BOX)[..., None], n_box, n_plane)
    normal = torch.where((kind == CYL)[..., None], n_cyl, normal)
    normal = torch.where((kind == SPHERE)[..., None], n_sph, normal)
    normal = torch.where((kind == INNER_CYL)[..., None], n_in, normal)
    uv = torch.where((kind == BOX)[..., None], uv_box, uv_plane)
    uv = torch.where((kind == CYL)[..., None], uv_cyl, uv)
    uv = torch.where((kind == SPHERE)[..., None], uv_sph, uv)
    uv = torch.where((kind == INNER_CYL)[..., None], uv_round, uv)
    return F.normalize(normal, dim=-1), uv
