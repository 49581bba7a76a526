"""Pinhole camera helpers in the project's pixel convention (docs/data.md#conventions).

Camera frame: x right, y down, z forward, metres. Pixel centres are at integer coordinates: the centre of the
top-left pixel is (u, v) = (0, 0). A point (X, Y, Z) projects to ``u = fx X/Z + s Y/Z + cx``, ``v = fy Y/Z + cy``
and lands in pixel (column, row) = (floor(u + 0.5), floor(v + 0.5)). This is OpenCV's convention; COLMAP puts the
first pixel centre at (0.5, 0.5), so ``cx_ours = cx_colmap - 0.5`` (see :mod:`pointfusion.data.colmap`).

Intrinsics ``K`` are [3, 3] (or batched [B, 3, 3]) ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels of *this*
image resolution; the skew ``s`` is normally 0.
"""
from __future__ import annotations

from typing import Tuple, Union

import numpy as np
import torch
from torch import Tensor

from ._common import DataFormatError, as_numpy

__all__ = ["project", "backproject", "pixel_index", "depth_to_points", "points_to_depth", "crop_intrinsics",
           "resize_intrinsics", "make_intrinsics", "depth_grid_intrinsics", "resample_to_camera",
           "decompose_projection"]

ArrayOrTensor = Union[np.ndarray, Tensor]


def make_intrinsics(fx: float, fy: float, cx: float, cy: float, *, dtype=torch.float32,
                    device=None) -> Tensor:
    """Build ``K`` [3, 3] from focal lengths and principal point (pixels, integer-centre convention)."""
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def decompose_projection(P, *, source: str = "decompose_projection") -> Tuple[np.ndarray, np.ndarray]:
    """Split a rectified projection ``P = K [I | t]`` into ``K`` and ``t = K^-1 P[:, 3]``.

    Args:
        P: [3, 4] array (e.g. KITTI ``P2``); its left 3x3 block must be an upper-triangular intrinsics matrix
            with last row [0, 0, 1] (true of every rectified KITTI camera).
        source: name used in error messages (the file).

    Returns:
        ``(K, t)``: float64 [3, 3] and [3] (metres; e.g. camera 2 sits about 6 cm left of camera 0, so
        ``t[0]`` is about +0.06).
    """
    P = np.asarray(as_numpy(P, "P", "decompose_projection"), dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"{source}: projection must be [3, 4], got {list(P.shape)}")
    K = P[:, :3].copy()
    scale = max(abs(K[0, 0]), 1.0)
    if not (np.allclose(K[2], [0, 0, 1], atol=1e-6) and abs(K[1, 0]) < 1e-9 * scale
            and K[0, 0] > 0 and K[1, 1] > 0):
        raise DataFormatError(source, f"projection is not of the form K [I | t] (left 3x3 must be "
                                      f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]]): {P.tolist()}")
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    t = np.linalg.solve(K, P[:, 3])
    return K, t


def _check_K(K: Tensor, func: str) -> None:
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"{func}: K must be [3, 3] or [B, 3, 3], got {list(K.shape)}")


def project(points: Tensor, K: Tensor) -> Tuple[Tensor, Tensor]:
    """Project camera-frame points to continuous pixel coordinates.

    Args:
        points: [..., N, 3] float, camera frame (metres).
        K: [3, 3] or [..., 3, 3] (broadcast over the leading dims of ``points``).

    Returns:
        ``(uv, z)``: uv [..., N, 2] float pixel coordinates (u = column, v = row; pixel centres at integers) and
        z [..., N] depth. Points with z <= 0 get non-finite or meaningless uv: mask them with ``z > 0``.
    """
    _check_K(K, "project")
    if points.shape[-1] != 3:
        raise ValueError(f"project: points must be [..., N, 3], got {list(points.shape)}")
    K = K.to(points.dtype)
    z = points[..., 2]
    x = points[..., 0] / z
    y = points[..., 1] / z
    fx, s, cx = K[..., 0, 0, None], K[..., 0, 1, None], K[..., 0, 2, None]
    fy, cy = K[..., 1, 1, None], K[..., 1, 2, None]
    uv = torch.stack([fx * x + s * y + cx, fy * y + cy], dim=-1)
    return uv, z


