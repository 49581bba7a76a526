"""Property tests (hypothesis) of pointfusion.ops.fkaconv against the masked reference over shapes, lengths and
missing neighbours, and of pointfusion.ops.sample_support (count, validity, spatial coverage, determinism)."""
from __future__ import annotations

import math

import pytest
import torch
from torch.testing import assert_close

from pointfusion import reference
from pointfusion.ops import fkaconv, sample_support

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings, strategies as st  # noqa: E402

DT = torch.float64


def random_case(seed, B, N, M, K, Cin, Cout, use_lengths, bias, dtype=DT):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, 3, N, generator=g, dtype=dtype)
    support = torch.rand(B, 3, M, generator=g, dtype=dtype)
    x = torch.randn(B, Cin, N, generator=g, dtype=dtype)
    idx = torch.randint(-1, N, (B, M, K), generator=g)
    lengths = torch.randint(0, N + 1, (B,), generator=g) if use_lengths else None
    support_lengths = torch.randint(0, M + 1, (B,), generator=g) if use_lengths else None
    torch.manual_seed(seed)
    lcp = reference.LCPFKAConv(Cin, Cout, 16, bias=bias).to(dtype)
    with torch.no_grad():  # off the init values: a zero shift with a zero variance puts ReLUs at exactly 0
        for bn in (lcp.bn1, lcp.bn2):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_()
        lcp.alpha.fill_(2.0)
        lcp.norm_radius.fill_(0.4)
    return x, pos, support, idx, lengths, support_lengths, lcp


@given(B=st.integers(1, 3), N=st.integers(1, 20), M=st.integers(1, 9), K=st.integers(1, 9), Cin=st.integers(1, 4),
       Cout=st.integers(1, 3), use_lengths=st.booleans(), training=st.booleans(), bias=st.booleans(),
       seed=st.integers(0, 2**16))
def test_fkaconv_property_matches_reference(B, N, M, K, Cin, Cout, use_lengths, training, bias, seed):
    x, pos, support, idx, lengths, slen, lcp = random_case(seed, B, N, M, K, Cin, Cout, use_lengths, bias)
    weights = reference.lcp_weights(lcp)
    kw = dict(lengths=lengths, support_lengths=slen, training=training)
    params = [p for p in lcp.parameters() if p.requires_grad]
    leaves = [t.clone().requires_grad_() for t in (x, pos, support)]
    out_ref, r_ref = reference.fkaconv(*leaves, idx, weights, **kw)
    g = torch.randn_like(out_ref)
    want = torch.autograd.grad((out_ref * g).sum(), leaves + params, allow_unused=True)
    leaves = [t.clone().requires_grad_() for t in (x, pos, support)]
    out, r = fkaconv(*leaves, idx, weights, **kw)
    got = torch.autograd.grad((out * g).sum(), leaves + params, allow_unused=True)
    assert_close(out, out_ref, rtol=1e-9, atol=1e-10)
    assert_close(r, r_ref, rtol=1e-12, atol=0)
    for a, b in zip(got, want):
        if b is None:
            assert a is None or not a.any()
        else:
            assert_close(a, b, rtol=1e-8, atol=1e-9)
    # rows without a valid neighbour (missing entries, padded support points) output exactly 0
    valid_point = torch.ones(B, N, dtype=torch.bool) if lengths is None else torch.arange(N) < lengths[:, None]
    valid_support = torch.ones(B, M, dtype=torch.bool) if slen is None else torch.arange(M) < slen[:, None]
    has = ((idx >= 0) & torch.gather(valid_point, 1, idx.clamp_min(0).reshape(B, -1)).reshape(B, M, K)).any(2)
    assert (out.transpose(1, 2)[~(has & valid_support)] == 0).all()


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@settings(max_examples=15)
@given(B=st.integers(1, 3), N=st.integers(1, 300), M=st.integers(1, 120), K=st.integers(1, 40),
       Cin=st.integers(1, 70), use_lengths=st.booleans(), training=st.booleans(), seed=st.integers(0, 2**16))
