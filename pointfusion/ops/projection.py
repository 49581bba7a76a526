"""Points -> image grid: ``project_points``, ``scale_intrinsics`` and ``sparse_depth``.

Pixel convention (every op of pointfusion): pixel centres sit at integer coordinates, so pixel (i, j) covers
u in [i - 0.5, i + 0.5) and v in [j - 0.5, j + 0.5); a point at (u, v) lands in pixel (floor(u + 0.5),
floor(v + 0.5)), flat index ``j * W + i`` of an H x W grid, and ``-1`` means "no pixel".
"""
from __future__ import annotations

import math
from typing import NamedTuple, Optional, Sequence

import torch
from torch import Tensor

from .. import _config
from ._common import Checks, call_op, check_pix_values, image_size_arg, reference_fallback, register_autocast_fp32

__all__ = ["Projection", "SparseDepthMap", "project_points", "scale_intrinsics", "sparse_depth"]

_CHECK = Checks("project_points")


class Projection(NamedTuple):
    """Result of :func:`project_points`.

    Attributes:
        pix: [B, N] int64 flat pixel index ``v_i * W + u_i``; -1 for padding, non-finite points, points behind
            the camera (z <= 0) and points outside the grid.
        uv: [B, N, 2] pixel coordinates (u, v) of every valid point, also outside the grid or behind the camera;
            0 for padding and non-finite points. Differentiable.
        depth: [B, N] camera-frame z of every valid point; 0 for padding and non-finite points. Differentiable.
    """

    pix: Tensor
    uv: Tensor
    depth: Tensor


class SparseDepthMap(NamedTuple):
    """Result of :func:`sparse_depth`.

    Attributes:
        depth_map: [B, 1, H, W] depth (dtype of the input depth), 0 where no point landed.
        mask: [B, 1, H, W] bool, True where at least one point landed.
    """

    depth_map: Tensor
    mask: Tensor


def project_points(points: Tensor, intrinsics: Tensor, image_size: Sequence[int], *,
                   lengths: Optional[Tensor] = None, extrinsics: Optional[Tensor] = None) -> Projection:
    """Projects padded point clouds into an H x W pixel grid with a pinhole camera.

    ``c = R p + t`` (with ``extrinsics``; else ``c = p``), ``(q0, q1, q2) = K c``, ``u = q0 / q2``,
    ``v = q1 / q2``, ``depth = c_z``; the point lands in pixel ``(floor(u + 0.5), floor(v + 0.5))``.

    Args:
        points: [B, N, 3] float32/float64, in the camera frame (x right, y down, z forward; metres), or in a
            world frame when ``extrinsics`` is given.
        intrinsics: [B, 3, 3] or [3, 3], same dtype and device: K **of the target grid** (use
            :func:`scale_intrinsics` for a resized grid). Must be finite and invertible.
        image_size: (H, W) of the target grid, both > 0.
        lengths: optional int64 [B], valid points per cloud (default N); later points get pix = -1.
        extrinsics: optional [B, 4, 4] or [4, 4] world -> camera transform ``[R | t]`` (the last row is not
            used). Must be finite.

    Returns:
        :class:`Projection` ``(pix [B, N] int64, uv [B, N, 2], depth [B, N])``. ``uv`` and ``depth`` are
        differentiable w.r.t. points, intrinsics and extrinsics; ``pix`` is not.

    Points with a NaN/inf coordinate are dropped (pix = -1, uv = depth = 0). Under autocast the op runs in
    float32. Deterministic on every backend; the CPU and CUDA kernels and ``pointfusion.reference`` round
    identically, so they agree on every pixel. With the opt-in reference fallback
    (``pointfusion.set_use_reference(True)``) it runs :func:`pointfusion.reference.project_points` instead.

    Example:
        >>> K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        >>> pix, uv, depth = pointfusion.ops.project_points(torch.rand(2, 1000, 3) + 1, K, (480, 640))
    """
    H, W = image_size_arg("project_points", image_size)
    if (ref := reference_fallback("project_points")) is not None:
        return Projection(*ref(points, intrinsics, (H, W), lengths=lengths, extrinsics=extrinsics))
    if points.device.type != "cpu" and points.dim() == 3 and _config.syncing_checks_active():
        _check_values(points, intrinsics, extrinsics, lengths)
    # the op returns its float outputs first (opcheck's autograd check sums the outputs into the first one's dtype)
    uv, depth, pix = call_op(torch.ops.pointfusion.project_points.default, points, intrinsics, extrinsics, lengths,
                              H, W)
    return Projection(pix, uv, depth)


