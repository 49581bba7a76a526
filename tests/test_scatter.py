"""pointfusion.ops.scatter_to_image / gather_from_image: reference, hand cases, gradients (also double backward),
opcheck, compile, channels-last, low precision, determinism, parity, errors."""
from __future__ import annotations

import pytest
import torch

import pointfusion
from pointfusion import reference
from pointfusion.ops import gather_from_image, project_points, scatter_to_image, sparse_depth

from conftest import CUDA_SKIP
from op_tester import ErrorCase, OpErrorTester, OpSpec
from samples import camera, collide_pix, sample_inputs_gather, sample_inputs_scatter, scene_points

SCATTER = torch.ops.pointfusion.scatter_to_image.default
SCATTER_BWD = torch.ops.pointfusion._scatter_to_image_backward.default
GATHER = torch.ops.pointfusion.gather_from_image.default
GATHER_BWD = torch.ops.pointfusion._gather_from_image_backward.default
REDUCES = ["sum", "mean", "max"]


@pytest.mark.parametrize("op", ["_scatter_to_image_backward", "_gather_from_image_backward"])
def test_scatter_backward_kernels_registered(op):
    # the forward ops: TestScatterToImageOp and TestGatherFromImageOp below (tests/op_tester.py)
    # a missing kernel must never pass its tests through the fallback (docs/conventions.md, reference fallback).
    name = f"pointfusion::{op}"
    assert torch._C._dispatch_has_kernel_for_dispatch_key(name, "CPU")
    assert torch._C._dispatch_has_kernel_for_dispatch_key(name, "Autograd")
    if torch.cuda.is_available():
        assert torch._C._dispatch_has_kernel_for_dispatch_key(name, "CUDA")
    assert not pointfusion._config.reference_requested()


# ---- values --------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("reduce", REDUCES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scatter_matches_reference(device, dtype, reduce):
    for f, pix, H, W in sample_inputs_scatter(device, dtype):
        out = scatter_to_image(f, pix, (H, W), reduce=reduce)
        ref = reference.scatter_to_image(f, pix, (H, W), reduce=reduce)
        assert out.shape == (f.shape[0], f.shape[1], H, W) and out.dtype == dtype and out.is_contiguous()
        if reduce == "max":
            assert torch.equal(out, ref)
        else:
            torch.testing.assert_close(out, ref)


def test_scatter_hand_case():
    f = torch.tensor([[[1.0, 2.0, 3.0, -4.0, 5.0, -1.0]]])
    pix = torch.tensor([[0, 0, 2, 2, -1, 3]])
    img = lambda r: scatter_to_image(f, pix, (2, 2), reduce=r).flatten().tolist()  # noqa: E731
    assert img("sum") == [3.0, 0.0, -1.0, -1.0]
    assert img("mean") == [1.5, 0.0, -0.5, -1.0]
    assert img("max") == [2.0, 0.0, 3.0, -1.0]   # an all-negative pixel keeps its max; empty pixels are 0
    f_nan = f.clone()
    f_nan[0, 0, 1] = float("nan")
    out = scatter_to_image(f_nan, pix, (2, 2), reduce="max").flatten()
    ref = reference.scatter_to_image(f_nan, pix, (2, 2), reduce="max").flatten()
    assert torch.isnan(out[0]) and torch.equal(out[1:], ref[1:]) and torch.isnan(ref[0])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gather_matches_reference(device, dtype):
    for img, pix in sample_inputs_gather(device, dtype):
        out = gather_from_image(img, pix)
        assert out.shape == (img.shape[0], img.shape[1], pix.shape[1]) and out.dtype == dtype
        assert out.is_contiguous()
        assert torch.equal(out, reference.gather_from_image(img, pix))


def test_gather_hand_case():
    img = torch.arange(2 * 2 * 6, dtype=torch.float32).view(2, 2, 2, 3)   # B=2, C=2, H=2, W=3
    pix = torch.tensor([[5, -1, 0], [3, 3, 1]])
    assert gather_from_image(img, pix).tolist() == [[[5.0, 0.0, 0.0], [11.0, 0.0, 6.0]],
                                                   [[15.0, 15.0, 13.0], [21.0, 21.0, 19.0]]]