def test_fkaconv_property_cuda_matches_cpu(B, N, M, K, Cin, use_lengths, training, seed):
    x, pos, support, idx, lengths, slen, lcp = random_case(seed, B, N, M, K, Cin, 3, use_lengths, True)
    results = []
    for dev in ("cpu", "cuda"):
        module = lcp.to(dev)
        leaves = [t.to(dev).requires_grad_() for t in (x, pos, support)]
        out, r = fkaconv(*leaves, idx.to(dev), reference.lcp_weights(module),
                         lengths=None if lengths is None else lengths.to(dev),
                         support_lengths=None if slen is None else slen.to(dev), training=training)
        grads = torch.autograd.grad(out.square().sum(), leaves + [p for p in module.parameters() if p.requires_grad])
        results.append([t.cpu() for t in [out, r, *grads]])
    for a, b in zip(*results):
        # atol 1e-9 as the CPU property test: position gradients that cancel to ~0 (N = 1: every neighbour is the
        # same point) differ by ~1e-10 between summation orders
        assert_close(b, a, rtol=1e-9, atol=1e-9)


# ---- sample_support -------------------------------------------------------------------------------------------
@given(B=st.integers(1, 3), N=st.integers(0, 60), n=st.integers(0, 70), method=st.sampled_from(["quantized", "random",
                                                                                                "fps"]),
       use_lengths=st.booleans(), with_nan=st.booleans(), seed=st.integers(0, 2**16))
def test_sample_support_properties(B, N, n, method, use_lengths, with_nan, seed):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(B, N, 3, generator=g, dtype=DT)
    if with_nan and N > 2:
        pts[0, 1, 2] = float("nan")
    lengths = torch.randint(0, N + 1, (B,), generator=g) if use_lengths else None
    ids = sample_support(pts, n, lengths=lengths, method=method, seed=seed)
    assert ids.shape == (B, n) and ids.dtype == torch.int64
    assert torch.equal(ids, sample_support(pts, n, lengths=lengths, method=method, seed=seed))  # deterministic
    valid = torch.isfinite(pts).all(2)
    if lengths is not None:
        valid &= torch.arange(N) < lengths[:, None]
    for b in range(B):
        count = min(n, int(valid[b].sum()))
        picked = ids[b, :count]
        assert (ids[b, count:] == -1).all()  # exactly min(n, #valid) picks, then -1
        assert (picked >= 0).all() and valid[b, picked].all()  # a subset of the valid points
        assert picked.unique().numel() == count  # without repetition


@given(seed=st.integers(0, 2**16), sizes=st.lists(st.integers(1, 30), min_size=8, max_size=8))
def test_sample_support_quantized_covers_every_cluster(seed, sizes):
    # 8 tight clusters at the corners of a cube: the initial voxel (diagonal / sqrt(8)) puts each cluster in its
    # own voxel, so the 8 quantized picks cover all 8 clusters (uniform random picks usually miss some).
    g = torch.Generator().manual_seed(seed)
    corners = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=DT) * 0.9 + 0.05
    labels = torch.cat([torch.full((s,), c) for c, s in enumerate(sizes)])
    pts = corners[labels] + 0.01 * torch.rand(labels.numel(), 3, generator=g, dtype=DT)
    perm = torch.randperm(labels.numel(), generator=g)
    ids = sample_support(pts[perm][None], 8, method="quantized", seed=seed)[0]
    assert sorted(labels[perm][ids].tolist()) == list(range(8))


def test_sample_support_quantized_picks_distinct_voxels():
    # with more occupied voxels than picks, every pick comes from the first scan: one point per voxel
    pts = torch.rand(1, 3000, 3, generator=torch.Generator().manual_seed(0), dtype=DT)
    n = 64
    ids = sample_support(pts, n, method="quantized", seed=1)[0]
    voxel = float(torch.linalg.vector_norm(pts[0].amax(0) - pts[0].amin(0))) / math.sqrt(n)
    keys = torch.trunc(pts[0, ids] / voxel)
    assert keys.unique(dim=0).shape[0] == n
    assert not torch.equal(ids, sample_support(pts, n, method="quantized", seed=2)[0])  # the seed matters


def test_sample_support_errors():
    pts = torch.rand(2, 10, 3)
    with pytest.raises(ValueError, match=r"pointfusion::sample_support: points must be \[B, N, 3\]"):
        sample_support(pts[..., :2], 3)
    with pytest.raises(ValueError, match="pointfusion::sample_support: n must be an int >= 0, got -1"):
        sample_support(pts, -1)
    with pytest.raises(ValueError, match="pointfusion::sample_support: method must be one of"):
        sample_support(pts, 3, method="grid")
    with pytest.raises(ValueError, match=r"pointfusion::sample_support: lengths must lie in \[0, N\] = \[0, 10\]"):
        sample_support(pts, 3, lengths=torch.tensor([11, 2]))
    with pytest.raises(ValueError, match=r"pointfusion::sample_support: lengths must be int64 \[B\] = \[2\]"):
        sample_support(pts, 3, lengths=torch.tensor([1]))
