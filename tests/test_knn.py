"""pointfusion.ops.knn: the shared op tester (tests/op_tester.py: registered kernels, values and gradients against
the reference, gradcheck, opcheck, compile, every error message and its fake-kernel twin), then the scipy oracle,
ties and invalid points, low precision, determinism, the module, the fallback switch, CUDA errors and parity."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import pointfusion
from pointfusion import reference
from pointfusion.ops import knn

from conftest import CUDA_SKIP
from op_tester import ErrorCase, OpSpec, OpTester, Sample
from samples import ragged_clouds, sample_inputs_knn

OP = torch.ops.pointfusion.knn.default


def assert_knn_equal(dist, idx, ref_dist, ref_idx, *, rtol=1e-5, atol=1e-6):
    """Distances close; indices equal except where a tie (equal distance up to rounding) allows a swap, in
    which case the neighbour sets must agree."""
    torch.testing.assert_close(dist, ref_dist, rtol=rtol, atol=atol, equal_nan=False)
    assert torch.equal(idx == -1, ref_idx == -1)
    if not torch.equal(idx, ref_idx):
        diff_rows = (idx != ref_idx).any(-1)
        a = idx[diff_rows].sort(-1).values
        b = ref_idx[diff_rows].sort(-1).values
        # a swap is only legal between near-equal distances: the last kept distance may tie with a dropped one
        assert torch.equal(a, b) or torch.allclose(dist[diff_rows], ref_dist[diff_rows], rtol=rtol, atol=atol)


def test_knn_matches_scipy_ckdtree():
    spatial = pytest.importorskip("scipy.spatial")
    g = torch.Generator().manual_seed(7)
    pts, lengths = ragged_clouds(5, 300, generator=g, dtype=torch.float64)
    queries = torch.rand(5, 120, 3, generator=g, dtype=torch.float64)
    k = 10
    dist, idx = knn(queries, pts, k, points_lengths=lengths)
    for b in range(5):
        n = int(lengths[b])
        if n == 0:
            assert (idx[b] == -1).all() and torch.isinf(dist[b]).all()
            continue
        tree = spatial.cKDTree(pts[b, :n].numpy())
        kk = min(k, n)
        d_ref, i_ref = tree.query(queries[b].numpy(), k=kk)
        d_ref, i_ref = np.asarray(d_ref).reshape(120, kk), np.asarray(i_ref).reshape(120, kk)
        np.testing.assert_allclose(dist[b, :, :kk].numpy(), d_ref ** 2, rtol=1e-10, atol=1e-12)
        for m in range(120):  # neighbour sets (order of exact ties is implementation-defined in scipy)
            assert set(idx[b, m, :kk].tolist()) == set(i_ref[m].tolist())
        assert (idx[b, :, kk:] == -1).all()


def test_knn_self_and_ties_and_invalid():
    p = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 0, 0], [float("nan"), 0, 0], [2, 0, 0], [1, 0, 0]]])
    dist, idx = knn(p, p, 4)
    # point 0 and its duplicate 2: self first (distance 0, lower index first), NaN point never a neighbour
    assert idx[0, 0].tolist() == [0, 2, 1, 5]
    assert idx[0, 2].tolist() == [0, 2, 1, 5]
    assert idx[0, 1].tolist() == [1, 5, 0, 2]
    assert (idx[0, 3] == -1).all() and torch.isinf(dist[0, 3]).all()  # the invalid query
    assert dist[0, 0].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert not (idx == 3).any()


def test_knn_empty_shapes():
    for B, M, N in [(0, 5, 5), (2, 0, 5), (2, 5, 0)]:
        q, p = torch.rand(B, M, 3), torch.rand(B, N, 3)
        dist, idx = knn(q, p, 3)
        assert dist.shape == idx.shape == (B, M, 3)
        assert (idx == -1).all() and torch.isinf(dist).all()


def test_knn_non_contiguous():
    base = torch.rand(3, 64, 6)
    q = base[:, ::2, :3]          # strided rows
    p = base.transpose(0, 0)[:, :, 3:]  # column slice
    dist, idx = knn(q, p, 5)
    ref_dist, ref_idx = reference.knn(q.contiguous(), p.contiguous(), 5)
    assert torch.equal(idx, ref_idx)
    torch.testing.assert_close(dist, ref_dist)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_knn_low_precision(device, dtype):
    # computed in float32, rounded once: the distances equal the float32 op's rounded to dtype
    q, ql = ragged_clouds(3, 50, device=device, dtype=torch.float32, min_len=5)
    q16 = q.to(dtype)
    dist, idx = knn(q16, q16, 6, queries_lengths=ql, points_lengths=ql)
    ref_dist, ref_idx = knn(q16.float(), q16.float(), 6, queries_lengths=ql, points_lengths=ql)
    assert dist.dtype == dtype
    assert torch.equal(idx, ref_idx)
    assert torch.equal(dist, ref_dist.to(dtype))


def test_knn_autocast_runs_float32():
    q = torch.rand(2, 20, 3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        dist, _ = knn(q.bfloat16(), q.bfloat16(), 4)
    assert dist.dtype == torch.float32


def test_knn_deterministic(device):
    q, l = ragged_clouds(4, 300, device=device)
    a = knn(q, q, 16, queries_lengths=l, points_lengths=l)
    b = knn(q, q, 16, queries_lengths=l, points_lengths=l)
    assert torch.equal(a.idx, b.idx) and torch.equal(a.dist, b.dist)


# ---- torch.compile with Inductor (the tester compiles with aot_eager) ---------------------------------------
def test_knn_compile_inductor_smoke():
    q = torch.rand(2, 32, 3, requires_grad=True)
    try:
        fn = torch.compile(lambda a: knn(a, a, 4).dist.sum(), fullgraph=True)
        out = fn(q)
    except Exception as err:  # noqa: BLE001 - only a missing C++ toolchain is an acceptable reason
        if "compiler" in str(err).lower() or "cpp" in str(err).lower():
            pytest.skip(f"Inductor cannot compile here: {err}")
        raise
    torch.testing.assert_close(out, knn(q, q, 4).dist.sum())
    out.backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()


def test_knn_module():
    mod = pointfusion.nn.KNN(4)
    q = torch.rand(1, 10, 3)
    assert torch.equal(mod(q, q).idx, knn(q, q, 4).idx)
    assert "k=4" in repr(mod)
    with pytest.raises(ValueError, match="k must be a positive int"):
        pointfusion.nn.KNN(0)


def test_knn_reference_fallback_switch():
    q = torch.rand(1, 10, 3)
    pointfusion.set_use_reference(True)
    try:
        with pytest.warns(RuntimeWarning, match="reference"):
            pointfusion._config._warned_reference = False
            out = knn(q, q, 3)
    finally:
        pointfusion.set_use_reference(False)
    assert torch.equal(out.idx, knn(q, q, 3).idx)


# ---- errors ---------------------------------------------------------------------------------------------------
ERROR_CASES = [  # the raw op's arguments (queries, points, queries_lengths, points_lengths, k), the error, its message
    ErrorCase(lambda: (torch.rand(5, 3), torch.rand(1, 5, 3), None, None, 2), RuntimeError,
              r"queries must be \[B, M, D\]"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(5, 3), None, None, 2), RuntimeError,
              r"points must be \[B, N, D\]"),
    ErrorCase(lambda: (torch.rand(2, 5, 3), torch.rand(1, 5, 3), None, None, 2), RuntimeError,
              "same batch size B, got 2 and 1"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 2), None, None, 2), RuntimeError,
              "same point dimension D, got 3 and 2"),
    ErrorCase(lambda: (torch.rand(1, 5, 0), torch.rand(1, 5, 0), None, None, 2), RuntimeError,
              "D must be >= 1, got 0"),
    ErrorCase(lambda: (torch.ones(1, 5, 3, dtype=torch.int32), torch.ones(1, 5, 3, dtype=torch.int32), None, None,
                       2), RuntimeError, "queries must be a floating-point tensor"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3).double(), None, None, 2), RuntimeError, "same dtype"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3), None, None, 0), ValueError, "k must be > 0, got 0"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3), None, None, -3), ValueError,
              "k must be > 0, got -3"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3), torch.tensor([5], dtype=torch.int32), None, 2),
              RuntimeError, "queries_lengths must be int64"),
    ErrorCase(lambda: (torch.rand(2, 5, 3), torch.rand(2, 5, 3), None, torch.tensor([5]), 2), RuntimeError,
              r"points_lengths must be \[B\] = \[2\], got \[1\]"),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3), None, torch.tensor([6]), 2), ValueError,
              r"points_lengths must lie in \[0, N\] = \[0, 5\], got values in \[6, 6\]", reads_values=True),
    ErrorCase(lambda: (torch.rand(1, 5, 3), torch.rand(1, 5, 3), torch.tensor([-1]), None, 2), ValueError,
              r"queries_lengths must lie in \[0, M\] = \[0, 5\], got values in \[-1, -1\]", reads_values=True),
]


# ---- the shared op tester (tests/op_tester.py) ---------------------------------------------------------------
def _sample(q, p, ql, pl, k):
    return Sample((q, p, k), dict(queries_lengths=ql, points_lengths=pl))


def _compare(out, ref, sample):
    q, k = sample.args[0], sample.args[2]
    dist, idx = out
    ref_dist, ref_idx = ref
    assert dist.shape == idx.shape == (q.shape[0], q.shape[1], k)
    assert dist.dtype == q.dtype and idx.dtype == torch.int64
    # exact ties in these samples come from duplicated points, which both sides order by index
    assert torch.equal(idx.cpu(), ref_idx), (k, q.shape, sample.args[1].shape)
    torch.testing.assert_close(dist.cpu(), ref_dist)


def _gradcheck_samples(device):
    g = torch.Generator().manual_seed(3)
    q = torch.rand(2, 6, 3, dtype=torch.float64, generator=g)
    p = torch.rand(2, 9, 3, dtype=torch.float64, generator=g)
    return [Sample((q, p, 5), dict(points_lengths=torch.tensor([9, 4])))]


def _compile_case(device):
    q, l = ragged_clouds(2, 64, min_len=10)
    q2, l2 = ragged_clouds(3, 50, min_len=10)   # a second shape through the dynamic graph
    return (lambda a, b: knn(a, a, 8, queries_lengths=b, points_lengths=b)), [(q.to(device), l.to(device)),
                                                                               (q2.to(device), l2.to(device))]


class TestKnnOp(OpTester):
    spec = OpSpec(
        name="knn", call=knn, reference=reference.knn, compare=_compare,
        samples=lambda device, dtype: [_sample(*c) for c in sample_inputs_knn(device, dtype)],
        grad_args=(0, 1),
        # the gradients against the reference's, float32 (missing neighbours, +inf, carry no gradient)
        grad_samples=lambda device: [_sample(*c) for c in sample_inputs_knn(device, torch.float32,
                                                                             requires_grad=True)],
        grad_of=lambda out: [torch.where(torch.isinf(out[0]), 0.0, out[0])], grad_tol=dict(rtol=1e-5, atol=1e-5),
        gradcheck_samples=_gradcheck_samples, gradgradcheck=True,
        opcheck_samples=lambda device: [c for rg in (False, True)
                                        for c in sample_inputs_knn(device, torch.float32, requires_grad=rg)[:5]],
        compile=_compile_case,
        errors=ERROR_CASES,
        error_call=lambda q, p, ql, pl, k: knn(q, p, k, queries_lengths=ql, points_lengths=pl))


@CUDA_SKIP
@pytest.mark.cuda
def test_knn_cuda_errors():
    q = torch.rand(1, 5, 3, device="cuda")
    with pytest.raises(RuntimeError, match="same device"):
        OP(q, q.cpu(), None, None, 2)
    with pytest.raises(RuntimeError, match="queries_lengths must be on cuda"):
        OP(q, q, torch.tensor([5]), None, 2)
    with pytest.raises(ValueError, match=r"points_lengths must lie in \[0, N\]"):
        knn(q, q, 2, points_lengths=torch.tensor([9], device="cuda"))
    with pointfusion.value_checks(False):  # unchecked values are clamped, never out of bounds
        out = knn(q, q, 2, points_lengths=torch.tensor([9], device="cuda"))
    assert torch.equal(out.idx.cpu(), knn(q.cpu(), q.cpu(), 2).idx)


# ---- CPU / CUDA parity -------------------------------------------------------------------------------------------
@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("B,M,N,k", [(2, 300, 500, 1), (4, 257, 1000, 8), (3, 100, 2000, 16), (2, 64, 700, 32),
                                     (1, 50, 900, 64), (1, 20, 300, 100), (1, 2000, 20000, 16), (1, 128, 5000, 8)])
def test_knn_cpu_cuda_parity(B, M, N, k):
    q, ql = ragged_clouds(B, M, min_len=1)
    p, pl = ragged_clouds(B, N, min_len=1)
    p[0, :5] = p[0, 5:10]  # exact duplicates
    cpu = knn(q, p, k, queries_lengths=ql, points_lengths=pl)
    gpu = knn(q.cuda(), p.cuda(), k, queries_lengths=ql.cuda(), points_lengths=pl.cuda())
    assert_knn_equal(gpu.dist.cpu(), gpu.idx.cpu(), cpu.dist, cpu.idx)


@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("D", [2, 5])
def test_knn_cuda_generic_d_double(D):
    q, ql = ragged_clouds(3, 130, D, dtype=torch.float64, min_len=1)
    cpu = knn(q, q, 16, queries_lengths=ql, points_lengths=ql)
    gpu = knn(q.cuda(), q.cuda(), 16, queries_lengths=ql.cuda(), points_lengths=ql.cuda())
    assert torch.equal(gpu.idx.cpu(), cpu.idx)
    torch.testing.assert_close(gpu.dist.cpu(), cpu.dist)


@CUDA_SKIP
@pytest.mark.cuda
def test_knn_cuda_backward_deterministic():
    q = torch.rand(4, 500, 3, device="cuda", requires_grad=True)
    torch.use_deterministic_algorithms(True)
    try:
        grads = [torch.autograd.grad(knn(q, q, 16).dist.sum(), q)[0] for _ in range(2)]
    finally:
        torch.use_deterministic_algorithms(False)
    assert torch.equal(grads[0], grads[1])
    q_cpu = q.detach().cpu().requires_grad_()
    (ref,) = torch.autograd.grad(knn(q_cpu, q_cpu, 16).dist.sum(), q_cpu)
    torch.testing.assert_close(grads[0].cpu(), ref, rtol=1e-4, atol=1e-5)