def _native_scatter(f, pix, H, W, reduce):
    """torch.scatter_reduce computing in the features' own dtype."""
    B, C, N = f.shape
    idx = torch.where(pix >= 0, pix, H * W).unsqueeze(1).expand(B, C, N)
    out = torch.zeros(B, C, H * W + 1, dtype=f.dtype, device=f.device).scatter_reduce(
        2, idx, f, {"sum": "sum", "mean": "mean", "max": "amax"}[reduce], include_self=False)
    return out[..., :H * W].reshape(B, C, H, W)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_scatter_gather_low_precision(device, dtype):
    # accumulated in float32 and rounded once, like the reference (which computes in float32 too)
    for f, pix, H, W in sample_inputs_scatter(device, dtype):
        for reduce in REDUCES:
            out = scatter_to_image(f, pix, (H, W), reduce=reduce)
            assert out.dtype == dtype
            torch.testing.assert_close(out, reference.scatter_to_image(f, pix, (H, W), reduce=reduce))
            if out.numel() == 0:
                continue
            # flash-attn's rule: no worse than twice torch's own scatter_reduce run in the low precision
            ref64 = reference.scatter_to_image(f.double(), pix, (H, W), reduce=reduce)
            low = _native_scatter(f, pix, H, W, reduce)
            assert (out.double() - ref64).abs().max() <= 2 * (low.double() - ref64).abs().max() + 1e-12
    for img, pix in sample_inputs_gather(device, dtype):
        assert torch.equal(gather_from_image(img, pix), reference.gather_from_image(img, pix))


def test_scatter_gather_autocast_keeps_dtype():
    f, pix, H, W = sample_inputs_scatter()[0]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert scatter_to_image(f, pix, (H, W)).dtype == torch.float32
        assert scatter_to_image(f.bfloat16(), pix, (H, W)).dtype == torch.bfloat16
        assert gather_from_image(torch.rand(3, 2, H, W), pix).dtype == torch.float32


def test_scatter_gather_deterministic(device):
    g = torch.Generator().manual_seed(1)
    f = torch.randn(2, 16, 5000, generator=g).to(device)
    pix = collide_pix(2, 5000, 40 * 50, device=device, generator=g)
    for reduce in REDUCES:
        assert torch.equal(scatter_to_image(f, pix, (40, 50), reduce=reduce),
                           scatter_to_image(f, pix, (40, 50), reduce=reduce))
    if device == "cpu":  # CUDA: atomics unless deterministic algorithms are on (test_scatter_gather_cpu_cuda_parity)
        img = torch.randn(2, 16, 40, 50, generator=g).requires_grad_()
        grads = [torch.autograd.grad((gather_from_image(img, pix) * f).sum(), img)[0] for _ in range(2)]
        assert torch.equal(grads[0], grads[1])


# ---- gradients -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("reduce", REDUCES)
def test_scatter_gradcheck(reduce):
    g = torch.Generator().manual_seed(3)
    f = torch.randn(2, 3, 12, generator=g, dtype=torch.float64, requires_grad=True)  # distinct values: no ties
    pix = collide_pix(2, 12, 6, generator=g)
    fn = lambda t: scatter_to_image(t, pix, (2, 3), reduce=reduce)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (f,))
    assert torch.autograd.gradgradcheck(fn, (f,))


def test_gather_gradcheck():
    g = torch.Generator().manual_seed(4)
    img = torch.randn(2, 3, 2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    pix = collide_pix(2, 10, 6, generator=g)
    assert torch.autograd.gradcheck(lambda t: gather_from_image(t, pix), (img,))
    assert torch.autograd.gradgradcheck(lambda t: gather_from_image(t, pix), (img,))
    cl = img.detach().contiguous(memory_format=torch.channels_last).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: gather_from_image(t, pix), (cl,))


