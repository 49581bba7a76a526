"""Baselines on hand cases: planes, hulls, 0/1/2 points, collinear points, point input, IP-Basic behaviour."""
from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

pytest.importorskip("scipy")

from pointfusion.baselines import BASELINES, ipbasic_fill, linear_fill, nearest_fill  # noqa: E402

H, W = 12, 16


def _plane(u, v):
    return 2.0 + 0.1 * u + 0.05 * v  # depth affine in (u, v)


def _brute_nearest(uv, depth, H, W):
    v, u = np.mgrid[0:H, 0:W]
    d2 = (u[..., None] - uv[:, 0]) ** 2 + (v[..., None] - uv[:, 1]) ** 2
    return depth[np.argmin(d2, -1)]


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_zero_points_is_n_a(name):
    fill = BASELINES[name]
    assert fill(np.zeros((H, W), np.float32)) is None
    assert fill(np.full((H, W), np.nan, np.float32)) is None
    assert fill(np.zeros((0, 3)), shape=(H, W)) is None
    assert fill(np.array([[100.0, 2.0, 5.0], [3.0, 3.0, -1.0]]), shape=(H, W)) is None  # outside / depth <= 0


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_output_kind_dtype_shape(name):
    sparse = np.zeros((H, W), np.float64)
    sparse[2, 3], sparse[9, 12], sparse[5, 8] = 4.0, 6.0, 5.0
    out = BASELINES[name](sparse)
    assert isinstance(out, np.ndarray) and out.dtype == np.float32 and out.shape == (H, W)
    assert np.isfinite(out).all() and (out > 0).all()
    t = BASELINES[name](torch.from_numpy(sparse))
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32 and t.shape == (H, W)
    np.testing.assert_array_equal(t.numpy(), out)
    np.testing.assert_array_equal(BASELINES[name](torch.from_numpy(sparse).bfloat16()).numpy(), out)


def test_linear_exact_on_a_plane_inside_the_hull():
    # The four corners span the whole image: every pixel is inside the hull.
    sparse = np.zeros((H, W))
    for v, u in [(0, 0), (0, W - 1), (H - 1, 0), (H - 1, W - 1), (5, 7), (8, 3)]:
        sparse[v, u] = _plane(u, v)
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(linear_fill(sparse), _plane(u, v), rtol=1e-6)


def test_linear_nearest_outside_the_hull():
    from scipy.spatial import Delaunay

    uv = np.array([[5.0, 4.0], [10.0, 4.0], [7.0, 8.0], [8.0, 5.0]])  # hull: the first three (a triangle)
    depth = _plane(uv[:, 0], uv[:, 1])
    out = linear_fill(np.column_stack([uv, depth]), shape=(H, W))
    v, u = np.mgrid[0:H, 0:W]
    inside = (Delaunay(uv).find_simplex(np.column_stack([u.ravel(), v.ravel()])) >= 0).reshape(H, W)
    assert 0 < inside.sum() < H * W
    np.testing.assert_allclose(out[inside], _plane(u, v)[inside], rtol=1e-6)
    # Outside: the nearest sample, checked where the nearest is unique (no tie between two samples).
    d2 = np.sort((u[..., None] - uv[:, 0]) ** 2 + (v[..., None] - uv[:, 1]) ** 2, -1)
    unique = ~inside & (d2[..., 0] < d2[..., 1])
    np.testing.assert_array_equal(out[unique], _brute_nearest(uv, depth, H, W)[unique].astype(np.float32))


def test_nearest_fill_matches_brute_force():
    rng = np.random.default_rng(0)
    uv = rng.uniform(-0.5, [W - 0.5, H - 0.5], size=(20, 2))
    depth = rng.uniform(1, 10, 20)
    out = nearest_fill(np.column_stack([uv, depth]), shape=(H, W))
    np.testing.assert_array_equal(out, _brute_nearest(uv, depth, H, W).astype(np.float32))


def test_samples_reproduced_exactly():
    rng = np.random.default_rng(1)
    sparse = np.zeros((H, W), np.float32)
    idx = rng.random((H, W)) < 0.2
    sparse[idx] = rng.uniform(1, 10, idx.sum())
    for fill in (nearest_fill, linear_fill):
        np.testing.assert_array_equal(fill(sparse)[idx], sparse[idx])


