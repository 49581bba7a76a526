"""Baselines without the model: densify sparse depth by interpolation, by IP-Basic-style morphology or by the
library's own dense fill op (:func:`pointfusion.ops.densify_uv`).

What a user without Point-Fusion would do with the same sparse input. Every baseline takes either

- a sparse depth map ``[H, W]`` (0, negative or non-finite = no sample; every other pixel is a sample at its
  centre), or
- points ``[N, 3]`` as ``(u, v, depth)`` with ``shape=(H, W)``: ``u`` the column and ``v`` the row in pixels,
  pixel centres at integer coordinates (pixel ``[i, j]`` is ``(u, v) = (j, i)``, the convention of the rest of
  the package; subtract 0.5 from COLMAP's ``POINTS2D``). Points with a non-finite value, ``depth <= 0`` or
  outside the pixel area ``[-0.5, W - 0.5) x [-0.5, H - 0.5)`` are dropped; of several points at the same
  ``(u, v)`` (the same pixel for :func:`ipbasic_fill`) the nearest to the camera is kept,

and returns a dense float32 ``[H, W]`` depth map of the same kind as the input: a numpy array for numpy input, a
torch tensor on the input's device for torch input (computed on the CPU with numpy/scipy). With no usable sample
a baseline has no answer and returns ``None`` (report it as "n/a"). Sample values are reproduced exactly by
:func:`nearest_fill` and :func:`linear_fill`, not by :func:`ipbasic_fill` (it blurs).

Needs scipy (``pip install scipy``, or the ``baselines`` extra), imported when a baseline runs; :func:`densify_fill`
needs only the compiled ops.

Length: :func:`ipbasic_fill` (~100 lines) is IP-Basic's ``fill_in_fast`` step list (invert, dilate, close, fill,
blur, re-invert) kept in one function so that it can be read against the original, step by step.
"""
from __future__ import annotations

from typing import Callable, Optional, Sequence, Union

import numpy as np
import torch
from torch import Tensor

__all__ = ["nearest_fill", "linear_fill", "ipbasic_fill", "densify_fill", "BASELINES", "DIAMOND_KERNEL_5"]

ArrayLike = Union[Tensor, np.ndarray]

DIAMOND_KERNEL_5 = np.array([[0, 0, 1, 0, 0],
                             [0, 1, 1, 1, 0],
                             [1, 1, 1, 1, 1],
                             [0, 1, 1, 1, 0],
                             [0, 0, 1, 0, 0]], dtype=bool)
"""IP-Basic's default dilation footprint (``fill_in_fast``)."""

# OpenCV's GaussianBlur((5, 5), sigma=0) uses this fixed binomial kernel (getGaussianKernel's small-kernel table).
_GAUSS_5 = np.array([1.0, 4.0, 6.0, 4.0, 1.0], dtype=np.float32) / 16.0


def _scipy(fn: str):
    try:
        import scipy.interpolate
        import scipy.ndimage
        import scipy.spatial
    except ImportError as e:
        raise ImportError(f"pointfusion.baselines.{fn} needs scipy: pip install scipy "
                          "(or pip install 'pointfusion[baselines]')") from e
    return scipy


def _to_numpy(fn: str, name: str, x: ArrayLike) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu()
        x = (x.to(torch.float64) if x.is_floating_point() else x).numpy()  # numpy has no bfloat16
    elif not isinstance(x, np.ndarray):
        raise ValueError(f"pointfusion.baselines.{fn}: {name} must be a numpy array or torch tensor, "
                         f"got {type(x).__name__}")
    if not np.issubdtype(x.dtype, np.floating):
        # A uint16 PNG read as is (KITTI stores metres x 256) would silently give depths x 256.
        raise ValueError(f"pointfusion.baselines.{fn}: {name} must be floating-point depth, got {x.dtype}; "
                         "convert raw PNG values first (KITTI: png / 256.0, millimetre PNGs: png / 1000.0)")
    return x.astype(np.float64)