def _check_values(points: Tensor, intrinsics: Tensor, extrinsics: Optional[Tensor],
                  lengths: Optional[Tensor]) -> None:
    """The value checks of csrc/projection.cpp (check_project_points_values_cpu) for accelerator tensors, with
    one device sync: the lengths' range and the camera matrices travel to the host in one copy (as float64,
    exact for lengths below 2^53) and are checked there (on the device, the determinant alone is a batched LU
    launch, and each ``bool(...)`` would be another sync). Arguments on another device than the points are
    left to the op's device check."""
    dev = points.device
    use_lengths = lengths is not None and lengths.numel() > 0 and lengths.device == dev
    use_k = intrinsics.shape[-2:] == (3, 3) and intrinsics.is_floating_point() and intrinsics.device == dev
    use_e = extrinsics is not None and extrinsics.is_floating_point() and extrinsics.device == dev
    parts = ([torch.stack(torch.aminmax(lengths.detach())).to(torch.float64)] if use_lengths else []) \
        + ([intrinsics.detach().reshape(-1).to(torch.float64)] if use_k else []) \
        + ([extrinsics.detach().reshape(-1).to(torch.float64)] if use_e else [])
    if not parts:
        return
    host = (parts[0] if len(parts) == 1 else torch.cat(parts)).cpu()
    if use_lengths:
        lo, hi = (int(v) for v in host[:2].tolist())
        host = host[2:]
        N = points.shape[1]
        if lo < 0 or hi > N:
            _CHECK.fail(f"lengths must lie in [0, N] = [0, {N}], got values in [{lo}, {hi}]", ValueError)
    n_k = intrinsics.numel() if use_k else 0
    _check_camera_values(host[:n_k].reshape(-1, 3, 3) if use_k else None, host[n_k:] if use_e else None)


def _check_camera_values(K: Optional[Tensor], extrinsics: Optional[Tensor]) -> None:
    """Camera value checks on host float64 copies: K [B, 3, 3] finite and invertible, extrinsics finite."""
    if K is not None:
        finite = torch.isfinite(K).flatten(1).all(1)
        if not bool(finite.all()):
            b = int((~finite).nonzero()[0, 0])
            _CHECK.fail(f"intrinsics must be finite, got a non-finite entry in matrix {b}", ValueError)
        det = torch.linalg.det(K)
        norm2 = (K * K).sum((1, 2))
        singular = ~(det.abs() > 1e-12 * norm2 * norm2.sqrt())
        if bool(singular.any()):
            b = int(singular.nonzero()[0, 0])
            _CHECK.fail(f"intrinsics must be invertible, got a singular matrix {b} (det = {float(det[b]):g})",
                        ValueError)
    if extrinsics is not None and not bool(torch.isfinite(extrinsics).all()):
        _CHECK.fail("extrinsics must be finite", ValueError)


