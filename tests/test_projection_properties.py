"""Property tests (hypothesis) of the projection, sparse-depth, scatter and gather ops against the references:
random shapes, cameras, lengths, crowded pixels and dropped points."""
from __future__ import annotations

import pytest
import torch

from pointfusion import reference
from pointfusion.ops import gather_from_image, project_points, scatter_to_image, sparse_depth

from samples import camera, rigid, scene_points

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, strategies as st  # noqa: E402

def _pix(g, B, N, P):
    pix = torch.randint(-1, P, (B, N), generator=g)
    return torch.where(torch.rand(B, N, generator=g) < 0.3, -1, pix)


@given(B=st.integers(0, 3), N=st.integers(0, 60), H=st.integers(1, 12), W=st.integers(1, 12),
       seed=st.integers(0, 2**16), batched_k=st.booleans(), extr=st.sampled_from([None, "one", "batched"]),
       use_lengths=st.booleans())
def test_project_points_property_matches_reference(B, N, H, W, seed, batched_k, extr, use_lengths):
    g = torch.Generator().manual_seed(seed)
    p = scene_points(B, N, dtype=torch.float64, generator=g)
    K = camera(H, W, B=B if batched_k else None, dtype=torch.float64, generator=g, skew=0.2)
    E = None if extr is None else rigid(B if extr == "batched" else None, dtype=torch.float64, generator=g)
    L = torch.randint(0, N + 1, (B,), generator=g) if use_lengths else None
    pix, uv, depth = project_points(p, K, (H, W), lengths=L, extrinsics=E)
    ref = reference.project_points(p, K, (H, W), lengths=L, extrinsics=E)
    assert torch.equal(pix, ref[0]) and torch.equal(uv, ref[1]) and torch.equal(depth, ref[2])
    assert ((pix >= -1) & (pix < H * W)).all()
    inside = pix >= 0  # every placed point is in front, and its pixel is the nearest pixel centre
    assert (depth[inside] > 0).all()
    assert ((uv[inside] - torch.stack([pix[inside] % W, pix[inside] // W], -1)).abs() <= 0.5).all()


@given(B=st.integers(0, 3), N=st.integers(0, 80), H=st.integers(1, 6), W=st.integers(1, 6), seed=st.integers(0, 2**16),
       reduce=st.sampled_from(["min", "mean"]))
def test_sparse_depth_property_matches_reference(B, N, H, W, seed, reduce):
    g = torch.Generator().manual_seed(seed)
    pix = _pix(g, B, N, H * W)
    depth = torch.randn(B, N, generator=g, dtype=torch.float64) + 1   # some <= 0: ignored
    depth = torch.where(torch.rand(B, N, generator=g) < 0.2, depth.round(), depth)  # exact ties
    dm, mask = sparse_depth(pix, depth, (H, W), reduce=reduce)
    ref_dm, ref_mask = reference.sparse_depth(pix, depth, (H, W), reduce=reduce)
    assert torch.equal(mask, ref_mask)
    if reduce == "min":
        assert torch.equal(dm, ref_dm)
    else:
        torch.testing.assert_close(dm, ref_dm)


@given(B=st.integers(0, 3), C=st.integers(0, 10), N=st.integers(0, 80), H=st.integers(1, 6), W=st.integers(1, 6),
       seed=st.integers(0, 2**16), reduce=st.sampled_from(["sum", "mean", "max"]))
def test_scatter_gather_property_matches_reference(B, C, N, H, W, seed, reduce):
    g = torch.Generator().manual_seed(seed)
    pix = _pix(g, B, N, H * W)
    f = torch.randn(B, C, N, generator=g, dtype=torch.float64).round(decimals=1)   # ties for the max
    out = scatter_to_image(f, pix, (H, W), reduce=reduce)
    torch.testing.assert_close(out, reference.scatter_to_image(f, pix, (H, W), reduce=reduce))
    img = torch.randn(B, C, H, W, generator=g, dtype=torch.float64)
    assert torch.equal(gather_from_image(img, pix), reference.gather_from_image(img, pix))
    # adjointness: <scatter_sum(f), img> == <f, gather(img)>
    lhs = (scatter_to_image(f, pix, (H, W)) * img).sum()
    rhs = (f * gather_from_image(img, pix)).sum()
    torch.testing.assert_close(lhs, rhs)


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@given(B=st.integers(0, 3), C=st.integers(1, 20), N=st.integers(0, 3000), H=st.integers(1, 40), W=st.integers(1, 40),
       seed=st.integers(0, 2**16), dtype=st.sampled_from([torch.float32, torch.float64, torch.bfloat16]))
def test_property_cuda_matches_cpu(B, C, N, H, W, seed, dtype):
    g = torch.Generator().manual_seed(seed)
    pix = _pix(g, B, N, H * W)
    f = torch.randn(B, C, N, generator=g).to(dtype)
    for reduce in ("sum", "mean", "max"):
        assert torch.equal(scatter_to_image(f, pix, (H, W), reduce=reduce),
                           scatter_to_image(f.cuda(), pix.cuda(), (H, W), reduce=reduce).cpu())
    img = torch.randn(B, C, H, W, generator=g).to(dtype)
    assert torch.equal(gather_from_image(img, pix), gather_from_image(img.cuda(), pix.cuda()).cpu())
    if dtype != torch.bfloat16:
        depth = torch.rand(B, N, generator=g).to(dtype) * 10
        for reduce in ("min", "mean"):
            a, b = sparse_depth(pix, depth, (H, W), reduce=reduce), sparse_depth(pix.cuda(), depth.cuda(), (H, W),
                                                                                 reduce=reduce)
            assert torch.equal(a.depth_map, b.depth_map.cpu()) and torch.equal(a.mask, b.mask.cpu())
        p = scene_points(B, N, dtype=dtype, generator=g)
        K = camera(H, W, B=B, dtype=dtype, generator=g)
        a = project_points(p, K, (H, W))
        b = project_points(p.cuda(), K.cuda(), (H, W))
        assert all(torch.equal(x, y.cpu()) for x, y in zip(a, b))