@pytest.mark.parametrize("reduce", REDUCES)
def test_scatter_grad_matches_reference(device, reduce):
    # includes exact ties for the maximum (sample 0): shared evenly, as torch.scatter_reduce(..., "amax") does
    for f, pix, H, W in sample_inputs_scatter(device, torch.float32, requires_grad=True):
        out = scatter_to_image(f, pix, (H, W), reduce=reduce)
        ref = reference.scatter_to_image(f, pix, (H, W), reduce=reduce)
        w = torch.rand_like(out)
        got = torch.autograd.grad((out * w).sum(), f)[0]
        want = torch.autograd.grad((ref * w).sum(), f)[0]
        torch.testing.assert_close(got, want)
        # the gradient arrives channels-last when the next layer runs channels-last: read in place, same result
        w_cl = w.contiguous(memory_format=torch.channels_last)
        saved_out = out.detach() if reduce == "max" else None
        saved_f = f.detach() if reduce == "max" else None
        torch.testing.assert_close(SCATTER_BWD(w_cl, pix, saved_f, saved_out, reduce), got)


def test_gather_grad_matches_reference(device):
    for img, pix in sample_inputs_gather(device, torch.float32, requires_grad=True):
        w = torch.rand(img.shape[0], img.shape[1], pix.shape[1], device=device)
        got = torch.autograd.grad((gather_from_image(img, pix) * w).sum(), img)[0]
        want = torch.autograd.grad((reference.gather_from_image(img, pix) * w).sum(), img)[0]
        torch.testing.assert_close(got, want)


# ---- torch.library / compile ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("requires_grad", [False, True])
def test_scatter_opcheck(device, requires_grad):
    for f, pix, H, W in sample_inputs_scatter(device, torch.float32, requires_grad=requires_grad)[:4]:
        for reduce in REDUCES:
            torch.library.opcheck(SCATTER, (f, pix, H, W, reduce))


@pytest.mark.parametrize("requires_grad", [False, True])
def test_gather_opcheck(device, requires_grad):
    for img, pix in sample_inputs_gather(device, torch.float32, requires_grad=requires_grad)[:5]:
        torch.library.opcheck(GATHER, (img, pix))


def test_backward_ops_opcheck(device):
    f, pix, H, W = sample_inputs_scatter(device)[0]
    grad = torch.rand(f.shape[0], f.shape[1], H, W, device=device)
    out = scatter_to_image(f, pix, (H, W), reduce="max")
    for reduce in REDUCES:
        torch.library.opcheck(SCATTER_BWD, (grad.requires_grad_(), pix, f, out, reduce))
    torch.library.opcheck(GATHER_BWD, (torch.rand(f.shape, device=device, requires_grad=True), pix, H, W))


def test_scatter_gather_compile_fullgraph():
    f, pix, H, W = sample_inputs_scatter()[0]
    img = torch.rand(f.shape[0], 4, H, W)

    def fn(f, img, pix):
        return scatter_to_image(f, pix, (H, W), reduce="max"), gather_from_image(img, pix)

    eager = fn(f, img, pix)
    for dynamic in (False, True):
        out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=dynamic)(f, img, pix)
        assert torch.equal(out[0], eager[0]) and torch.equal(out[1], eager[1])
    f2, pix2 = f[:, :, :33].contiguous(), pix[:, :33].contiguous()   # a second shape through the dynamic graph
    out = torch.compile(fn, fullgraph=True, backend="aot_eager", dynamic=True)(f2, img, pix2)
    assert torch.equal(out[0], fn(f2, img, pix2)[0]) and torch.equal(out[1], fn(f2, img, pix2)[1])


def test_projection_ops_compile_inductor_smoke():
    # the five ops of a Point-Fusion scale, forward and backward, through Inductor (one smoke test for all)
    pts = scene_points(2, 64).requires_grad_()
    K = camera(12, 16)
    img = torch.rand(2, 4, 12, 16, requires_grad=True)

    def fn(pts, img):
        pix, uv, depth = project_points(pts, K, (12, 16))
        dm = sparse_depth(pix, depth, (12, 16)).depth_map
        feats = gather_from_image(img, pix)
        back = scatter_to_image(feats * depth.unsqueeze(1), pix, (12, 16), reduce="mean")
        return uv.sum() + dm.sum() + back.sum()

    try:
        out = torch.compile(fn, fullgraph=True)(pts, img)
    except Exception as err:  # noqa: BLE001 - only a missing C++ toolchain is an acceptable reason
        if "compiler" in str(err).lower() or "cpp" in str(err).lower():
            pytest.skip(f"Inductor cannot compile here: {err}")
        raise
    torch.testing.assert_close(out, fn(pts, img))
    out.backward()
    assert torch.isfinite(pts.grad).all() and torch.isfinite(img.grad).all()