def backproject(u: Tensor, v: Tensor, z: Tensor, K: Tensor) -> Tensor:
    """Inverse of :func:`project`: pixel coordinates + depth to camera-frame points.

    Args:
        u: [..., N] column coordinates (pixel centres at integers); any float or integer dtype.
        v: [..., N] row coordinates.
        z: [..., N] depth along the optical axis (metres), not the ray length.
        K: [3, 3] or [..., 3, 3].

    Returns:
        [..., N, 3] float points with ``X = (u - cx - s y) z / fx``, ``Y = (v - cy) z / fy``, ``Z = z``.
    """
    _check_K(K, "backproject")
    dtype = z.dtype if z.is_floating_point() else torch.float32
    u, v, z, K = u.to(dtype), v.to(dtype), z.to(dtype), K.to(dtype)
    fx, s, cx = K[..., 0, 0, None], K[..., 0, 1, None], K[..., 0, 2, None]
    fy, cy = K[..., 1, 1, None], K[..., 1, 2, None]
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    return torch.stack([x * z, y * z, z], dim=-1)


def pixel_index(uv: Tensor) -> Tensor:
    """The pixel (column, row) that continuous coordinates fall in: ``floor(uv + 0.5)``, int64 [..., 2]."""
    return torch.floor(uv + 0.5).long()


def depth_to_points(depth: Tensor, K: Tensor, mask: Tensor = None) -> Tensor:
    """All valid pixels of one depth map as camera-frame points (pixel centres).

    Args:
        depth: [H, W] or [1, H, W] float metres; 0, negative or non-finite = invalid.
        K: [3, 3].
        mask: optional bool [H, W] (or [1, H, W]); only pixels where it is True are used.

    Returns:
        [N, 3] float points in row-major pixel order.
    """
    d = depth.reshape(depth.shape[-2:]) if depth.dim() == 3 else depth
    if d.dim() != 2:
        raise ValueError(f"depth_to_points: depth must be [H, W] or [1, H, W], got {list(depth.shape)}")
    valid = torch.isfinite(d) & (d > 0)
    if mask is not None:
        valid &= mask.reshape(d.shape)
    v, u = torch.nonzero(valid, as_tuple=True)
    return backproject(u, v, d[v, u], K)


def points_to_depth(points: Tensor, K: Tensor, size: Tuple[int, int], lengths: Tensor = None) -> Tensor:
    """Splat camera-frame points into a sparse depth map, keeping the nearest point per pixel.

    Args:
        points: [N, 3] or padded [B, N, 3] float, camera frame.
        K: [3, 3] or [B, 3, 3].
        size: (H, W) of the output.
        lengths: optional int64 [B] valid points per cloud (padded input only).

    Returns:
        [H, W] (or [B, 1, H, W] for batched input) float depth, 0 where no point lands. Points behind the
        camera, non-finite or outside the image are dropped.
    """
    H, W = int(size[0]), int(size[1])
    batched = points.dim() == 3
    pts = points if batched else points[None]
    B, N = pts.shape[:2]
    Kb = K if K.dim() == 3 else K.expand(B, 3, 3)
    uv, z = project(pts, Kb)
    pix = pixel_index(torch.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0).clamp(-2, 2 ** 30))
    ok = torch.isfinite(z) & (z > 0) & torch.isfinite(uv).all(-1)
    ok &= (pix[..., 0] >= 0) & (pix[..., 0] < W) & (pix[..., 1] >= 0) & (pix[..., 1] < H)
    if lengths is not None:
        ok &= torch.arange(N, device=pts.device)[None] < lengths.to(pts.device)[:, None]
    flat = torch.arange(B, device=pts.device)[:, None] * (H * W) + pix[..., 1] * W + pix[..., 0]
    out = torch.full((B * H * W,), float("inf"), dtype=pts.dtype, device=pts.device)
    out.scatter_reduce_(0, flat[ok], z[ok], reduce="amin")
    out = torch.where(torch.isinf(out), torch.zeros_like(out), out)
    return out.view(B, 1, H, W) if batched else out.view(H, W)


def crop_intrinsics(K: ArrayOrTensor, top: float, left: float) -> ArrayOrTensor:
    """Intrinsics of a crop whose top-left pixel was pixel (row ``top``, column ``left``) of the original.

    Args:
        K: [3, 3] or [..., 3, 3] numpy array or tensor.
        top: rows removed above the crop (e.g. ``H - 352`` for KITTI's bottom crop).
        left: columns removed left of the crop.

    Returns:
        A copy with ``cx -= left`` and ``cy -= top`` (a tensor keeps its dtype; numpy becomes float64).
    """
    K2 = K.clone() if isinstance(K, Tensor) else np.array(K, dtype=np.float64)
    K2[..., 0, 2] -= left
    K2[..., 1, 2] -= top
    return K2