def test_one_point_is_constant():
    for fill in (nearest_fill, linear_fill):
        out = fill(np.array([[3.0, 4.0, 7.5]]), shape=(H, W))
        np.testing.assert_array_equal(out, np.full((H, W), 7.5, np.float32))
    out = ipbasic_fill(np.array([[3.0, 4.0, 7.5]]), shape=(H, W))
    assert np.isfinite(out).all() and (out > 0).all()


def test_two_points_is_nearest():
    # 1 x 4 image, samples at columns 0 and 3: the Voronoi halves [1, 1, 5, 5], also for linear_fill.
    sparse = np.array([[1.0, 0.0, 0.0, 5.0]])
    for fill in (nearest_fill, linear_fill):
        np.testing.assert_array_equal(fill(sparse), np.array([[1, 1, 5, 5]], np.float32))


def test_collinear_points_fall_back_to_nearest():
    # All samples on one row (no triangle exists): nearest, not the linear ramp [1, 1.33, 1.67, 2, ...].
    sparse = np.array([[1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 4.0]])
    expected = np.array([[1, 1, 2, 2, 2, 4, 4]], np.float32)
    np.testing.assert_array_equal(nearest_fill(sparse), expected)
    np.testing.assert_array_equal(linear_fill(sparse), expected)
    # Collinear along a diagonal of a 2-D image: the same as nearest_fill, no Qhull error.
    pts = np.array([[1.0, 1.0, 2.0], [3.0, 3.0, 3.0], [5.0, 5.0, 4.0], [7.0, 7.0, 5.0]])
    np.testing.assert_array_equal(linear_fill(pts, shape=(H, W)), nearest_fill(pts, shape=(H, W)))


def test_point_input_matches_map_input_and_resolves_duplicates():
    sparse = np.zeros((H, W))
    sparse[1, 2], sparse[7, 11], sparse[10, 4] = 3.0, 6.0, 9.0
    pts = np.array([[2.0, 1.0, 3.0], [11.0, 7.0, 6.0], [4.0, 10.0, 9.0],
                    [11.0, 7.0, 8.0],          # duplicate position: the nearer 6.0 wins
                    [-3.0, 2.0, 1.0], [2.0, H - 0.5, 1.0], [5.0, 5.0, np.nan]])  # outside / non-finite: dropped
    for fill in BASELINES.values():
        np.testing.assert_array_equal(fill(pts, shape=(H, W)), fill(sparse))
    t = linear_fill(torch.from_numpy(pts), shape=(H, W))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_array_equal(t.numpy(), linear_fill(sparse))


def test_ipbasic_constant_depth_is_exact():
    # Samples every 3 pixels: the diamond dilation covers every pixel, median/Gaussian of a constant is the constant.
    sparse = np.zeros((10, 10), np.float32)
    sparse[::3, ::3] = 10.0
    np.testing.assert_array_equal(ipbasic_fill(sparse), np.full((10, 10), 10.0, np.float32))


def test_ipbasic_nearest_surface_wins_at_an_edge():
    # Dense input, 2 m on columns 0-9 and 20 m on 10-19. Inversion makes the max-dilation spread the NEAR surface
    # 2 px (diamond radius) into the far one; the 5 x 5 median then keeps the near value where it holds >= 3 of
    # the 5 columns of the window: columns 10 and 11 become 2 m, column 12 stays 20 m.
    sparse = np.full((20, 20), 20.0, np.float32)
    sparse[:, :10] = 2.0
    out = ipbasic_fill(sparse, blur=None)
    np.testing.assert_allclose(out[:, :12], 2.0, rtol=1e-6)
    np.testing.assert_allclose(out[:, 12:], 20.0, rtol=1e-6)


def test_ipbasic_extrapolate_and_holes():
    sparse = np.zeros((30, 12), np.float32)
    sparse[20::2, ::2] = 5.0  # samples only in the bottom rows (like KITTI's LiDAR)
    raw = ipbasic_fill(sparse, fill_holes=False)
    assert (raw[:10] == 0).all() and (raw[24:] > 0).all()  # IP-Basic leaves the top empty
    ext = ipbasic_fill(sparse, fill_holes=False, extrapolate=True)
    assert (ext > 0).all()  # the top rows take each column's topmost depth
    dense = ipbasic_fill(sparse)
    assert (dense > 0).all() and np.allclose(dense[:10], 5.0)


