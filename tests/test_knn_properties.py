"""Property tests of pointfusion.ops.knn (hypothesis): random shapes, lengths and k against the reference."""
from __future__ import annotations

import pytest
import torch

from pointfusion import reference
from pointfusion.ops import knn

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, strategies as st  # noqa: E402

@given(B=st.integers(0, 3), M=st.integers(0, 20), N=st.integers(0, 40), D=st.integers(1, 4), k=st.integers(1, 20),
       seed=st.integers(0, 2**16), use_lengths=st.booleans())
def test_knn_property_matches_reference(B, M, N, D, k, seed, use_lengths):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, M, D, generator=g, dtype=torch.float64)
    p = torch.randn(B, N, D, generator=g, dtype=torch.float64)
    ql = torch.randint(0, M + 1, (B,), generator=g) if use_lengths else None
    pl = torch.randint(0, N + 1, (B,), generator=g) if use_lengths else None
    dist, idx = knn(q, p, k, queries_lengths=ql, points_lengths=pl)
    ref_dist, ref_idx = reference.knn(q, p, k, queries_lengths=ql, points_lengths=pl)
    assert torch.equal(idx, ref_idx)
    torch.testing.assert_close(dist, ref_dist)
    # every found neighbour is a valid point of its own cloud, each listed once
    if pl is not None and idx.numel():
        assert (idx < pl.view(B, 1, 1).clamp_min(0)).logical_or(idx == -1).all()
    found = idx[idx >= 0]
    assert found.numel() == 0 or found.max() < N


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@given(B=st.integers(0, 3), M=st.integers(0, 300), N=st.integers(0, 1200), D=st.sampled_from([2, 3, 4]),
       k=st.integers(1, 70), seed=st.integers(0, 2**16))
def test_knn_property_cuda_matches_cpu(B, M, N, D, k, seed):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(B, M, D, generator=g, dtype=torch.float64)
    p = torch.rand(B, N, D, generator=g, dtype=torch.float64)
    ql = torch.randint(0, M + 1, (B,), generator=g)
    pl = torch.randint(0, N + 1, (B,), generator=g)
    cpu = knn(q, p, k, queries_lengths=ql, points_lengths=pl)
    gpu = knn(q.cuda(), p.cuda(), k, queries_lengths=ql.cuda(), points_lengths=pl.cuda())
    assert torch.equal(gpu.idx.cpu(), cpu.idx)
    torch.testing.assert_close(gpu.dist.cpu(), cpu.dist)