# ---- empty inputs, modules, fallback ---------------------------------------------------------------------------------
def test_scatter_gather_empty():
    for B, C, N in [(0, 3, 5), (2, 0, 5), (2, 3, 0)]:
        f = torch.rand(B, C, N, requires_grad=True)
        pix = torch.zeros(B, N, dtype=torch.int64)
        for reduce in REDUCES:
            out = scatter_to_image(f, pix, (3, 4), reduce=reduce)
            assert out.shape == (B, C, 3, 4) and (out == 0).all()
            out.sum().backward()
            assert f.grad.shape == f.shape
        img = torch.rand(B, C, 3, 4, requires_grad=True)
        got = gather_from_image(img, pix)
        assert got.shape == (B, C, N)
        got.sum().backward()
        assert (img.grad == 0).all()


def test_scatter_gather_modules():
    f, pix, H, W = sample_inputs_scatter()[0]
    mod = pointfusion.nn.ScatterToImage("max")
    assert torch.equal(mod(f, pix, (H, W)), scatter_to_image(f, pix, (H, W), reduce="max"))
    like = torch.empty(1, 1, H, W)
    assert torch.equal(mod(f, pix, like=like), mod(f, pix, (H, W)))
    assert "max" in repr(mod)
    with pytest.raises(ValueError, match="exactly one of image_size and like"):
        mod(f, pix)
    with pytest.raises(ValueError, match="reduce must be 'sum', 'mean' or 'max'"):
        pointfusion.nn.ScatterToImage("min")
    img = torch.rand(f.shape[0], 2, H, W)
    assert torch.equal(pointfusion.nn.GatherFromImage()(img, pix), gather_from_image(img, pix))


def test_scatter_gather_reference_fallback_switch():
    f, pix, H, W = sample_inputs_scatter()[0]
    img = torch.rand(f.shape[0], 2, H, W)
    pointfusion.set_use_reference(True)
    try:
        with pytest.warns(RuntimeWarning, match="reference"):
            pointfusion._config._warned_reference = False
            out = scatter_to_image(f, pix, (H, W), reduce="mean")
        got = gather_from_image(img, pix)
    finally:
        pointfusion.set_use_reference(False)
    torch.testing.assert_close(out, scatter_to_image(f, pix, (H, W), reduce="mean"))
    assert torch.equal(got, gather_from_image(img, pix))


# ---- errors ----------------------------------------------------------------------------------------------------
def _fp(B=1, C=2, N=5):
    return torch.rand(B, C, N), torch.zeros(B, N, dtype=torch.int64)