def resize_intrinsics(K: ArrayOrTensor, sx: float, sy: float = None) -> ArrayOrTensor:
    """Intrinsics after resizing the image by factors (sx, sy) = (W'/W, H'/H).

    (Not :func:`pointfusion.ops.scale_intrinsics`, which takes the two grid sizes and a pooling mode.)

    With pixel centres at integers, the resize maps u to ``(u + 0.5) sx - 0.5``, so ``fx' = sx fx``,
    ``cx' = (cx + 0.5) sx - 0.5`` (and the same for y). This is exact for resamplers that align pixel corners
    (area averaging, ``F.interpolate(..., align_corners=False)``).

    Args:
        K: [3, 3] or [..., 3, 3] numpy array or tensor.
        sx: horizontal factor W'/W.
        sy: vertical factor H'/H (default ``sx``).

    Returns:
        A scaled copy (a tensor keeps its dtype; numpy becomes float64).
    """
    sy = sx if sy is None else sy
    K2 = K.clone() if isinstance(K, Tensor) else np.array(K, dtype=np.float64)
    K2[..., 0, 0] *= sx
    K2[..., 0, 1] *= sx
    K2[..., 1, 1] *= sy
    K2[..., 0, 2] = (K2[..., 0, 2] + 0.5) * sx - 0.5
    K2[..., 1, 2] = (K2[..., 1, 2] + 0.5) * sy - 0.5
    return K2


def scale_intrinsics(K: ArrayOrTensor, sx: float, sy: float = None) -> ArrayOrTensor:
    """Deprecated name of :func:`resize_intrinsics` (to be removed in the next release)."""
    import warnings

    warnings.warn("pointfusion.data.scale_intrinsics(K, sx, sy) is deprecated: use pointfusion.data."
                  "resize_intrinsics(K, sx, sy) (pointfusion.ops.scale_intrinsics is the size-based op, unchanged)",
                  DeprecationWarning, stacklevel=2)
    return resize_intrinsics(K, sx, sy)


def depth_grid_intrinsics(K: ArrayOrTensor, image_hw: Tuple[int, int], depth_hw: Tuple[int, int]) -> ArrayOrTensor:
    """Intrinsics of a depth map that covers the same field of view as the image at another resolution (ARKit:
    256x192 LiDAR depth beside a 1920x1440 image; RealSense, ScanNet similarly): ``K`` scaled by
    (W_depth / W_image, H_depth / H_image) with :func:`resize_intrinsics`."""
    (H, W), (h, w) = image_hw, depth_hw
    return resize_intrinsics(K, w / W, h / H)


def resample_to_camera(img: Tensor, K_src: ArrayOrTensor, K_dst: ArrayOrTensor, size: Tuple[int, int]) -> Tensor:
    """An image as a camera with the same centre and orientation but intrinsics ``K_dst`` and ``size`` (H, W)
    would see it: each output pixel samples ``img`` at ``K_src K_dst^-1 [u, v, 1]`` (bilinear, zeros outside;
    area-averaged first when shrinking, so no aliasing). Used to bring a colour image onto its depth map's grid.

    Args:
        img: [C, H, W] float.
        K_src: [3, 3] of ``img``. K_dst: [3, 3] of the output grid.
        size: output (H, W).

    Returns:
        [C, size[0], size[1]] float.
    """
    import torch.nn.functional as F

    Ks = torch.as_tensor(np.asarray(K_src, np.float64)) if not isinstance(K_src, Tensor) else K_src.double()
    Kd = torch.as_tensor(np.asarray(K_dst, np.float64)) if not isinstance(K_dst, Tensor) else K_dst.double()
    h, w = int(size[0]), int(size[1])
    C, H, W = img.shape
    x = img.float()
    shrink = min(Ks[0, 0] / Kd[0, 0], Ks[1, 1] / Kd[1, 1]).item()  # source pixels per output pixel
    if shrink >= 1.5:
        f = int(shrink)
        H2, W2 = max(1, H // f), max(1, W // f)
        x = F.interpolate(x[None], size=(H2, W2), mode="area")[0]
        Ks = resize_intrinsics(Ks, W2 / W, H2 / H)
        H, W = H2, W2
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64),
                          indexing="ij")
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(Kd).T
    src = rays @ Ks.T
    us, vs = src[..., 0] / src[..., 2], src[..., 1] / src[..., 2]
    grid = torch.stack([(us + 0.5) / W * 2 - 1, (vs + 0.5) / H * 2 - 1], -1).float()
    return F.grid_sample(x[None], grid[None], mode="bilinear", padding_mode="zeros", align_corners=False)[0]