def scale_intrinsics(intrinsics: Tensor, src_size: Sequence[int], dst_size: Sequence[int], *,
                     mode: str = "area") -> Tensor:
    """Intrinsics of a resized grid: ``K' = A @ K`` with ``A = [[sx, 0, ox], [0, sy, oy], [0, 0, 1]]``.

    Modes (``u' = sx * u + ox``, the same for v):

    - ``"area"``: average pooling / area or bilinear (``align_corners=False``) resizing, which keep the grid's
      outer edges: ``u' = (u + 0.5) * s - 0.5`` with ``s = W' / W`` (``sy = H' / H``).
    - ``"stride"``: a strided convolution (or ``x[..., ::s, ::s]``), whose output pixel i sits on input pixel
      ``s * i``: ``u' = u / s``, with the integer stride ``s`` read from the sizes; ``W'`` must be
      ``ceil(W / s)`` or ``floor(W / s)``.

    Args:
        intrinsics: [..., 3, 3] floating point.
        src_size: (H, W) of the grid ``intrinsics`` belongs to.
        dst_size: (H', W') of the resized grid.
        mode: ``"area"`` or ``"stride"``; pick the one that matches the network's own downsampling.

    Returns:
        [..., 3, 3] intrinsics of the (H', W') grid, same dtype and device; differentiable.
    """
    check = Checks("scale_intrinsics")
    if mode not in ("area", "stride"):
        check.fail(f"mode must be 'area' or 'stride', got {mode!r}", ValueError)
    if intrinsics.dim() < 2 or intrinsics.shape[-2:] != (3, 3) or not intrinsics.is_floating_point():
        check.fail(f"intrinsics must be a floating-point [..., 3, 3], got {intrinsics.dtype} "
                   f"{list(intrinsics.shape)}", ValueError)
    (H, W), (H2, W2) = image_size_arg("scale_intrinsics", src_size), image_size_arg("scale_intrinsics", dst_size)
    if min(H, W, H2, W2) <= 0:
        check.fail(f"sizes must be positive, got src_size {(H, W)} and dst_size {(H2, W2)}", ValueError)
    if mode == "area":
        sx, sy = W2 / W, H2 / H
        ox, oy = 0.5 * sx - 0.5, 0.5 * sy - 0.5
    else:
        sx, sy = 1.0 / _stride(check, W, W2), 1.0 / _stride(check, H, H2)
        ox = oy = 0.0
    # K' = A @ K written out row by row: elementwise ops keep the dtype under autocast (a matmul would turn
    # float32 intrinsics into bf16 on CUDA, and the projection needs them exact)
    rows = intrinsics.unbind(-2)
    return torch.stack([sx * rows[0] + ox * rows[2], sy * rows[1] + oy * rows[2], rows[2]], -2)


