"""pointfusion.ops.project_points / scale_intrinsics / sparse_depth: reference, pixel convention, gradients,
opcheck, compile, modules, parity, and the real-data check on a KITTI frame. Errors, registration and the value
checks: test_projection_errors.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import pointfusion
from pointfusion import reference
from pointfusion.ops import project_points, scale_intrinsics, sparse_depth

from conftest import CUDA_SKIP
from samples import REAL_FRAMES, camera, rigid, sample_inputs_project_points, sample_inputs_sparse_depth, scene_points

PROJECT = torch.ops.pointfusion.project_points.default
SPARSE = torch.ops.pointfusion.sparse_depth.default
ROOT = Path(__file__).resolve().parents[1]


def _project(p, K, E, L, H, W):
    return project_points(p, K, (H, W), lengths=L, extrinsics=E)


# ---- project_points ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_project_points_matches_reference(device, dtype):
    # same products and sums in the same order as the reference: identical bits, so identical pixels
    for p, K, E, L, H, W in sample_inputs_project_points(device, dtype):
        pix, uv, depth = _project(p, K, E, L, H, W)
        ref = reference.project_points(p, K, (H, W), lengths=L, extrinsics=E)
        B, N = p.shape[:2]
        assert pix.shape == (B, N) and uv.shape == (B, N, 2) and depth.shape == (B, N)
        assert pix.dtype == torch.int64 and uv.dtype == dtype and depth.dtype == dtype
        assert torch.equal(pix, ref[0])
        assert torch.equal(uv, ref[1]) and torch.equal(depth, ref[2])


def test_project_points_pixel_convention():
    # pixel centres at integer coordinates: (u, v) lands in (floor(u + 0.5), floor(v + 0.5))
    K = torch.eye(3, dtype=torch.float64)
    uv = torch.tensor([[0.0, 0.0], [0.4999, 0.0], [0.5, 0.0], [-0.5, -0.5], [-0.5001, 0.0], [3.4999, 1.5],
                       [3.5, 0.0], [2.0, 2.4999], [0.0, 2.5]], dtype=torch.float64)
    pts = torch.cat([uv, torch.ones(9, 1, dtype=torch.float64)], 1).unsqueeze(0) * 2.0  # z = 2, u = x / z
    pix, got_uv, depth = project_points(pts, K, (3, 4))
    assert torch.equal(got_uv[0], uv) and torch.equal(depth[0], torch.full((9,), 2.0, dtype=torch.float64))
    #                       (0,0) (0,0) (1,0) (0,0) out  (3,2)    out  (2,2)    out
    assert pix[0].tolist() == [0, 0, 1, 0, -1, 2 * 4 + 3, -1, 2 * 4 + 2, -1]


def test_project_points_invalid_points():
    K = camera(8, 8, dtype=torch.float64)
    pts = torch.tensor([[[0.0, 0.0, 2.0], [float("nan"), 0, 2], [0, float("inf"), 2], [0, 0, -3.0], [0, 0, 0.0],
                         [100.0, 0, 1], [0.1, 0.1, 1.0]]], dtype=torch.float64)
    pix, uv, depth = project_points(pts, K, (8, 8), lengths=torch.tensor([6]))
    assert pix[0].tolist()[:6] == [4 * 8 + 4, -1, -1, -1, -1, -1]
    assert pix[0, 6] == -1                                   # padding (beyond lengths)
    assert (uv[0, 1:3] == 0).all() and (depth[0, 1:3] == 0).all() and (uv[0, 6] == 0).all() and depth[0, 6] == 0
    assert depth[0, 3] == -3.0 and torch.isfinite(uv[0, 3]).all()  # behind the camera: projected, not placed
    assert depth[0, 5] == 1.0 and uv[0, 5, 0] > 8                   # outside the grid: projected, not placed


def test_project_points_broadcast_and_extrinsics_equivalence():
    g = torch.Generator().manual_seed(5)
    pts = scene_points(3, 100, dtype=torch.float64, generator=g)
    K = camera(30, 40, dtype=torch.float64)
    E = rigid(dtype=torch.float64, generator=g)
    one = project_points(pts, K, (30, 40), extrinsics=E)
    many = project_points(pts, K.expand(3, 3, 3), (30, 40), extrinsics=E.expand(3, 4, 4).contiguous())
    assert all(torch.equal(a, b) for a, b in zip(one, many))
    # extrinsics == transforming the points first (same maths, other rounding order)
    cam = pts @ E[:3, :3].T + E[:3, 3]
    direct = project_points(cam, K, (30, 40))
    torch.testing.assert_close(one.uv, direct.uv)
    torch.testing.assert_close(one.depth, direct.depth)
    assert (one.pix != direct.pix).float().mean() < 0.01


def test_project_points_gradcheck():
    g = torch.Generator().manual_seed(3)
    kw = dict(dtype=torch.float64, generator=g)
    cases = [(scene_points(2, 6, **kw), camera(5, 7, **kw), None, torch.tensor([6, 3])),
             (scene_points(2, 5, **kw), camera(5, 7, B=2, skew=0.3, **kw), rigid(2, **kw), None),
             (scene_points(1, 5, **kw), camera(5, 7, **kw), rigid(**kw), torch.tensor([4]))]
    for p, K, E, L in cases:
        inputs = tuple(t.requires_grad_() for t in (p, K, E) if t is not None)

        def f(*args):
            out = project_points(args[0], args[1], (5, 7), lengths=L, extrinsics=args[2] if E is not None else None)
            return out.uv, out.depth

        assert torch.autograd.gradcheck(f, inputs)
    assert torch.autograd.gradgradcheck(f, inputs)


def test_project_points_grad_matches_reference():
    for p, K, E, L, H, W in sample_inputs_project_points("cpu", torch.float32, requires_grad=True):
        if p.numel() == 0:
            continue
        inputs = tuple(t for t in (p, K, E) if t is not None)
        w_uv, w_d = torch.rand(p.shape[:2] + (2,)), torch.rand(p.shape[:2])
        _, uv, depth = _project(p, K, E, L, H, W)
        got = torch.autograd.grad((uv * w_uv).sum() + (depth * w_d).sum(), inputs)
        _, ruv, rdepth = reference.project_points(p, K, (H, W), lengths=L, extrinsics=E)
        want = torch.autograd.grad((ruv * w_uv).sum() + (rdepth * w_d).sum(), inputs)
        for a, b in zip(got, want):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("requires_grad", [False, True])
def test_project_points_opcheck(device, requires_grad):
    for p, K, E, L, H, W in sample_inputs_project_points(device, torch.float32, requires_grad=requires_grad)[:5]:
        torch.library.opcheck(PROJECT, (p, K, E, L, H, W))


def test_project_points_autocast_runs_float32():
    p, K = scene_points(1, 20), camera(8, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        _, uv, depth = project_points(p.bfloat16(), K.bfloat16(), (8, 8))
    assert uv.dtype == depth.dtype == torch.float32


def test_project_points_deterministic(device):
    p, K, E, L, H, W = sample_inputs_project_points(device)[2]
    a, b = _project(p, K, E, L, H, W), _project(p, K, E, L, H, W)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


# ---- scale_intrinsics --------------------------------------------------------------------------------------------
def test_scale_intrinsics_formulas():
    K = torch.tensor([[500.0, 2.0, 319.5], [0, 510, 239.5], [0, 0, 1]], dtype=torch.float64)
    area = scale_intrinsics(K, (480, 640), (120, 160))
    s = 0.25
    want = torch.tensor([[500 * s, 2 * s, (319.5 + 0.5) * s - 0.5], [0, 510 * s, (239.5 + 0.5) * s - 0.5],
                         [0, 0, 1]], dtype=torch.float64)
    torch.testing.assert_close(area, want)
    stride = scale_intrinsics(K, (375, 1242), (188, 621), mode="stride")   # stride 2 both ways, ceil(375 / 2)
    torch.testing.assert_close(stride, torch.tensor([[250.0, 1, 159.75], [0, 255, 119.75], [0, 0, 1]],
                                                    dtype=torch.float64))
    batched = scale_intrinsics(K.expand(4, 3, 3), (480, 640), (120, 160))
    assert batched.shape == (4, 3, 3) and torch.equal(batched[2], area)


@pytest.mark.parametrize("mode", ["area", "stride"])
def test_scale_intrinsics_matches_downsampling(mode):
    # A map of each pixel's u coordinate, downsampled the way the mode describes, must hold at each output pixel
    # the input coordinate where that pixel's centre sits: u = (u' - cx') / fx' * fx + cx with K and K' = scaled.
    H, W = 12, 18
    K = camera(H, W, dtype=torch.float64)
    u = torch.arange(W, dtype=torch.float64).expand(1, 1, H, W)
    v = torch.arange(H, dtype=torch.float64).view(H, 1).expand(1, 1, H, W)
    for k in (2, 3):
        if mode == "area":
            down = [torch.nn.functional.avg_pool2d(m, k) for m in (u, v)]
        else:
            down = [m[..., ::k, ::k] for m in (u, v)]
        H2, W2 = down[0].shape[-2:]
        K2 = scale_intrinsics(K, (H, W), (H2, W2), mode=mode)
        u2 = torch.arange(W2, dtype=torch.float64).expand(H2, W2)
        v2 = torch.arange(H2, dtype=torch.float64).view(H2, 1).expand(H2, W2)
        # the same ray through both grids: normalised coordinates must agree
        torch.testing.assert_close((u2 - K2[0, 2]) / K2[0, 0], (down[0][0, 0] - K[0, 2]) / K[0, 0])
        torch.testing.assert_close((v2 - K2[1, 2]) / K2[1, 1], (down[1][0, 0] - K[1, 2]) / K[1, 1])


# ---- sparse_depth ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("reduce", ["min", "mean"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_sparse_depth_matches_reference(device, dtype, reduce):
    for pix, depth, H, W in sample_inputs_sparse_depth(device, dtype):
        dm, mask = sparse_depth(pix, depth, (H, W), reduce=reduce)
        ref_dm, ref_mask = reference.sparse_depth(pix, depth, (H, W), reduce=reduce)
        assert dm.shape == mask.shape == (pix.shape[0], 1, H, W)
        assert dm.dtype == dtype and mask.dtype == torch.bool
        assert torch.equal(mask, ref_mask)
        if reduce == "min":
            assert torch.equal(dm, ref_dm)
        else:
            torch.testing.assert_close(dm, ref_dm)
        assert (dm[~mask] == 0).all()


def test_sparse_depth_semantics():
    pix = torch.tensor([[2, 2, 2, 0, -1, 1, 1]])
    depth = torch.tensor([[5.0, 3.0, 4.0, 1.0, 0.5, float("nan"), -1.0]])
    dm, mask = sparse_depth(pix, depth, (1, 3))
    assert dm.flatten().tolist() == [1.0, 0.0, 3.0] and mask.flatten().tolist() == [True, False, True]
    dm, mask = sparse_depth(pix, depth, (1, 3), reduce="mean")
    assert dm.flatten().tolist() == [1.0, 0.0, 4.0] and mask.flatten().tolist() == [True, False, True]


def test_sparse_depth_gradient_goes_to_the_winner():
    # z-buffer gradient: the nearest point; among equal depths the lowest index (the reference shares it)
    pix = torch.tensor([[1, 1, 1, 0, 1]])
    depth = torch.tensor([[2.0, 1.5, 1.5, 3.0, 1.5]], requires_grad=True)
    dm, _ = sparse_depth(pix, depth, (1, 2))
    (g,) = torch.autograd.grad((dm * torch.tensor([10.0, 20.0]).view(1, 1, 1, 2)).sum(), depth)
    assert g.tolist() == [[0.0, 20.0, 0.0, 10.0, 0.0]]
    dm, _ = sparse_depth(pix, depth, (1, 2), reduce="mean")
    (g,) = torch.autograd.grad(dm.sum(), depth)
    assert g.tolist() == [[0.25, 0.25, 0.25, 1.0, 0.25]]


@pytest.mark.parametrize("reduce", ["min", "mean"])
def test_sparse_depth_gradcheck(reduce):
    g = torch.Generator().manual_seed(2)
    pix = torch.randint(-1, 12, (2, 30), generator=g)
    depth = (1 + torch.rand(2, 30, generator=g, dtype=torch.float64)).requires_grad_()   # no ties
    f = lambda d: sparse_depth(pix, d, (3, 4), reduce=reduce).depth_map  # noqa: E731
    assert torch.autograd.gradcheck(f, (depth,))
    assert torch.autograd.gradgradcheck(f, (depth,))
    if reduce == "mean":  # the reference's gradient agrees (for "min" it differs only on ties)
        w = torch.rand(2, 1, 3, 4, dtype=torch.float64)
        got = torch.autograd.grad((f(depth) * w).sum(), depth)[0]
        want = torch.autograd.grad((reference.sparse_depth(pix, depth, (3, 4), reduce=reduce)[0] * w).sum(), depth)[0]
        torch.testing.assert_close(got, want)


@pytest.mark.parametrize("requires_grad", [False, True])
def test_sparse_depth_opcheck(device, requires_grad):
    for pix, depth, H, W in sample_inputs_sparse_depth(device, torch.float32, requires_grad=requires_grad)[:3]:
        for reduce in ("min", "mean"):
            torch.library.opcheck(SPARSE, (pix, depth, H, W, reduce))


def test_sparse_depth_deterministic(device):
    pix, depth, H, W = sample_inputs_sparse_depth(device)[1]
    for reduce in ("min", "mean"):
        a, b = sparse_depth(pix, depth, (H, W), reduce=reduce), sparse_depth(pix, depth, (H, W), reduce=reduce)
        assert torch.equal(a.depth_map, b.depth_map) and torch.equal(a.mask, b.mask)


# ---- compile -------------------------------------------------------------------------------------------------------
def test_projection_compile_fullgraph():
    p, K, E, L, H, W = sample_inputs_project_points()[2]

    def fn(p, K, E):
        pix, uv, depth = project_points(p, K, (H, W), extrinsics=E)
        dm, mask = sparse_depth(pix, depth, (H, W))
        return pix, uv, dm, mask

    eager = fn(p, K, E)
    for dynamic in (False, True):
        out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=dynamic)(p, K, E)
        assert all(torch.equal(a, b) for a, b in zip(out, eager))
    p2 = scene_points(2, 37)  # a second shape through the dynamic graph
    K2 = K[:2]
    out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=True)(p2, K2, E[:2])
    assert all(torch.equal(a, b) for a, b in zip(out, fn(p2, K2, E[:2])))


# ---- modules and fallback -----------------------------------------------------------------------------------------
def test_projection_modules():
    p, K = scene_points(2, 50), camera(24, 32)
    proj = pointfusion.nn.ProjectPoints(mode="stride")
    out = proj(p, K, (12, 16), src_size=(24, 32))
    want = project_points(p, scale_intrinsics(K, (24, 32), (12, 16), mode="stride"), (12, 16))
    assert all(torch.equal(a, b) for a, b in zip(out, want))
    assert torch.equal(proj(p, K, (24, 32)).pix, project_points(p, K, (24, 32)).pix)
    sd = pointfusion.nn.SparseDepth("mean")
    assert torch.equal(sd(out.pix, out.depth, (12, 16)).depth_map,
                       sparse_depth(out.pix, out.depth, (12, 16), reduce="mean").depth_map)
    assert "mean" in repr(sd) and "stride" in repr(proj)
    with pytest.raises(ValueError, match="reduce must be 'min' or 'mean'"):
        pointfusion.nn.SparseDepth("max")
    with pytest.raises(ValueError, match="mode must be 'area' or 'stride'"):
        pointfusion.nn.ProjectPoints("nearest")


def test_projection_reference_fallback_switch():
    p, K = scene_points(1, 30), camera(8, 8)
    pointfusion.set_use_reference(True)
    try:
        with pytest.warns(RuntimeWarning, match="reference"):
            pointfusion._config._warned_reference = False
            out = project_points(p, K, (8, 8))
        dm = sparse_depth(out.pix, out.depth, (8, 8)).depth_map
    finally:
        pointfusion.set_use_reference(False)
    assert torch.equal(out.pix, project_points(p, K, (8, 8)).pix)
    assert torch.equal(dm, sparse_depth(out.pix, out.depth, (8, 8)).depth_map)


# ---- CPU / CUDA parity ----------------------------------------------------------------------------------------------
@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_projection_cpu_cuda_parity(dtype):
    # the kernels round every product and sum separately (no FMA), so CPU and CUDA agree bit for bit
    for p, K, E, L, H, W in sample_inputs_project_points("cpu", dtype):
        cpu = _project(p, K, E, L, H, W)
        to = (lambda t: None if t is None else t.cuda())
        gpu = _project(to(p), to(K), to(E), to(L), H, W)
        assert all(torch.equal(a, b.cpu()) for a, b in zip(cpu, gpu))
    g = torch.Generator().manual_seed(0)
    big = scene_points(8, 20000, dtype=dtype, generator=g)
    K, E = camera(376, 1241, B=8, dtype=dtype, generator=g), rigid(8, dtype=dtype, generator=g)
    cpu = project_points(big, K, (376, 1241), extrinsics=E)
    gpu = project_points(big.cuda(), K.cuda(), (376, 1241), extrinsics=E.cuda())
    assert all(torch.equal(a, b.cpu()) for a, b in zip(cpu, gpu))
    for reduce in ("min", "mean"):
        a = sparse_depth(cpu.pix, cpu.depth, (376, 1241), reduce=reduce)
        b = sparse_depth(gpu.pix, gpu.depth, (376, 1241), reduce=reduce)
        assert torch.equal(a.mask, b.mask.cpu()) and torch.equal(a.depth_map, b.depth_map.cpu())


@CUDA_SKIP
@pytest.mark.cuda
def test_sparse_depth_cpu_cuda_parity_and_grad():
    for dtype in (torch.float32, torch.float64):
        for pix, depth, H, W in sample_inputs_sparse_depth("cpu", dtype, requires_grad=True):
            for reduce in ("min", "mean"):
                a = sparse_depth(pix, depth, (H, W), reduce=reduce)
                dg = depth.detach().cuda().requires_grad_()
                b = sparse_depth(pix.cuda(), dg, (H, W), reduce=reduce)
                assert torch.equal(a.depth_map, b.depth_map.detach().cpu()) and torch.equal(a.mask, b.mask.cpu())
                if depth.numel():
                    w = torch.rand_like(a.depth_map)
                    ga = torch.autograd.grad((a.depth_map * w).sum(), depth)[0]
                    gb = torch.autograd.grad((b.depth_map * w.cuda()).sum(), dg)[0]
                    torch.testing.assert_close(ga, gb.cpu())


# ---- real data: a KITTI LiDAR scan against its projection in derived_velodyne_proj --------------------------------
def _kitti_frames():
    frames = [ROOT / "tests" / "data" / "kitti_object" / "000134"]
    shared = REAL_FRAMES / "kitti_object_lidar_pointpillars_demo"
    if shared.is_dir():
        frames += sorted(p.with_suffix("") for p in shared.glob("*/*.bin"))
    return [pytest.param(f, id=f"{f.parent.name}/{f.name}") for f in frames]


def _kitti_calib(path: Path) -> dict:
    calib = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            key, values = line.split(":", 1)
            calib[key] = np.array([float(x) for x in values.split()])
    return calib


@pytest.mark.parametrize("frame", _kitti_frames())
def test_projection_kitti_real_data(frame):
    Image = pytest.importorskip("PIL.Image")
    png_path = frame.parent / "derived_velodyne_proj" / (frame.name + ".png")
    if not png_path.exists():
        pytest.skip(f"{png_path} not found")
    png = np.asarray(Image.open(png_path)).astype(np.int64)          # uint16, depth_m = value / 256, 0 = none
    H, W = png.shape
    scan = torch.from_numpy(np.fromfile(f"{frame}.bin", dtype=np.float32).reshape(-1, 4)[:, :3].copy())
    c = _kitti_calib(Path(f"{frame}.txt"))
    # P2 = K [I | t]: the intrinsics are its left 3x3 block, the translation K^-1 times its last column.
    P2 = torch.from_numpy(c["P2"].reshape(3, 4))
    K, t = P2[:, :3], torch.linalg.solve(P2[:, :3], P2[:, 3])
    R0 = torch.eye(4, dtype=torch.float64)
    R0[:3, :3] = torch.from_numpy(c["R0_rect"].reshape(3, 3))
    Tr = torch.eye(4, dtype=torch.float64)
    Tr[:3] = torch.from_numpy(c["Tr_velo_to_cam"].reshape(3, 4))
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = t
    velo_to_cam2 = T @ R0 @ Tr

    def depth_map(points, extrinsics):
        out = project_points(points[None], K.to(points.dtype), (H, W), extrinsics=extrinsics.to(points.dtype))
        dm, mask = sparse_depth(out.pix, out.depth, (H, W))
        return dm[0, 0].double().numpy(), mask[0, 0].numpy()

    dm, mask = depth_map(scan.double(), velo_to_cam2)
    assert mask.sum() > 10000
    assert np.array_equal(mask, png > 0)                   # the same pixels, nearest point per pixel
    assert np.abs(dm * 256 - png)[mask].max() < 1.0        # the PNG stores floor(depth * 256)
    dm32, mask32 = depth_map(scan, velo_to_cam2)           # float32: a few points on pixel borders may move
    assert (mask32 != (png > 0)).sum() <= 10
    _, mask_no_t = depth_map(scan.double(), R0 @ Tr)       # dropping P2's translation moves many points
    assert (mask_no_t != (png > 0)).sum() > 1000
