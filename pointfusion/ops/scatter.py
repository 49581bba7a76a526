"""Point features <-> image pixels: ``scatter_to_image`` and ``gather_from_image``.

Both take ``pix`` [B, N] int64, the flat pixel index of every point (e.g. from
:func:`pointfusion.ops.project_points`), -1 for points without a pixel.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from .. import _config
from ._common import Checks, call_op, check_pix_values, image_size_arg, reference_fallback

__all__ = ["scatter_to_image", "gather_from_image"]

_REDUCES = ("sum", "mean", "max")


def scatter_to_image(features: Tensor, pix: Tensor, image_size: Sequence[int], *, reduce: str = "sum") -> Tensor:
    """Scatters point features into an empty image.

    Args:
        features: [B, C, N] float16/bfloat16/float32/float64.
        pix: [B, N] int64 flat pixel indices in [-1, H*W); points with -1 are dropped.
        image_size: (H, W), both > 0.
        reduce: how the points of one pixel combine: ``"sum"``, ``"mean"`` or ``"max"``.

    Returns:
        [B, C, H, W], dtype of features (float16/bfloat16 accumulate in float32); pixels without points are 0.
        Differentiable w.r.t. features; for ``"max"`` the gradient follows ``torch.scatter_reduce(..., "amax")``
        (shared evenly among the points equal to the maximum). A NaN feature makes its pixel's max NaN.

    The forward is deterministic on every backend: each pixel reduces its points in increasing index (on CUDA
    through a stable sort by pixel, no float atomics), so CPU and CUDA agree bit for bit. The backward reads
    each point's pixel (no atomics either). pix outside [-1, H*W) raises on the CPU, and on CUDA when value checks
    are on. The op keeps the features' dtype under autocast. With the opt-in reference fallback
    (``pointfusion.set_use_reference(True)``) it runs :func:`pointfusion.reference.scatter_to_image` instead.

    Example:
        >>> img = pointfusion.ops.scatter_to_image(torch.rand(2, 16, 500), pix, (60, 80), reduce="mean")
    """
    H, W = image_size_arg("scatter_to_image", image_size)
    if (ref := reference_fallback("scatter_to_image")) is not None:
        return ref(features, pix, (H, W), reduce=reduce)
    if _config.syncing_checks_active():
        check_pix_values("scatter_to_image", pix, H * W)
    return call_op(torch.ops.pointfusion.scatter_to_image.default, features, pix, H, W, reduce)


def gather_from_image(image: Tensor, pix: Tensor) -> Tensor:
    """Reads the image at the points' pixels.

    Args:
        image: [B, C, H, W] float16/bfloat16/float32/float64. Contiguous and channels-last images (also channel
            slices and expanded tensors) are read in place; spatial crops are copied first.
        pix: [B, N] int64 flat pixel indices in [-1, H*W).

    Returns:
        [B, C, N] ``image[b, :, pix[b, n]]``, dtype of image, 0 where pix is -1. Differentiable w.r.t. image:
        the backward is a scatter-add, deterministic on the CPU; on CUDA it uses atomics, or the sorted
        (deterministic) scatter when ``torch.are_deterministic_algorithms_enabled()``.

    pix outside [-1, H*W) raises on the CPU, and on CUDA when value checks are on. Keeps the dtype under autocast.
    With the opt-in reference fallback (``pointfusion.set_use_reference(True)``) it runs
    :func:`pointfusion.reference.gather_from_image` instead.

    Example:
        >>> feats = pointfusion.ops.gather_from_image(torch.rand(2, 16, 60, 80), pix)   # [2, 16, N]
    """
    if (ref := reference_fallback("gather_from_image")) is not None:
        return ref(image, pix)
    if _config.syncing_checks_active() and image.dim() == 4:
        check_pix_values("gather_from_image", pix, image.shape[2] * image.shape[3])
    return call_op(torch.ops.pointfusion.gather_from_image.default, image, pix)


# ---- fake kernels: the same checks as csrc/scatter.cpp, then the output shapes -------------------------------------
def _check_pix(check: Checks, pix: Tensor, B, N, device) -> None:
    if N is None:
        check(pix.dim() == 2 and pix.shape[0] == B, f"pix must be [B, N] with B = {B}, got {list(pix.shape)}")
    else:
        check(pix.dim() == 2 and pix.shape[0] == B and pix.shape[1] == N,
              f"pix must be [B, N] = [{B}, {N}], got {list(pix.shape)}")
    check(pix.dtype == torch.int64, f"pix must be int64, got {pix.dtype}")
    check(pix.device == device, f"pix must be on {device} like the other inputs, got {pix.device}")


def _check_reduce(check: Checks, reduce: str) -> None:
    check.value(reduce in _REDUCES, f"reduce must be 'sum', 'mean' or 'max', got '{reduce}'")


@torch.library.register_fake("pointfusion::scatter_to_image")
def _scatter_to_image_fake(features, pix, height, width, reduce):
    check = Checks("scatter_to_image")
    check(features.dim() == 3, f"features must be [B, C, N], got {list(features.shape)}")
    check(features.dtype.is_floating_point, f"features must be a floating-point tensor, got {features.dtype}")
    _check_pix(check, pix, features.shape[0], features.shape[2], features.device)
    check.image_size(height, width)
    _check_reduce(check, reduce)
    return features.new_empty((features.shape[0], features.shape[1], height, width))


@torch.library.register_fake("pointfusion::_scatter_to_image_backward")
def _scatter_to_image_backward_fake(grad_out, pix, features, out, reduce):
    check = Checks("_scatter_to_image_backward")
    check(grad_out.dim() == 4 and grad_out.dtype.is_floating_point,
          f"grad_out must be a floating-point [B, C, H, W], got {grad_out.dtype} {list(grad_out.shape)}")
    _check_pix(check, pix, grad_out.shape[0], None, grad_out.device)
    _check_reduce(check, reduce)
    if reduce == "max":
        check(features is not None and out is not None, "reduce='max' needs features and out")
    B, C, N = grad_out.shape[0], grad_out.shape[1], pix.shape[1]
    return grad_out.new_empty((B, C, N))


@torch.library.register_fake("pointfusion::gather_from_image")
def _gather_from_image_fake(image, pix):
    check = Checks("gather_from_image")
    check(image.dim() == 4, f"image must be [B, C, H, W], got {list(image.shape)}")
    check(image.dtype.is_floating_point, f"image must be a floating-point tensor, got {image.dtype}")
    check(image.shape[2] > 0 and image.shape[3] > 0, f"image must have H, W > 0, got {list(image.shape)}")
    _check_pix(check, pix, image.shape[0], None, image.device)
    return image.new_empty((image.shape[0], image.shape[1], pix.shape[1]))


@torch.library.register_fake("pointfusion::_gather_from_image_backward")
def _gather_from_image_backward_fake(grad_out, pix, height, width):
    check = Checks("_gather_from_image_backward")
    check(grad_out.dim() == 3 and grad_out.dtype.is_floating_point,
          f"grad_out must be a floating-point [B, C, N], got {grad_out.dtype} {list(grad_out.shape)}")
    _check_pix(check, pix, grad_out.shape[0], grad_out.shape[2], grad_out.device)
    check.image_size(height, width)
    return grad_out.new_empty((grad_out.shape[0], grad_out.shape[1], height, width))


# ---- autograd: scatter and gather are each other's adjoints, so every backward is one of the ops again and
# double backward works ----------------------------------------------------------------------------------------------
def _scatter_setup_context(ctx, inputs, output):
    features, pix, _, _, reduce = inputs
    ctx.reduce = reduce
    is_max = reduce == "max"
    ctx.save_for_backward(pix, features if is_max else None, output if is_max else None)


def _scatter_backward(ctx, grad):
    pix, features, out = ctx.saved_tensors
    if not ctx.needs_input_grad[0]:
        return None, None, None, None, None
    grad_features = call_op(torch.ops.pointfusion._scatter_to_image_backward.default, grad, pix, features, out,
                            ctx.reduce)
    return grad_features, None, None, None, None


def _scatter_backward_setup_context(ctx, inputs, output):
    grad_out, pix, features, out, reduce = inputs
    ctx.reduce = reduce
    ctx.size = (grad_out.shape[2], grad_out.shape[3])
    ctx.save_for_backward(pix, features, out)


def _scatter_backward_backward(ctx, gg):
    # grad_features = w * grad_out[pix] with per-point weights w (1, 1/count, or the max's tie share): its
    # adjoint w.r.t. grad_out is the sum-scatter of w * gg; w is piecewise constant in features and out.
    pix, features, out = ctx.saved_tensors
    if not ctx.needs_input_grad[0]:
        return None, None, None, None, None
    H, W = ctx.size
    if ctx.reduce == "max":
        ones = torch.ones((gg.shape[0], gg.shape[1], H, W), dtype=gg.dtype, device=gg.device)
        gg = gg * call_op(torch.ops.pointfusion._scatter_to_image_backward.default, ones, pix, features, out, "max")
    reduce = "mean" if ctx.reduce == "mean" else "sum"
    return call_op(torch.ops.pointfusion.scatter_to_image.default, gg, pix, H, W, reduce), None, None, None, None


def _gather_setup_context(ctx, inputs, output):
    image, pix = inputs
    ctx.size = (image.shape[2], image.shape[3])
    ctx.save_for_backward(pix)


def _gather_backward(ctx, grad):
    (pix,) = ctx.saved_tensors
    if not ctx.needs_input_grad[0]:
        return None, None
    return call_op(torch.ops.pointfusion._gather_from_image_backward.default, grad, pix, *ctx.size), None


def _gather_backward_setup_context(ctx, inputs, output):
    _, pix, _, _ = inputs
    ctx.save_for_backward(pix)


def _gather_backward_backward(ctx, gg):
    (pix,) = ctx.saved_tensors
    if not ctx.needs_input_grad[0]:
        return None, None, None, None
    return call_op(torch.ops.pointfusion.gather_from_image.default, gg, pix), None, None, None


torch.library.register_autograd("pointfusion::scatter_to_image", _scatter_backward,
                                setup_context=_scatter_setup_context)
torch.library.register_autograd("pointfusion::_scatter_to_image_backward", _scatter_backward_backward,
                                setup_context=_scatter_backward_setup_context)
torch.library.register_autograd("pointfusion::gather_from_image", _gather_backward, setup_context=_gather_setup_context)
torch.library.register_autograd("pointfusion::_gather_from_image_backward", _gather_backward_backward,
                                setup_context=_gather_backward_setup_context)