def _stride(check: Checks, src: int, dst: int) -> int:
    s = round(src / dst)
    if s < 1 or dst not in (math.ceil(src / s), src // s):
        check.fail(f"mode='stride' needs each dst size to be ceil or floor of src / s for an integer stride s >= 1, "
                   f"got src {src} and dst {dst}", ValueError)
    return s


def sparse_depth(pix: Tensor, depth: Tensor, image_size: Sequence[int], *, reduce: str = "min") -> SparseDepthMap:
    """Sparse depth map of projected points (e.g. ``pix`` and ``depth`` of :func:`project_points`).

    Args:
        pix: [B, N] int64 flat pixel indices in [-1, H*W); -1 = no pixel.
        depth: [B, N] float32/float64. Points whose depth is not finite and > 0 are ignored.
        image_size: (H, W), both > 0.
        reduce: ``"min"``, a z-buffer: the nearest point of a pixel wins (ties: the lower point index gets the
            gradient); or ``"mean"``, the average depth of the pixel's points.

    Returns:
        :class:`SparseDepthMap` ``(depth_map [B, 1, H, W], mask [B, 1, H, W] bool)``: empty pixels hold 0 and
        mask False. ``depth_map`` is differentiable w.r.t. depth.

    Deterministic on every backend (on CUDA, "min" is an integer atomicMin on the depth's bits, which order like
    the positive floats they encode; "mean" sums each pixel's points in index order). Under autocast the op
    runs in float32. pix outside [-1, H*W) raises on the CPU, and on CUDA when value checks are on. With the opt-in
    reference fallback (``pointfusion.set_use_reference(True)``) it runs :func:`pointfusion.reference.sparse_depth`.
    """
    H, W = image_size_arg("sparse_depth", image_size)
    if (ref := reference_fallback("sparse_depth")) is not None:
        return SparseDepthMap(*ref(pix, depth, (H, W), reduce=reduce))
    if _config.syncing_checks_active():
        check_pix_values("sparse_depth", pix, H * W)
    return SparseDepthMap(*call_op(torch.ops.pointfusion.sparse_depth.default, pix, depth, H, W, reduce))


# ---- fake kernels: the same checks as csrc/projection.cpp, then the output shapes ----------------------------------
def _check_camera_matrix(m: Tensor, points: Tensor, name: str, size: int) -> None:
    check = _CHECK
    B = points.shape[0]
    shape_ok = (m.dim() == 2 or (m.dim() == 3 and m.shape[0] == B)) and m.shape[-1] == size and m.shape[-2] == size
    check(shape_ok, f"{name} must be [{size}, {size}] or [B, {size}, {size}] with B = {B}, got {list(m.shape)}")
    check(m.dtype == points.dtype, f"points and {name} must have the same dtype, got {points.dtype} and {m.dtype}")
    check(m.device == points.device,
          f"points and {name} must be on the same device, got {points.device} and {m.device}")


@torch.library.register_fake("pointfusion::project_points")
def _project_points_fake(points, intrinsics, extrinsics, lengths, height, width):
    check = _CHECK
    check(points.dim() == 3 and points.shape[2] == 3, f"points must be [B, N, 3], got {list(points.shape)}")
    check(points.dtype in (torch.float32, torch.float64), f"points must be float32 or float64, got {points.dtype}")
    _check_camera_matrix(intrinsics, points, "intrinsics", 3)
    if extrinsics is not None:
        _check_camera_matrix(extrinsics, points, "extrinsics", 4)
    check.lengths("lengths", lengths, points.shape[0], points.device)
    check.image_size(height, width)
    B, N = points.shape[0], points.shape[1]
    return points.new_empty((B, N, 2)), points.new_empty((B, N)), points.new_empty((B, N), dtype=torch.int64)


@torch.library.register_fake("pointfusion::sparse_depth")
def _sparse_depth_fake(pix, depth, height, width, reduce):
    check = Checks("sparse_depth")
    check(pix.dim() == 2, f"pix must be [B, N], got {list(pix.shape)}")
    check(pix.dtype == torch.int64, f"pix must be int64, got {pix.dtype}")
    check(depth.shape == pix.shape, f"depth must be [B, N] = {list(pix.shape)} like pix, got {list(depth.shape)}")
    check(depth.dtype in (torch.float32, torch.float64), f"depth must be float32 or float64, got {depth.dtype}")
    check(pix.device == depth.device, f"pix and depth must be on the same device, got {pix.device} and {depth.device}")
    check.image_size(height, width)
    check.value(reduce in ("min", "mean"), f"reduce must be 'min' or 'mean', got '{reduce}'")
    B = pix.shape[0]
    return depth.new_empty((B, 1, height, width)), depth.new_empty((B, 1, height, width), dtype=torch.bool)


# ---- autograd (pure PyTorch, hence itself differentiable) ----------------------------------------------------------
def _valid_points(points: Tensor, lengths: Optional[Tensor]) -> Tensor:
    """[B, N] bool: inside lengths and all coordinates finite (the points whose uv/depth are not 0)."""
    B, N = points.shape[0], points.shape[1]
    valid = torch.isfinite(points).all(-1)
    if lengths is not None:
        valid = valid & (torch.arange(N, device=points.device).view(1, N) < lengths.view(B, 1))
    return valid


def project_points_backward(points: Tensor, intrinsics: Tensor, extrinsics: Optional[Tensor],
                            lengths: Optional[Tensor], grad_uv: Tensor, grad_depth: Tensor):
    """Gradients of (uv, depth) w.r.t. points [B, N, 3], intrinsics and extrinsics (shaped like the inputs)."""
    B = points.shape[0]
    valid = _valid_points(points, lengths).unsqueeze(-1)
    zero = torch.zeros((), dtype=points.dtype, device=points.device)
    p = torch.where(valid, points, zero)                               # invalid rows carry no gradient
    K = intrinsics.expand(B, 3, 3)
    if extrinsics is not None:
        R, t = extrinsics.expand(B, 4, 4)[:, :3, :3], extrinsics.expand(B, 4, 4)[:, :3, 3]
        c = p @ R.transpose(1, 2) + t.unsqueeze(1)
    else:
        c = p
    q = c @ K.transpose(1, 2)                                          # [B, N, 3]
    q2 = torch.where(valid.squeeze(-1), q[..., 2], torch.ones((), dtype=q.dtype, device=q.device))
    u, v = q[..., 0] / q2, q[..., 1] / q2
    gu = torch.where(valid.squeeze(-1), grad_uv[..., 0], zero)
    gv = torch.where(valid.squeeze(-1), grad_uv[..., 1], zero)
    gd = torch.where(valid.squeeze(-1), grad_depth, zero)
    gq = torch.stack([gu / q2, gv / q2, -(gu * u + gv * v) / q2], -1)   # d/dq of u = q0/q2, v = q1/q2
    grad_K = gq.transpose(1, 2) @ c                                    # [B, 3, 3]
    gc = gq @ K + torch.stack([torch.zeros_like(gd), torch.zeros_like(gd), gd], -1)
    grad_E = None
    if extrinsics is not None:
        grad_E = torch.cat([torch.cat([gc.transpose(1, 2) @ p, gc.sum(1).unsqueeze(-1)], -1),
                            torch.zeros((B, 1, 4), dtype=gc.dtype, device=gc.device)], 1)
        grad_points = gc @ R
        if extrinsics.dim() == 2:
            grad_E = grad_E.sum(0)
    else:
        grad_points = gc
    if intrinsics.dim() == 2:
        grad_K = grad_K.sum(0)
    return torch.where(valid, grad_points, zero), grad_K, grad_E


def _project_points_setup_context(ctx, inputs, output):
    points, intrinsics, extrinsics, lengths, _, _ = inputs
    ctx.save_for_backward(points, intrinsics, extrinsics, lengths)


def _project_points_backward(ctx, grad_uv, grad_depth, grad_pix):
    points, intrinsics, extrinsics, lengths = ctx.saved_tensors
    if grad_uv is None:
        grad_uv = torch.zeros(points.shape[:2] + (2,), dtype=points.dtype, device=points.device)
    if grad_depth is None:
        grad_depth = torch.zeros(points.shape[:2], dtype=points.dtype, device=points.device)
    gp, gk, ge = project_points_backward(points, intrinsics, extrinsics, lengths, grad_uv, grad_depth)
    need = ctx.needs_input_grad
    return (gp if need[0] else None, gk if need[1] else None, ge if need[2] else None, None, None, None)


def sparse_depth_backward(pix: Tensor, depth: Tensor, depth_map: Tensor, grad_map: Tensor, reduce: str) -> Tensor:
    """Gradient of ``depth_map`` w.r.t. depth [B, N]: "min" gives each pixel's gradient to its winner (the
    nearest point, the lowest index among equal depths), "mean" shares it evenly among the pixel's points."""
    B, N = pix.shape
    P = depth_map.shape[2] * depth_map.shape[3]
    valid = (pix >= 0) & (pix < P) & torch.isfinite(depth) & (depth > 0)
    pc = torch.where(valid, pix, 0)
    g = grad_map.reshape(B, P).gather(1, pc)
    zero = torch.zeros((), dtype=g.dtype, device=g.device)
    if reduce == "min":
        cand = valid & (depth == depth_map.reshape(B, P).gather(1, pc))
        n = torch.arange(N, device=pix.device).expand(B, N)
        first = torch.full((B, P), N, dtype=torch.int64, device=pix.device).scatter_reduce(
            1, pc, torch.where(cand, n, N), "amin")
        return torch.where(cand & (first.gather(1, pc) == n), g, zero)
    count = torch.zeros((B, P), dtype=torch.int64, device=pix.device).scatter_add(1, pc, valid.long())
    return torch.where(valid, g / count.gather(1, pc).clamp_min(1), zero)


def _sparse_depth_setup_context(ctx, inputs, output):
    pix, depth, _, _, reduce = inputs
    ctx.reduce = reduce
    ctx.save_for_backward(pix, depth, output[0])


def _sparse_depth_backward(ctx, grad_map, grad_mask):
    pix, depth, depth_map = ctx.saved_tensors
    if grad_map is None or not ctx.needs_input_grad[1]:
        return None, None, None, None, None
    return None, sparse_depth_backward(pix, depth, depth_map, grad_map, ctx.reduce), None, None, None


torch.library.register_autograd("pointfusion::project_points", _project_points_backward,
                                setup_context=_project_points_setup_context)
torch.library.register_autograd("pointfusion::sparse_depth", _sparse_depth_backward,
                                setup_context=_sparse_depth_setup_context)
register_autocast_fp32("project_points")
register_autocast_fp32("sparse_depth")
