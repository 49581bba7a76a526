"""pointfusion.ops.densify_uv / densify: the shared op tester (tests/op_tester.py: registered kernels, the kernels
against the reference, no gradient, opcheck, compile, CPU/CUDA parity, every error message of the C++ checks and
of the fake kernel), then the reference itself (hand-computed values, ties, edge cases), scipy griddata (nearest:
exact; linear: the fill's RMSE on synthetic frames), the wrapper and the CUDA specifics."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

import pointfusion
from pointfusion import reference
from pointfusion.ops import Densified, densify, densify_uv, project_points
from pointfusion.reference.densify import BAND_DELTA, BAND_TAU

from conftest import CUDA_SKIP
from op_tester import ErrorCase, OpSpec, OpTester, Sample

DENSIFY = torch.ops.pointfusion.densify.default


def _cloud(B, N, H, W, dtype=torch.float32, device="cpu", margin=1.0, seed=0):
    """Random (uv, depth) with some points outside the image (margin) and a few non-finite / non-positive."""
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(B, N, 2, generator=g, dtype=torch.float64) * torch.tensor([W + 2 * margin, H + 2 * margin],
                                                                                dtype=torch.float64) - 0.5 - margin
    z = torch.rand(B, N, generator=g, dtype=torch.float64) * 4 + 0.5
    if N >= 8:
        uv[:, 1, 0] = float("nan")
        z[:, 2] = float("inf")
        z[:, 3] = -1.0
        z[:, 4] = 0.0
    return uv.to(device, dtype), z.to(device, dtype)


# ---- the reference itself: hand-computed values ---------------------------------------------------------------------
def _band(d2, d1):
    """The band weight of the spec, in float64: clamp(1 - (d2 - d1) / (d1 / 16 + 1 / 16), 0, 1)."""
    return min(max(1.0 - (d2 - d1) / (BAND_TAU * d1 + BAND_DELTA), 0.0), 1.0)


def test_reference_hand_computed():
    uv = torch.tensor([[[0.0, 0.0], [4.0, 0.0]]])
    z = torch.tensor([[1.0, 3.0]])
    dense, dist = reference.densify(uv, z, (1, 5), sectors=4)
    # pixel 1: d2 = 1 and 9, w = 1 and 1/9: (1 + 3/9) / (1 + 1/9) = 1.2; pixel 2: equal weights: 2
    torch.testing.assert_close(dense[0, 0, 0], torch.tensor([1.0, 1.2, 2.0, 2.8, 3.0]))
    assert torch.equal(dist[0, 0, 0], torch.tensor([0.0, 1.0, 2.0, 1.0, 0.0]))
    dense1, _ = reference.densify(uv, z, (1, 5), sectors=1)  # nearest point only; pixel 2 ties: their mean
    assert torch.equal(dense1[0, 0, 0], torch.tensor([1.0, 1.0, 2.0, 3.0, 3.0]))
    # power 0: the mean of the sector depths. The sectors are taken around q + (2^-6, 2^-7), so a point on the
    # pixel's row counts as above it (sy < 0) and one on its column (or centre) as left of it: at pixel 4 both points
    # lie in the above-left quadrant (the nearest, on the centre, is alone in its band: 3), elsewhere on either side
    dense0, _ = reference.densify(uv, z, (1, 5), sectors=4, power=0.0)
    torch.testing.assert_close(dense0[0, 0, 0], torch.tensor([2.0, 2.0, 2.0, 2.0, 3.0]))


def test_reference_band_blend_hand_computed():
    # pixel (0, 0) of an 8 x 8 grid; (3, 4) and (4, 3) both lie in quadrant 0 (sx, sy > 0), at d2 = 25: their mean
    z = torch.tensor([[1.0, 3.0]], dtype=torch.float64)
    tie = torch.tensor([[[3.0, 4.0], [4.0, 3.0]]], dtype=torch.float64)
    for sectors in (1, 4, 8):  # 8: (3, 4) in octant 1, (4, 3) in octant 0, equal weights: the mean too
        assert float(reference.densify(tie, z, (8, 8), sectors=sectors)[0][0, 0, 0, 0]) == 2.0
    # a near tie: d2 = 25 and 25.61 blend with g = 1 - 0.61 / (25 / 16 + 1 / 16)
    near = torch.tensor([[[3.0, 4.0], [4.0, 3.1]]], dtype=torch.float64)
    g = _band(16 + 3.1 ** 2, 25.0)
    assert 0.6 < g < 0.65
    for sectors in (1, 4):
        got = float(reference.densify(near, z, (8, 8), sectors=sectors)[0][0, 0, 0, 0])
        assert got == pytest.approx((1.0 + 3.0 * g) / (1.0 + g), rel=1e-14)
    # outside the band (d2 - d1 >= width): the nearest alone
    far = torch.tensor([[[3.0, 4.0], [4.0, 3.5]]], dtype=torch.float64)
    assert _band(16 + 3.5 ** 2, 25.0) == 0.0
    assert float(reference.densify(far, z, (8, 8), sectors=4)[0][0, 0, 0, 0]) == 1.0
    # three points at d2 = 50 in quadrant 0: their mean; in octants (1, 7), (5, 5) share octant 1, (7, 1) is in 0
    three = torch.tensor([[[1.0, 7.0], [5.0, 5.0], [7.0, 1.0]]], dtype=torch.float64)
    z3 = torch.tensor([[1.0, 2.0, 6.0]], dtype=torch.float64)
    assert float(reference.densify(three, z3, (8, 8), sectors=4)[0][0, 0, 0, 0]) == 3.0
    assert float(reference.densify(three, z3, (8, 8), sectors=8)[0][0, 0, 0, 0]) == 3.75


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=[pytest.mark.cuda, CUDA_SKIP])])
def test_hand_computed_and_ties(device):
    uv = torch.tensor([[[0.0, 0.0], [4.0, 0.0]]], device=device)
    z = torch.tensor([[1.0, 3.0]], device=device)
    out = densify_uv(uv, z, (1, 5))
    torch.testing.assert_close(out.depth[0, 0, 0].cpu(), torch.tensor([1.0, 1.2, 2.0, 2.8, 3.0]))
    assert torch.equal(out.distance[0, 0, 0].cpu(), torch.tensor([0.0, 1.0, 2.0, 1.0, 0.0]))
    # an exact tie is blended symmetrically: the mean, in either order of the points
    assert torch.equal(densify_uv(uv, z, (1, 5), sectors=1).depth[0, 0, 0].cpu(), torch.tensor([1., 1, 2, 3, 3]))
    assert torch.equal(densify_uv(uv.flip(1), z.flip(1), (1, 5), sectors=1).depth[0, 0, 0].cpu(),
                       torch.tensor([1., 1, 2, 3, 3]))
    # duplicates (same position, different depth): their mean in every sector
    uvd = torch.tensor([[[2.0, 1.0], [2.0, 1.0], [2.0, 1.0]]], device=device)
    zd = torch.tensor([[5.0, 1.0, 6.0]], device=device)
    for sectors in (1, 4, 8):
        assert torch.equal(densify_uv(uvd, zd, (3, 5), sectors=sectors).depth.cpu(), torch.full((1, 1, 3, 5), 4.0))
    # equidistant points in one sector: (0, 1) and (1, 0) are at (-1, 0) and (0, -1) of pixel (1, 1), both in the
    # quadrant sx < 0, sy < 0 of its sector origin (1 + 2^-6, 1 + 2^-7): the mean, in either order
    uvs = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]], device=device)
    zs = torch.tensor([[2.0, 4.0]], device=device)
    for a, b in ((uvs, zs), (uvs.flip(1), zs.flip(1))):
        assert float(densify_uv(a, b, (2, 2), sectors=4).depth[0, 0, 1, 1]) == 3.0
    # three equidistant points (d2 = 50) in one quadrant: the band sums over all of them
    three = torch.tensor([[[1.0, 7.0], [5.0, 5.0], [7.0, 1.0]]], device=device)
    z3 = torch.tensor([[1.0, 2.0, 6.0]], device=device)
    for perm in ([0, 1, 2], [2, 0, 1], [1, 2, 0]):
        p = torch.tensor(perm, device=device)
        for sectors, want in ((1, 3.0), (4, 3.0), (8, 3.75)):
            assert float(densify_uv(three[:, p], z3[:, p], (8, 8), sectors=sectors).depth[0, 0, 0, 0]) == want


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=[pytest.mark.cuda, CUDA_SKIP])])
def test_points_on_pixel_centres_are_reproduced(device):
    # sparse (30 of 117 pixels) and dense (every other pixel a point: neighbours 1 px away, exact distance ties all
    # around): a point's pixel gets its depth, whatever the sector origin's shift and the band do elsewhere
    H, W = 9, 13
    g = torch.Generator().manual_seed(1)
    for n in (30, 60):
        pix = torch.randperm(H * W, generator=g)[:n]
        uv = torch.stack([pix % W, pix // W], -1).double()[None].to(device)
        z = (torch.rand(1, n, generator=g, dtype=torch.float64) * 5 + 0.5).to(device)
        for dtype in (torch.float32, torch.float64):
            for sectors in (1, 4, 8):
                out = densify_uv(uv.to(dtype), z.to(dtype), (H, W), sectors=sectors)
                got = out.depth.view(-1)[pix.to(device)].cpu()
                torch.testing.assert_close(got, z[0].cpu().to(dtype), rtol=1e-6, atol=0)
                assert torch.equal(out.distance.view(-1)[pix.to(device)].cpu(), torch.zeros(n, dtype=dtype))


# ---- kernels vs reference (beyond the tester's samples) ---------------------------------------------------------
def test_densify_matches_reference_structured(device):
    # patterns that stress the grid search: integer (pixel-centre) coordinates with many ties, points on cell and
    # pixel edges (x.5), all points in one corner (empty sectors, long searches), LiDAR-like rows, many points
    H, W = 24, 31
    g = torch.Generator().manual_seed(3)
    corner = torch.rand(1, 40, 2, generator=g) * torch.tensor([4.0, 3.0]) + torch.tensor([25.0, 19.0])
    rows = torch.stack([torch.arange(60.0) / 2, torch.full((60,), 20.0)], -1)
    rows = torch.cat([rows, rows + torch.tensor([0.25, -3.0])])[None]
    grid_pts = torch.stack(torch.meshgrid(torch.arange(0.0, W, 3), torch.arange(0.0, H, 3), indexing="xy"), -1)
    halves = torch.randint(0, 2 * W, (1, 80, 2), generator=g) / 2.0 - 0.5
    halves[..., 1] = halves[..., 1].clamp(max=H - 1.0)
    dense_pts = torch.rand(1, 3000, 2, generator=g) * torch.tensor([W, H]) - 0.5
    for uv in (corner, rows, grid_pts.reshape(1, -1, 2), halves, dense_pts):
        z = torch.rand(uv.shape[:2], generator=g) + 1.0
        for sectors in (1, 4, 8):
            _assert_matches_reference(uv.to(device), z.to(device), H, W, sectors=sectors)


def _degenerate_clouds(H, W, g):
    """Point sets on which the old rules were discontinuous: points on the integer pixel grid (exact distance ties,
    points on the quadrant axes and octant diagonals of many pixels), Pythagorean ties around one pixel (up to four
    points at one distance in one quadrant: the band sums of pass 2), half-integer points, duplicates, and the same
    with float noise of 1e-5 px. Depths with edges (1 to 5)."""
    grid = torch.randperm(H * W, generator=g)[: H * W // 3]
    grid = torch.stack([grid % W, grid // W], -1).double()
    cx, cy = W // 2, H // 2
    offs = [(a * sa, b * sb) for a, b in [(1, 0), (0, 1), (1, 1), (2, 2), (3, 4), (4, 3), (0, 5), (5, 0), (1, 7),
                                         (5, 5), (7, 1), (1, 8), (4, 7), (7, 4), (8, 1), (3, 3)]
            for sa in (1, -1) for sb in (1, -1)]
    ties = torch.tensor([(cx + a, cy + b) for a, b in offs if 0 <= cx + a < W and 0 <= cy + b < H], dtype=torch.float64)
    halves = torch.randint(0, 2 * W, (60, 2), generator=g).double() / 2 - 0.5
    halves[:, 1] = halves[:, 1].clamp(-0.5, H - 1.0)
    dup = grid[:20].repeat(3, 1)
    clouds = [grid, ties, halves, torch.cat([grid, dup]), grid + torch.randn(grid.shape, generator=g,
                                                                              dtype=torch.float64) * 1e-5]
    for uv in clouds:
        z = torch.where(torch.rand(len(uv), generator=g) < 0.5, 1.0, 4.0).double() \
            + torch.rand(len(uv), generator=g, dtype=torch.float64)
        yield uv[None], z[None]


def test_densify_matches_reference_degenerate(device):
    # grid-aligned points, exact ties and points on (the old) sector boundaries: the kernel's search (pass 1's two
    # nearest, pass 2's band sums) gives the reference's values; every sectors, power 0 and 2, float32 and float64
    H, W = 21, 27
    g = torch.Generator().manual_seed(12)
    for uv, z in _degenerate_clouds(H, W, g):
        for dtype in (torch.float32, torch.float64):
            for sectors in (1, 4, 8):
                for power in (2.0, 0.0):
                    _assert_matches_reference(uv.to(device, dtype), z.to(device, dtype), H, W, sectors=sectors,
                                              power=power)


def test_densify_empty_inputs(device):
    # N = 0, every point invalid, lengths 0: dense 0, distance inf; B = 0: empty outputs
    for uv, z, L in [(torch.zeros(2, 0, 2), torch.zeros(2, 0), None),
                     (torch.full((1, 3, 2), float("nan")), torch.ones(1, 3), None),
                     (torch.rand(2, 4, 2), torch.ones(2, 4), torch.tensor([0, 0]))]:
        out = densify_uv(uv.to(device), z.to(device), (3, 4), lengths=None if L is None else L.to(device))
        assert torch.equal(out.depth.cpu(), torch.zeros(uv.shape[0], 1, 3, 4))
        assert torch.equal(out.distance.cpu(), torch.full((uv.shape[0], 1, 3, 4), float("inf")))
    out = densify_uv(torch.zeros(0, 5, 2, device=device), torch.zeros(0, 5, device=device), (3, 4))
    assert out.depth.shape == (0, 1, 3, 4) and out.distance.shape == (0, 1, 3, 4)
    # one cloud empty, the other not: independent
    uv, z = _cloud(2, 30, 8, 9, device=device)
    out = densify_uv(uv, z, (8, 9), lengths=torch.tensor([30, 0], device=device))
    assert torch.equal(out.depth[1].cpu(), torch.zeros(1, 8, 9)) and (out.depth[0] > 0).all()
    torch.testing.assert_close(out.depth[0], densify_uv(uv[:1], z[:1], (8, 9)).depth[0])


def test_densify_validity_rule():
    # the pixel area is [-0.5, W - 0.5) x [-0.5, H - 0.5): -0.5 is in, W - 0.5 is out
    z = torch.tensor([[2.0]])
    for u, v, inside in [(-0.5, 0.0, True), (3.5, 0.0, False), (3.4999, 2.4999, True), (0.0, -0.5001, False),
                         (0.0, 2.5, False), (1.0, float("inf"), False)]:
        out = densify_uv(torch.tensor([[[u, v]]]), z, (3, 4))
        assert bool(out.distance.isfinite().all()) == inside, (u, v)
    assert densify_uv(torch.tensor([[[1.0, 1.0]]]), torch.tensor([[-2.0]]), (3, 4)).distance.isinf().all()


def test_densify_half_types_and_autocast():
    uv, z = _cloud(2, 50, 10, 12, seed=5)
    ref = densify_uv(uv, z, (10, 12))
    for dtype in (torch.float16, torch.bfloat16):
        out = densify_uv(uv.to(dtype), z.to(dtype), (10, 12))
        assert out.depth.dtype == dtype and out.distance.dtype == dtype
        want = densify_uv(uv.to(dtype).float(), z.to(dtype).float(), (10, 12))  # computed in float32
        assert torch.equal(out.depth, want.depth.to(dtype)) and torch.equal(out.distance, want.distance.to(dtype))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = densify_uv(uv, z, (10, 12))
    assert out.depth.dtype == torch.float32 and torch.equal(out.depth, ref.depth)


def test_densify_points_matches_projection():
    B, N, H, W = 2, 300, 20, 26
    g = torch.Generator().manual_seed(2)
    pts = torch.randn(B, N, 3, generator=g) * torch.tensor([1.0, 0.8, 0.5]) + torch.tensor([0.0, 0.0, 3.0])
    pts[0, :20, 2] = -1.0                                  # behind the camera: ignored
    K = torch.tensor([[20.0, 0, 12.5], [0, 20.0, 9.5], [0, 0, 1]])
    L = torch.tensor([300, 120])
    out = densify(pts, K, (H, W), lengths=L, sectors=8, power=1.5)
    proj = project_points(pts, K, (H, W), lengths=L)
    want = densify_uv(proj.uv, proj.depth, (H, W), lengths=L, sectors=8, power=1.5)
    assert torch.equal(out.depth, want.depth) and torch.equal(out.distance, want.distance)
    assert torch.equal(densify(pts, K.expand(B, 3, 3), (H, W), lengths=L, sectors=8, power=1.5).depth, out.depth)
    assert densify(pts.double(), K.double(), (H, W)).depth.dtype == torch.float64
    assert densify(pts.half(), K, (H, W)).depth.dtype == torch.float16


def test_use_reference_switch():
    uv, z = _cloud(1, 30, 7, 9)
    pointfusion.set_use_reference(True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = densify_uv(uv, z, (7, 9))
    finally:
        pointfusion.set_use_reference(False)
    torch.testing.assert_close(ref.depth, densify_uv(uv, z, (7, 9)).depth)


# ---- scipy griddata --------------------------------------------------------------------------------------------------
def test_one_sector_is_griddata_nearest():
    # one sector: the nearest point, except where another point lies in its band (then a blend): wherever scipy's
    # second nearest is clearly outside the band, the fill is griddata's nearest exactly, elsewhere the reference
    scipy_interp = pytest.importorskip("scipy.interpolate")
    scipy_spatial = pytest.importorskip("scipy.spatial")
    H, W = 30, 41
    g = torch.Generator().manual_seed(4)
    uv = torch.rand(1, 120, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H]) - 0.5
    z = torch.rand(1, 120, generator=g, dtype=torch.float64) + 1
    out = densify_uv(uv, z, (H, W), sectors=1)
    vv, uu = np.mgrid[0:H, 0:W]
    want = scipy_interp.griddata(uv[0].numpy(), z[0].numpy(), (uu, vv), method="nearest")
    dd, _ = scipy_spatial.cKDTree(uv[0].numpy()).query(np.stack([uu.ravel(), vv.ravel()], 1), k=2)
    d1, d2 = dd[:, 0] ** 2, dd[:, 1] ** 2
    alone = ((d2 - d1) > (BAND_TAU * d1 + BAND_DELTA) * (1 + 1e-9)).reshape(H, W)   # random positions: no ties
    assert alone.mean() > 0.8
    np.testing.assert_array_equal(out.depth[0, 0].numpy()[alone], want[alone])
    _assert_matches_reference(uv, z, H, W, sectors=1)


def test_rmse_within_10_percent_of_linear_on_synthetic_frames():
    # the accuracy goal: uniform points on synthetic frames, RMSE over every valid pixel of the frames
    pytest.importorskip("scipy")
    from pointfusion.baselines import densify_fill, linear_fill
    from pointfusion.evaluate import _uvz
    from pointfusion.training.config import DataConfig
    from pointfusion.training.data import SyntheticFrames, draw_points

    frames = SyntheticFrames(DataConfig(kind="indoor", image_size=(114, 152), shadows=False), split="test", num=4)
    for n in (200, 500):
        se_fill = se_lin = count = 0.0
        for i in range(len(frames)):
            f = frames[i]
            uvz = _uvz(draw_points("uniform", f, n, torch.Generator().manual_seed(100 + i)), f["intrinsics"])
            gt = f["depth"][0].numpy()
            m = gt > 0
            fill, lin = densify_fill(uvz, shape=gt.shape), linear_fill(uvz, shape=gt.shape)
            se_fill += float(((fill - gt)[m] ** 2).sum())
            se_lin += float(((lin - gt)[m] ** 2).sum())
            count += float(m.sum())
        ratio = math.sqrt(se_fill / count) / math.sqrt(se_lin / count)
        print(f"{n} points: fill RMSE / linear RMSE = {ratio:.3f}")
        assert ratio <= 1.10, (n, ratio)


# ---- errors ----------------------------------------------------------------------------------------------------------
def _uz(B=1, N=5):
    return torch.rand(B, N, 2), torch.rand(B, N) + 1


DENSIFY_ERRORS = [  # the raw op's arguments (uv, depth, lengths, H, W, sectors, power), the error, its message
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5), None, 4, 4, 4, 2.0), RuntimeError,
              r"uv must be \[B, N, 2\], got \[1, 5, 3\]"),
    ErrorCase(lambda: (torch.rand(5, 2), torch.rand(1, 5), None, 4, 4, 4, 2.0), RuntimeError,
              r"uv must be \[B, N, 2\]"),
    ErrorCase(lambda: (torch.zeros(1, 5, 2, dtype=torch.int64), torch.rand(1, 5), None, 4, 4, 4, 2.0), RuntimeError,
              "uv must be float16, bfloat16, float32 or float64, got (Long|torch.int64)"),
    ErrorCase(lambda: (_uz()[0], torch.rand(1, 4), None, 4, 4, 4, 2.0), RuntimeError,
              r"depth must be \[B, N\] = \[1, 5\] like uv, got \[1, 4\]"),
    ErrorCase(lambda: (_uz()[0], torch.rand(1, 5).double(), None, 4, 4, 4, 2.0), RuntimeError,
              "uv and depth must have the same dtype, got (Float|torch.float32) and (Double|torch.float64)"),
    ErrorCase(lambda: (*_uz(), torch.tensor([5], dtype=torch.int32), 4, 4, 4, 2.0), RuntimeError,
              "lengths must be int64, got (Int|torch.int32)"),
    ErrorCase(lambda: (*_uz(), torch.tensor([5, 5]), 4, 4, 4, 2.0), RuntimeError,
              r"lengths must be \[B\] = \[1\], got \[2\]"),
    ErrorCase(lambda: (*_uz(), None, 0, 4, 4, 2.0), ValueError, r"image_size \(H, W\) must be positive, got \(0, 4\)"),
    ErrorCase(lambda: (*_uz(), None, 4, -1, 4, 2.0), ValueError,
              r"image_size \(H, W\) must be positive, got \(4, -1\)"),
    ErrorCase(lambda: (*_uz(), None, 4, 4, 3, 2.0), ValueError, "sectors must be 1, 4 or 8, got 3"),
    ErrorCase(lambda: (*_uz(), None, 4, 4, 4, -1.0), ValueError, "power must be a finite number >= 0, got -1"),
    ErrorCase(lambda: (*_uz(), None, 4, 4, 4, float("nan")), ValueError,
              "power must be a finite number >= 0, got nan"),
    ErrorCase(lambda: (*_uz(), torch.tensor([6]), 4, 4, 4, 2.0), ValueError,
              r"lengths must lie in \[0, N\] = \[0, 5\], got values in \[6, 6\]", reads_values=True),
    ErrorCase(lambda: (*_uz(), torch.tensor([-1]), 4, 4, 4, 2.0), ValueError,
              r"lengths must lie in \[0, N\] = \[0, 5\], got values in \[-1, -1\]", reads_values=True),
]


def test_densify_wrapper_errors():
    uv, z = _uz()
    with pytest.raises(ValueError, match=r"pointfusion::densify: image_size must be \(H, W\), got 5"):
        densify_uv(uv, z, 5)
    with pytest.raises(ValueError, match="pointfusion::densify: sectors must be 1, 4 or 8, got 4.0"):
        densify_uv(uv, z, (4, 4), sectors=4.0)
    with pytest.raises(ValueError, match="pointfusion::densify: power must be a finite number >= 0, got '2'"):
        densify_uv(uv, z, (4, 4), power="2")
    with pytest.raises(ValueError, match=r"pointfusion::densify: points must be a \[B, N, 3\] tensor, got \[1, 5, 2\]"):
        densify(uv, torch.eye(3), (4, 4))
    with pytest.raises(ValueError, match="pointfusion::project_points: intrinsics must be invertible"):
        densify(torch.rand(1, 5, 3), torch.zeros(3, 3), (4, 4))


# ---- the shared op tester (tests/op_tester.py) ---------------------------------------------------------------
def _samples(device, dtype, sectors):
    # every power on clouds of every shape (1 x 1 images, single rows and columns, points outside the image,
    # non-finite and non-positive points), and random lengths
    cases = [(2, 60, 17, 23), (1, 5, 1, 1), (1, 7, 1, 19), (2, 9, 21, 1), (3, 200, 12, 40), (1, 1, 6, 6)]
    for k, (B, N, H, W) in enumerate(cases):
        uv, z = _cloud(B, N, H, W, dtype, device, seed=k)
        lengths = torch.randint(0, N + 1, (B,), generator=torch.Generator().manual_seed(k)).to(device)
        for power in (2.0, 1.0, 0.0, 3.5, 12.0):
            yield Sample((uv, z, (H, W)), dict(lengths=None, sectors=sectors, power=power))
        yield Sample((uv, z, (H, W)), dict(lengths=lengths, sectors=sectors, power=2.0))


def _compare(out, ref, sample):
    uv, (H, W) = sample.args[0], sample.args[2]
    B = uv.shape[0]
    assert isinstance(out, Densified)
    assert out.depth.shape == (B, 1, H, W) and out.distance.shape == (B, 1, H, W)
    assert out.depth.dtype == uv.dtype and out.distance.dtype == uv.dtype
    tol = 1e-12 if uv.dtype == torch.float64 else 2e-6
    # the distance is that of the same nearest point: correctly rounded in both (at most an ulp apart on CUDA)
    torch.testing.assert_close(out.distance.cpu(), ref[1], rtol=tol, atol=0)
    torch.testing.assert_close(out.depth.cpu(), ref[0], rtol=tol * 5, atol=tol)


def _assert_matches_reference(uv, z, H, W, lengths=None, sectors=4, power=2.0):
    s = Sample((uv, z, (H, W)), dict(lengths=lengths, sectors=sectors, power=power))
    cpu = s.to("cpu")
    _compare(densify_uv(*s.args, **s.kwargs), reference.densify(*cpu.args, **cpu.kwargs), s)


def _parity_samples(dtype):
    # the same grid and search on both backends: the same point per sector, so identical distances and (up to the
    # rounding of pow and of the weighted sum) identical depths, at every size and point count
    for k, (B, N, H, W) in enumerate([(1, 500, 228, 304), (32, 200, 57, 76), (2, 20000, 114, 152),
                                      (1, 100000, 228, 304), (3, 7, 1, 1), (2, 50, 15, 19), (4, 0, 5, 6)]):
        uv, z = _cloud(B, N, H, W, dtype, seed=k)
        L = torch.randint(0, N + 1, (B,), generator=torch.Generator().manual_seed(k))
        for sectors in (1, 4, 8):
            for lengths in (None, L):
                yield Sample((uv, z, (H, W)), dict(lengths=lengths, sectors=sectors))
        yield Sample((uv, z, (H, W)), dict(power=3.0))


def _parity_compare(gpu, cpu, sample):
    if "power" in sample.kwargs:  # pow rounds differently on the two backends
        torch.testing.assert_close(gpu.depth.cpu(), cpu.depth, rtol=1e-5, atol=1e-6)
        return
    assert torch.equal(gpu.distance.cpu(), cpu.distance)
    tol = 1e-12 if cpu.depth.dtype == torch.float64 else 2e-6
    torch.testing.assert_close(gpu.depth.cpu(), cpu.depth, rtol=tol, atol=tol)


def _opcheck_samples(device):
    uv, z = _cloud(2, 40, 9, 11, device=device)
    L = torch.tensor([40, 17], device=device)
    return [(uv, z, L, 9, 11, 4, 2.0), (uv, z, None, 9, 11, 8, 1.0), (uv.double(), z.double(), None, 3, 5, 1, 2.0)]


def _compile_case(device):
    uv, z = _cloud(2, 40, 9, 11, device=device)
    K = torch.tensor([[10.0, 0, 5], [0, 10.0, 4], [0, 0, 1]], device=device)
    pts = torch.randn(2, 50, 3, device=device) * 0.3 + torch.tensor([0.0, 0.0, 2.0], device=device)

    def fn(uv, z, pts):
        a = densify_uv(uv, z, (9, 11), sectors=8)
        b = densify(pts, K, (9, 11))
        return a.depth, a.distance, b.depth

    uv2, z2 = _cloud(3, 25, 9, 11, device=device, seed=9)
    return fn, [(uv, z, pts), (uv2, z2, pts[:1, :30])]


def _no_grad_samples(device):
    uv, z = _cloud(1, 20, 6, 7, device=device)
    return [Sample((uv, z, (6, 7)))]


class TestDensifyOp(OpTester):
    spec = OpSpec(
        name="densify", call=densify_uv, reference=reference.densify, samples=_samples, compare=_compare,
        variants=[dict(sectors=1), dict(sectors=4), dict(sectors=8)],
        grad_samples=_no_grad_samples,  # densify has no gradient: the tester checks that no output requires grad
        opcheck_samples=_opcheck_samples, compile=_compile_case,
        parity_samples=_parity_samples, parity_compare=_parity_compare,
        errors=DENSIFY_ERRORS,
        error_call=lambda uv, z, L, H, W, sectors, power: densify_uv(uv, z, (H, W), lengths=L, sectors=sectors,
                                                                     power=power))


# ---- CUDA ------------------------------------------------------------------------------------------------------------
@CUDA_SKIP
@pytest.mark.cuda
def test_densify_cuda_errors_validation_and_determinism():
    uv, z = _cloud(1, 30, 6, 8, device="cuda")
    with pytest.raises(RuntimeError, match="pointfusion::densify: uv and depth must be on the same device"):
        DENSIFY(uv, z.cpu(), None, 6, 8, 4, 2.0)
    with pytest.raises(RuntimeError, match="pointfusion::densify: lengths must be on cuda"):
        DENSIFY(uv, z, torch.tensor([30]), 6, 8, 4, 2.0)
    with pytest.raises(ValueError, match=r"pointfusion::densify: lengths must lie in \[0, N\] = \[0, 30\]"):
        densify_uv(uv, z, (6, 8), lengths=torch.tensor([31], device="cuda"))
    with pointfusion.value_checks(False):  # unchecked lengths are clamped to [0, N], never out of bounds
        out = densify_uv(uv, z, (6, 8), lengths=torch.tensor([99], device="cuda"))
        assert torch.equal(out.distance.cpu(), densify_uv(uv.cpu(), z.cpu(), (6, 8)).distance)
        out = densify_uv(uv, z, (6, 8), lengths=torch.tensor([-3], device="cuda"))
        assert out.distance.isinf().all()
    a, b = densify_uv(uv, z, (6, 8)), densify_uv(uv, z, (6, 8))
    assert torch.equal(a.depth, b.depth) and torch.equal(a.distance, b.distance)
    with torch.autocast("cuda", dtype=torch.bfloat16):
        assert densify_uv(uv, z, (6, 8)).depth.dtype == torch.float32


@CUDA_SKIP
@pytest.mark.cuda
def test_densify_cuda_graph_capture():
    uv, z = _cloud(2, 500, 57, 76, device="cuda")
    L = torch.tensor([500, 300], device="cuda")
    want = densify_uv(uv, z, (57, 76), lengths=L)
    torch.cuda.synchronize()
    graph = torch.cuda.CUDAGraph()
    with pointfusion.value_checks(False), torch.cuda.graph(graph):   # no host sync inside the op
        out = densify_uv(uv, z, (57, 76), lengths=L)
    graph.replay()
    torch.cuda.synchronize()
    assert torch.equal(out.depth, want.depth) and torch.equal(out.distance, want.distance)