def _samples(fn: str, sparse: ArrayLike, shape: Optional[Sequence[int]]
             ) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The usable samples: (uv [N, 2] float64 as (u, v), depth [N] float64, (H, W)), duplicates resolved."""
    x = _to_numpy(fn, "sparse", sparse)
    if shape is None:
        if x.ndim != 2:
            raise ValueError(f"pointfusion.baselines.{fn}: sparse must be a depth map [H, W] (or points [N, 3] "
                             f"with shape=(H, W)), got shape {list(x.shape)}")
        H, W = x.shape
        ok = np.isfinite(x) & (x > 0)
        v, u = np.nonzero(ok)
        return np.stack([u, v], 1).astype(np.float64), x[ok], (H, W)
    if len(shape) != 2 or any(int(s) != s or s < 1 for s in shape):
        raise ValueError(f"pointfusion.baselines.{fn}: shape must be (H, W) with positive ints, got {shape!r}")
    H, W = int(shape[0]), int(shape[1])
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"pointfusion.baselines.{fn}: with shape given, sparse must be points [N, 3] as "
                         f"(u, v, depth), got shape {list(x.shape)}")
    ok = (np.isfinite(x).all(1) & (x[:, 2] > 0) & (x[:, 0] >= -0.5) & (x[:, 0] < W - 0.5)
          & (x[:, 1] >= -0.5) & (x[:, 1] < H - 0.5))
    x = x[ok]
    # Several depths at one position: keep the nearest surface (sort by depth, keep the first of each position).
    x = x[np.argsort(x[:, 2], kind="stable")]
    _, first = np.unique(x[:, :2], axis=0, return_index=True)
    x = x[np.sort(first)]
    return x[:, :2], x[:, 2], (H, W)


def _as_output(out: np.ndarray, like: ArrayLike) -> ArrayLike:
    out = out.astype(np.float32)
    return torch.from_numpy(out).to(like.device) if isinstance(like, Tensor) else out


def _pixel_grid(H: int, W: int) -> np.ndarray:
    """[H*W, 2] (u, v) of every pixel centre, row-major."""
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([u.ravel(), v.ravel()], 1).astype(np.float64)


def _nearest(scipy, uv: np.ndarray, depth: np.ndarray, H: int, W: int) -> np.ndarray:
    _, idx = scipy.spatial.cKDTree(uv).query(_pixel_grid(H, W), k=1)
    return depth[idx].reshape(H, W)


def nearest_fill(sparse: ArrayLike, shape: Optional[Sequence[int]] = None) -> Optional[ArrayLike]:
    """Nearest-neighbour interpolation: every pixel takes the depth of the nearest sample (Euclidean in pixels).

    Args:
        sparse: depth map [H, W] (0 = empty), or points [N, 3] as (u, v, depth) when ``shape`` is given; float,
            numpy or torch (see the module docstring).
        shape: (H, W) of the output for point input; None for a depth map.

    Returns:
        float32 [H, W] depth (numpy, or torch on the input's device), or None without any usable sample. Ties
        (equidistant samples) go to one of them, deterministically.
    """
    scipy = _scipy("nearest_fill")
    uv, depth, (H, W) = _samples("nearest_fill", sparse, shape)
    if len(depth) == 0:
        return None
    return _as_output(_nearest(scipy, uv, depth, H, W), sparse)


def linear_fill(sparse: ArrayLike, shape: Optional[Sequence[int]] = None) -> Optional[ArrayLike]:
    """Linear interpolation on the Delaunay triangulation of the samples, nearest neighbour outside their hull.

    Inside the convex hull each pixel is the barycentric combination of its triangle's three samples (exact for
    depth that is affine in (u, v); note that a 3D plane has affine *inverse* depth, so only fronto-parallel
    planes are reproduced exactly). Outside the hull, with fewer than 3 samples, or when the samples are
    degenerate (all collinear: no triangle exists), every pixel takes the nearest sample instead.

    Args:
        sparse: depth map [H, W] (0 = empty), or points [N, 3] as (u, v, depth) when ``shape`` is given; float,
            numpy or torch (see the module docstring).
        shape: (H, W) of the output for point input; None for a depth map.

    Returns:
        float32 [H, W] depth (numpy, or torch on the input's device), or None without any usable sample.
    """
    scipy = _scipy("linear_fill")
    uv, depth, (H, W) = _samples("linear_fill", sparse, shape)
    if len(depth) == 0:
        return None
    out = _nearest(scipy, uv, depth, H, W)
    if len(depth) >= 3:
        try:
            tri = scipy.spatial.Delaunay(uv)
        except scipy.spatial.QhullError:  # collinear (flat initial simplex): nearest alone
            return _as_output(out, sparse)
        lin = scipy.interpolate.LinearNDInterpolator(tri, depth, fill_value=np.nan)(_pixel_grid(H, W)).reshape(H, W)
        inside = np.isfinite(lin)
        out[inside] = lin[inside]
    return _as_output(out, sparse)


def ipbasic_fill(sparse: ArrayLike, shape: Optional[Sequence[int]] = None, *, max_depth: float = 100.0,
                 threshold: float = 0.1, dilation_kernel: np.ndarray = DIAMOND_KERNEL_5, close_size: int = 5,
                 fill_size: int = 7, extrapolate: bool = False, extrapolate_size: int = 31,
                 blur: Optional[str] = "gaussian", fill_holes: bool = True) -> Optional[ArrayLike]:
    """Morphological fill in the style of IP-Basic (Ku et al., CRV 2018; kujason/ip_basic ``fill_in_fast``).

    Steps, as ``fill_in_fast``: invert the valid depths (``max_depth - d``, so that a max-dilation prefers the
    *nearest* surface); dilate with ``dilation_kernel``; close small holes (``close_size`` square); fill empty
    pixels from a ``fill_size`` square dilation; optionally (``extrapolate``) extend each column's topmost value
    to the top row and fill from an ``extrapolate_size`` square dilation (for KITTI's LiDAR, which misses the top
    of the frame); 5 x 5 median blur; optional 5 x 5 Gaussian blur of the valid pixels; re-invert. A pixel is
    "empty" while its inverted value is below ``threshold``. Borders follow OpenCV's defaults (dilation and
    erosion ignore the outside, median replicates, Gaussian reflects-101), with scipy.ndimage instead of OpenCV.

    The defaults are IP-Basic's, tuned for **KITTI in metres** (``max_depth`` 100 m, ``threshold`` 0.1 m, kernel
    sizes for 1216 x 352 frames of 64-line LiDAR); for other units scale ``max_depth`` and ``threshold``, for other
    densities adapt the kernels. Departures from IP-Basic: an input sample is any depth > 0 (IP-Basic: > 0.1);
    the ``bilateral`` blur (needs OpenCV) is not offered (IP-Basic's ``gaussian`` option, "lower RMSE", is the
    default here); with ``fill_holes`` (our addition, on by default, so that the result is dense like the other
    baselines) the pixels still empty after the morphological steps take the value of the nearest filled pixel
    *before* the blurs, so no empty pixel is blurred into the depth (IP-Basic blurs zeros into the edges of the
    filled region, which then read as far depth); without it, pixels left empty are 0 (IP-Basic leaves small blur
    residue there).

    Args:
        sparse: depth map [H, W] (0 = empty), or points [N, 3] as (u, v, depth) when ``shape`` is given, rounded
            to the nearest pixel (nearest depth wins); float, numpy or torch (see the module docstring).
        shape: (H, W) of the output for point input; None for a depth map.
        max_depth: inversion offset, in the input unit; every sample must be < ``max_depth - threshold``.
        threshold: inverted values below it count as empty, in the input unit.
        dilation_kernel: 2-D bool/0-1 footprint of the first dilation (odd sizes, symmetric).
        close_size, fill_size, extrapolate_size: odd square kernel sizes of the closing, the hole fill and the
            extrapolation fill.
        extrapolate: extend the topmost depth of each column upwards (IP-Basic's option, for KITTI).
        blur: ``"gaussian"`` or None.
        fill_holes: fill the pixels still empty after the morphology with the nearest filled value, before the
            blurs (False: leave them 0, as IP-Basic does).

    Returns:
        float32 [H, W] depth (numpy, or torch on the input's device), or None without any usable sample.

    Raises:
        ValueError: a sample >= ``max_depth - threshold`` (it would vanish in the inversion), or bad settings.
    """
    fn = "ipbasic_fill"
    nd = _scipy(fn).ndimage
    kernel = _ipbasic_kernel(fn, blur, max_depth, threshold, dilation_kernel, close_size=close_size,
                             fill_size=fill_size, extrapolate_size=extrapolate_size)
    uv, depth, (H, W) = _samples(fn, sparse, shape)
    if len(depth) == 0:
        return None
    if depth.max() >= max_depth - threshold:
        raise ValueError(f"pointfusion.baselines.{fn}: sample depths reach {depth.max():g}, not below "
                         f"max_depth - threshold = {max_depth - threshold:g}; pass a larger max_depth (the default "
                         "100 is IP-Basic's, for KITTI in metres)")
    # Rasterise: nearest pixel, the nearest surface wins (fmin.at keeps the smallest depth per pixel).
    rows, cols = np.rint(uv[:, 1]).astype(np.int64), np.rint(uv[:, 0]).astype(np.int64)
    raster = np.full((H, W), np.inf)
    np.fmin.at(raster, (rows, cols), depth)
    has = np.isfinite(raster)

    # IP-Basic works in float32 (its PNG / 256 maps); so do we, to match its rounding.
    d = np.zeros((H, W), np.float32)
    d[has] = max_depth - raster[has]
    d = _ipbasic_morphology(nd, d, threshold, kernel, close_size, fill_size, extrapolate, extrapolate_size,
                            fill_holes)
    d = nd.median_filter(d, size=5, mode="nearest")
    if blur == "gaussian":
        valid = d > threshold
        blurred = nd.correlate1d(nd.correlate1d(d, _GAUSS_5, axis=0, mode="mirror"), _GAUSS_5, axis=1, mode="mirror")
        d[valid] = blurred[valid]
    valid = d > threshold
    out = np.zeros((H, W), np.float64)
    out[valid] = max_depth - d[valid]
    return _as_output(out, sparse)


def _ipbasic_kernel(fn: str, blur, max_depth: float, threshold: float, dilation_kernel, **sizes: int) -> np.ndarray:
    """The settings checks of :func:`ipbasic_fill` (ValueError); returns ``dilation_kernel`` as a bool footprint.
    ``sizes``: the square kernel sizes by argument name (odd positive ints)."""
    if blur not in ("gaussian", None):
        raise ValueError(f"pointfusion.baselines.{fn}: blur must be 'gaussian' or None, got {blur!r}")
    if not (max_depth > threshold > 0):
        raise ValueError(f"pointfusion.baselines.{fn}: need max_depth > threshold > 0, "
                         f"got max_depth={max_depth!r}, threshold={threshold!r}")
    for name, size in sizes.items():
        if not isinstance(size, int) or size < 1 or size % 2 == 0:
            raise ValueError(f"pointfusion.baselines.{fn}: {name} must be an odd positive int, got {size!r}")
    kernel = np.asarray(dilation_kernel).astype(bool)
    if kernel.ndim != 2 or kernel.shape[0] % 2 == 0 or kernel.shape[1] % 2 == 0 or not kernel.any():
        raise ValueError(f"pointfusion.baselines.{fn}: dilation_kernel must be a 2-D footprint of odd sizes with "
                         f"at least one True, got shape {list(kernel.shape)}")
    return kernel


def _ipbasic_morphology(nd, d: np.ndarray, threshold: float, kernel: np.ndarray, close_size: int, fill_size: int,
                        extrapolate: bool, extrapolate_size: int, fill_holes: bool) -> np.ndarray:
    """The morphological steps of :func:`ipbasic_fill` on the inverted float32 map ``d`` [H, W] (0 = empty), up
    to the blurs: dilate, close, fill, optionally extrapolate upwards and fill the remaining holes."""
    H, W = d.shape
    d = nd.grey_dilation(d, footprint=kernel, mode="constant", cval=0.0)  # values >= 0: cval 0 ignores the outside
    d = nd.grey_erosion(nd.grey_dilation(d, size=close_size, mode="constant", cval=0.0),
                        size=close_size, mode="constant", cval=np.inf)
    empty = d < threshold
    d[empty] = nd.grey_dilation(d, size=fill_size, mode="constant", cval=0.0)[empty]
    if extrapolate:
        top = np.argmax(d > threshold, axis=0)                    # [W] first filled row (0 if none)
        above = np.arange(H)[:, None] < top[None, :]
        d = np.where(above, d[top, np.arange(W)][None, :], d)
        empty = d < threshold
        d[empty] = nd.grey_dilation(d, size=extrapolate_size, mode="constant", cval=0.0)[empty]
    if fill_holes:
        # Before the blurs, so that no empty (0) pixel is blurred into a filled one (IP-Basic's edge residue).
        # Some pixel is filled: closing is extensive and the fills only touch empty pixels, so every sample's
        # pixel keeps its inverted value > threshold.
        empty = d < threshold
        idx = nd.distance_transform_edt(empty, return_distances=False, return_indices=True)
        d = d[idx[0], idx[1]]
    return d


def densify_fill(sparse: ArrayLike, shape: Optional[Sequence[int]] = None, *, sectors: int = 4,
                 power: float = 2.0) -> Optional[ArrayLike]:
    """The dense fill op :func:`pointfusion.ops.densify_uv` (sector-nearest inverse-distance weighting) as a
    baseline: per pixel the nearest sample in each of ``sectors`` angular sectors (samples in a narrow band of
    distances beyond it averaged in, so that the fill is continuous in their positions), weighted by
    distance^-power.

    Args:
        sparse: depth map [H, W] (0 = empty), or points [N, 3] as (u, v, depth) when ``shape`` is given; float,
            numpy or torch (see the module docstring).
        shape: (H, W) of the output for point input; None for a depth map.
        sectors, power: of :func:`pointfusion.ops.densify_uv` (its defaults).

    Returns:
        float32 [H, W] depth (numpy, or torch on the input's device), or None without any usable sample. Samples
        are reproduced exactly (to float32 rounding). Computed in float64 on the CPU.
    """
    from .ops import densify_uv

    uv, depth, (H, W) = _samples("densify_fill", sparse, shape)
    if len(depth) == 0:
        return None
    out = densify_uv(torch.from_numpy(uv)[None], torch.from_numpy(depth)[None], (H, W), sectors=sectors,
                     power=power).depth[0, 0]
    return _as_output(out.numpy(), sparse)


BASELINES: dict[str, Callable[..., Optional[ArrayLike]]] = {
    "nearest": nearest_fill,
    "linear": linear_fill,
    "ipbasic": ipbasic_fill,
    "fill": densify_fill,
}
"""Name -> baseline; each is ``f(sparse, shape=None, **options) -> float32 [H, W] or None`` ("n/a")."""