SCATTER_ERRORS = [
    ErrorCase(lambda: (torch.rand(2, 5), torch.zeros(2, 5, dtype=torch.int64), 2, 2, "sum"), RuntimeError,
              r"features must be \[B, C, N\], got \[2, 5\]"),
    ErrorCase(lambda: (torch.ones(1, 2, 5, dtype=torch.int64), _fp()[1], 2, 2, "sum"), RuntimeError,
              "features must be a floating-point tensor"),
    ErrorCase(lambda: (_fp()[0], torch.zeros(1, 4, dtype=torch.int64), 2, 2, "sum"), RuntimeError,
              r"pix must be \[B, N\] = \[1, 5\], got \[1, 4\]"),
    ErrorCase(lambda: (_fp(2)[0], torch.zeros(1, 5, dtype=torch.int64), 2, 2, "sum"), RuntimeError,
              r"pix must be \[B, N\] = \[2, 5\], got \[1, 5\]"),
    ErrorCase(lambda: (_fp()[0], torch.zeros(1, 5, dtype=torch.int32), 2, 2, "sum"), RuntimeError, "pix must be int64"),
    ErrorCase(lambda: (*_fp(), 0, 2, "sum"), ValueError, r"image_size \(H, W\) must be positive, got \(0, 2\)"),
    ErrorCase(lambda: (*_fp(), 2, 2, "min"), ValueError, "reduce must be 'sum', 'mean' or 'max', got 'min'"),
    ErrorCase(lambda: (_fp()[0], torch.tensor([[0, 1, 2, 3, 4]]), 2, 2, "mean"), ValueError,
              r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[0, 4\]", reads_values=True),
    ErrorCase(lambda: (_fp()[0], torch.tensor([[0, -3, 2, 3, 1]]), 2, 2, "max"), ValueError,
              r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[-3, 3\]", reads_values=True),
]
GATHER_ERRORS = [
    ErrorCase(lambda: (torch.rand(2, 3, 4), torch.zeros(2, 5, dtype=torch.int64)), RuntimeError,
              r"image must be \[B, C, H, W\], got \[2, 3, 4\]"),
    ErrorCase(lambda: (torch.ones(1, 2, 3, 4, dtype=torch.int32), torch.zeros(1, 5, dtype=torch.int64)), RuntimeError,
              "image must be a floating-point tensor"),
    ErrorCase(lambda: (torch.rand(1, 2, 0, 4), torch.zeros(1, 5, dtype=torch.int64)), RuntimeError,
              r"image must have H, W > 0, got \[1, 2, 0, 4\]"),
    ErrorCase(lambda: (torch.rand(2, 2, 3, 4), torch.zeros(1, 5, dtype=torch.int64)), RuntimeError,
              r"pix must be \[B, N\] with B = 2, got \[1, 5\]"),
    ErrorCase(lambda: (torch.rand(1, 2, 3, 4), torch.zeros(5, dtype=torch.int64)), RuntimeError,
              r"pix must be \[B, N\] with B = 1, got \[5\]"),
    ErrorCase(lambda: (torch.rand(1, 2, 3, 4), torch.zeros(1, 5)), RuntimeError, "pix must be int64"),
    ErrorCase(lambda: (torch.rand(1, 2, 3, 4), torch.tensor([[0, 12]])), ValueError,
              r"pix must lie in \[-1, H\*W\) = \[-1, 12\), got values in \[0, 12\]", reads_values=True),
]


class TestScatterToImageOp(OpErrorTester):  # registered kernels and every error message (tests/op_tester.py)
    spec = OpSpec(name="scatter_to_image", kernels=("CPU", "Meta", "Autograd"), errors=SCATTER_ERRORS,
                  error_call=lambda f, pix, H, W, reduce: scatter_to_image(f, pix, (H, W), reduce=reduce))


class TestGatherFromImageOp(OpErrorTester):
    spec = OpSpec(name="gather_from_image", kernels=("CPU", "Meta", "Autograd"), errors=GATHER_ERRORS,
                  error_call=gather_from_image)


def test_backward_op_errors():
    f, pix = _fp(1, 2, 5)
    with pytest.raises(RuntimeError, match=r"_scatter_to_image_backward: grad_out must be a floating-point \[B, C, H"):
        SCATTER_BWD(torch.rand(1, 2, 4), pix, None, None, "sum")
    with pytest.raises(RuntimeError, match="_scatter_to_image_backward: reduce='max' needs features and out"):
        SCATTER_BWD(torch.rand(1, 2, 2, 2), pix, None, None, "max")
    with pytest.raises(RuntimeError, match=r"_scatter_to_image_backward: features must be \[B, C, N\] = \[1, 2, 5\]"):
        SCATTER_BWD(torch.rand(1, 2, 2, 2), pix, torch.rand(1, 3, 5), torch.rand(1, 2, 2, 2), "max")
    with pytest.raises(ValueError, match="_scatter_to_image_backward: pix must lie in"):
        SCATTER_BWD(torch.rand(1, 2, 2, 2), pix + 4, None, None, "sum")
    with pytest.raises(RuntimeError, match=r"_gather_from_image_backward: pix must be \[B, N\] = \[1, 5\]"):
        GATHER_BWD(f, torch.zeros(1, 3, dtype=torch.int64), 2, 2)
    with pytest.raises(ValueError, match=r"_gather_from_image_backward: image_size \(H, W\) must be positive"):
        GATHER_BWD(f, pix, 0, 2)


@CUDA_SKIP
@pytest.mark.cuda
def test_scatter_gather_cuda_errors_and_validation():
    f, pix = torch.rand(1, 2, 4, device="cuda"), torch.tensor([[0, 3, 4, -2]], device="cuda")
    with pytest.raises(RuntimeError, match="pix must be on cuda:0 like the other inputs, got cpu"):
        SCATTER(f, pix.cpu(), 2, 2, "sum")
    with pytest.raises(RuntimeError, match="pix must be on cuda:0 like the other inputs, got cpu"):
        GATHER(torch.rand(1, 2, 2, 2, device="cuda"), pix.cpu())
    with pytest.raises(ValueError, match=r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[-2, 4\]"):
        scatter_to_image(f, pix, (2, 2))
    with pytest.raises(ValueError, match=r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[-2, 4\]"):
        gather_from_image(torch.rand(1, 2, 2, 2, device="cuda"), pix)
    clean = torch.tensor([[0, 3, -1, -1]])
    img = torch.rand(1, 2, 2, 2, device="cuda", requires_grad=True)
    with pointfusion.value_checks(False):  # unchecked out-of-range values are treated as -1, never out of bounds
        for reduce in REDUCES:
            assert torch.equal(scatter_to_image(f, pix, (2, 2), reduce=reduce).cpu(),
                               scatter_to_image(f.cpu(), clean, (2, 2), reduce=reduce))
        got = gather_from_image(img, pix)
        assert torch.equal(got.detach().cpu(), gather_from_image(img.detach().cpu(), clean))
        got.sum().backward()
        assert img.grad.sum() == 4.0


# ---- CPU / CUDA parity -----------------------------------------------------------------------------------------------
@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
def test_scatter_gather_cpu_cuda_parity(dtype):
    # forward scatters reduce in index order with the same accumulator on both: identical bits; so are the
    # gathers and every backward except gather's atomic one (compared with a tolerance, and exactly in
    # deterministic mode)
    cases = sample_inputs_scatter("cpu", dtype)
    g = torch.Generator().manual_seed(0)
    big = torch.randn(4, 64, 20000, generator=g).to(dtype)
    cases.append((big, collide_pix(4, 20000, 256 * 256, generator=g), 256, 256))
    cases.append((big[:1, :13, :3000].contiguous(), collide_pix(1, 3000, 20, generator=g), 4, 5))   # crowded
    for f, pix, H, W in cases:
        for reduce in REDUCES:
            fc = f.detach().requires_grad_()
            fg = f.detach().cuda().requires_grad_()
            a = scatter_to_image(fc, pix, (H, W), reduce=reduce)
            b = scatter_to_image(fg, pix.cuda(), (H, W), reduce=reduce)
            assert torch.equal(a, b.detach().cpu()), reduce
            w = torch.randn(a.shape, generator=g).to(dtype)
            ga = torch.autograd.grad((a * w).sum(), fc)[0]
            gb = torch.autograd.grad((b * w.cuda()).sum(), fg)[0]
            assert torch.equal(ga, gb.cpu()), reduce
        img = torch.randn(f.shape[0], f.shape[1], H, W, generator=g).to(dtype)
        for layout in (torch.contiguous_format, torch.channels_last):
            ic = img.contiguous(memory_format=layout).requires_grad_()
            ig = img.cuda().contiguous(memory_format=layout).requires_grad_()
            a, b = gather_from_image(ic, pix), gather_from_image(ig, pix.cuda())
            assert torch.equal(a, b.detach().cpu())
            wg = torch.randn(a.shape, generator=g).to(dtype)
            ga = torch.autograd.grad((a * wg).sum(), ic)[0]
            gb = torch.autograd.grad((b * wg.cuda()).sum(), ig)[0]
            tol = dict(rtol=1e-2, atol=1e-2) if dtype in (torch.float16, torch.bfloat16) else {}
            torch.testing.assert_close(ga, gb.cpu(), **tol)
            torch.use_deterministic_algorithms(True)
            try:
                gd = [torch.autograd.grad((gather_from_image(ig, pix.cuda()) * wg.cuda()).sum(), ig)[0]
                      for _ in range(2)]
            finally:
                torch.use_deterministic_algorithms(False)
            assert torch.equal(gd[0], gd[1]) and torch.equal(gd[0].cpu(), ga)