def test_ipbasic_thresholds_are_parameters():
    sparse = np.zeros((10, 10), np.float32)
    sparse[::3, ::3] = 250.0  # beyond IP-Basic's KITTI default max_depth = 100
    with pytest.raises(ValueError, match=r"baselines\.ipbasic_fill: sample depths reach 250, not below "
                                         r"max_depth - threshold = 99\.9; pass a larger max_depth"):
        ipbasic_fill(sparse)
    np.testing.assert_allclose(ipbasic_fill(sparse, max_depth=1000.0), 250.0, rtol=1e-6)
    # Millimetre input: scale both thresholds.
    np.testing.assert_allclose(ipbasic_fill(sparse * 1000, max_depth=1e6, threshold=100.0), 250e3, rtol=1e-6)


def test_errors():
    with pytest.raises(ValueError, match=r"baselines\.nearest_fill: sparse must be a depth map \[H, W\]"):
        nearest_fill(np.zeros((1, 4, 4)))
    with pytest.raises(ValueError, match=r"linear_fill: with shape given, sparse must be points \[N, 3\]"):
        linear_fill(np.zeros((4, 2)), shape=(4, 4))
    with pytest.raises(ValueError, match=r"linear_fill: shape must be \(H, W\) with positive ints"):
        linear_fill(np.zeros((4, 3)), shape=(4, 0))
    with pytest.raises(ValueError, match=r"nearest_fill: sparse must be floating-point depth, got uint16.*256"):
        nearest_fill(np.zeros((4, 4), np.uint16))
    with pytest.raises(ValueError, match=r"ipbasic_fill: blur must be 'gaussian' or None, got 'bilateral'"):
        ipbasic_fill(np.ones((4, 4)), blur="bilateral")
    with pytest.raises(ValueError, match=r"ipbasic_fill: fill_size must be an odd positive int, got 4"):
        ipbasic_fill(np.ones((4, 4)), fill_size=4)


def test_missing_scipy_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "scipy", None)
    with pytest.raises(ImportError, match=r"baselines\.nearest_fill needs scipy: pip install scipy"):
        nearest_fill(np.ones((2, 2)))


def test_fill_baseline_is_the_densify_op():
    from pointfusion.baselines import densify_fill
    from pointfusion.ops import densify_uv

    pts = np.array([[2.0, 1.0, 3.0], [11.0, 7.0, 6.0], [4.0, 10.0, 9.0], [7.3, 3.6, 4.0],
                    [11.0, 7.0, 8.0]])             # duplicate position: the nearer 6.0 is kept, as every baseline
    out = densify_fill(pts, shape=(H, W))
    want = densify_uv(torch.from_numpy(pts[:4, :2])[None], torch.from_numpy(pts[:4, 2])[None], (H, W)).depth[0, 0]
    np.testing.assert_array_equal(out, want.numpy().astype(np.float32))
    assert BASELINES["fill"] is densify_fill
    # samples on pixel centres are reproduced; one point is constant; options pass through
    assert out[1, 2] == 3.0 and out[7, 11] == 6.0 and out[10, 4] == 9.0
    np.testing.assert_array_equal(densify_fill(np.array([[3.0, 4.0, 7.5]]), shape=(H, W)),
                                  np.full((H, W), 7.5, np.float32))
    # one sector is the nearest sample, except where another lies within the tie band (docs/ops_densify.md), where
    # the band's samples are averaged
    one = densify_fill(pts, shape=(H, W), sectors=1)
    near = nearest_fill(pts, shape=(H, W))
    yy, xx = np.mgrid[0:H, 0:W]
    d2 = np.sort((xx[..., None] - pts[:4, 0]) ** 2 + (yy[..., None] - pts[:4, 1]) ** 2, axis=-1)
    clear = d2[..., 1] - d2[..., 0] > d2[..., 0] / 16 + 1 / 16 + 1e-9
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(one[clear], near[clear])
