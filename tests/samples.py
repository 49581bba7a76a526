"""Shared input generators: the tests and the benchmarks draw the same cases (pytorch3d's pattern)."""
from __future__ import annotations

import torch


def ragged_clouds(B: int, N: int, D: int = 3, *, device="cpu", dtype=torch.float32, min_len: int = 0,
                  generator=None, scale: float = 1.0):
    """B clouds padded to N points with random lengths in [min_len, N]; padding filled with garbage (NaN and
    large values) so that any use of padded entries shows up in the results."""
    pts = torch.rand(B, N, D, generator=generator, dtype=torch.float64).to(dtype) * scale
    lengths = torch.randint(min_len, N + 1, (B,), generator=generator)
    pad = torch.arange(N).view(1, N) >= lengths.view(B, 1)
    garbage = torch.where(torch.rand(B, N, generator=generator) < 0.5, float("nan"), -1e3).to(dtype)
    pts = torch.where(pad.unsqueeze(-1), garbage.unsqueeze(-1).expand(B, N, D), pts)
    return pts.to(device), lengths.to(device)


def sample_inputs_knn(device="cpu", dtype=torch.float32, requires_grad=False):
    """(queries, points, queries_lengths, points_lengths, k) cases covering the op's contract: ragged lengths
    with an empty cloud and a cloud smaller than k, k = 1, duplicates, non-finite points, D != 3, large k."""
    g = torch.Generator().manual_seed(1234)
    cases = []

    # ragged batch, self queries, an empty cloud and a cloud smaller than k
    pts, lengths = ragged_clouds(4, 40, device=device, dtype=dtype, generator=g)
    lengths[0], lengths[1] = 0, 3
    cases.append((pts, pts, lengths, lengths, 8))
    # separate queries and points, k = 1, no lengths
    q, _ = ragged_clouds(2, 17, device=device, dtype=dtype, min_len=17, generator=g)
    p, _ = ragged_clouds(2, 33, device=device, dtype=dtype, min_len=33, generator=g)
    cases.append((q, p, None, None, 1))
    # duplicates (exact ties) and non-finite points inside the lengths
    p = torch.rand(1, 30, 3, generator=g, dtype=torch.float64).to(dtype)
    p[0, 10:20] = p[0, 0:10]
    p[0, 5, 1] = float("nan")
    p[0, 25, 2] = float("inf")
    cases.append((p.to(device), p.to(device), None, torch.tensor([28], device=device), 6))
    # D = 2 and D = 5, k > 8
    for D in (2, 5):
        q, ql = ragged_clouds(2, 25, D, device=device, dtype=dtype, min_len=1, generator=g)
        p, pl = ragged_clouds(2, 50, D, device=device, dtype=dtype, min_len=1, generator=g)
        cases.append((q, p, ql, pl, 12))
    # k larger than every bucket (the generic path), more than N
    q, _ = ragged_clouds(1, 9, device=device, dtype=dtype, min_len=9, generator=g)
    p, _ = ragged_clouds(1, 70, device=device, dtype=dtype, min_len=70, generator=g)
    cases.append((q, p, None, None, 80))
    out = []
    for q, p, ql, pl, k in cases:
        if requires_grad:
            # gradients are only finite where the inputs are: replace non-finite values for grad samples
            same = p is q
            q = torch.nan_to_num(q, nan=0.5, posinf=2.0, neginf=-2.0).detach().requires_grad_()
            p = q if same else torch.nan_to_num(p, nan=0.5, posinf=2.0, neginf=-2.0).detach().requires_grad_()
        out.append((q, p, ql, pl, k))
    return out


def sample_inputs_fkaconv(device="cpu", dtype=torch.float64, Cin=4, seed=0):
    """(name, x [B, Cin, N], pos [B, 3, N], support [B, 3, M], idx [B, M, K], lengths, support_lengths) cases for
    pointfusion.ops.fkaconv / nn.FKAConv (channel-first): a dense batch (LightConvPoint's setting), a ragged batch
    with garbage padding, a cloud smaller than K (1 <= valid neighbours < K) and an empty cloud, and explicit
    neighbourhoods with missing entries, rows without any valid neighbour, a non-finite point inside the lengths
    and a non-finite support point."""
    from pointfusion.ops import knn

    g = torch.Generator().manual_seed(seed)
    cases = []

    def knn_idx(pos, support, k, lengths=None, support_lengths=None):
        return knn(support.transpose(1, 2).contiguous(), pos.transpose(1, 2).contiguous(), k,
                   queries_lengths=support_lengths, points_lengths=lengths).idx

    # dense: support points drawn from the points, exact kNN with self
    B, N, M, K = 2, 40, 12, 8
    pos = torch.rand(B, 3, N, generator=g, dtype=torch.float64).to(dtype)
    sid = torch.stack([torch.randperm(N, generator=g)[:M] for _ in range(B)])
    support = torch.gather(pos, 2, sid[:, None].expand(B, 3, M)).clone()
    cases.append(("dense", pos, support, knn_idx(pos, support, K), None, None))

    # ragged: garbage in the padding, a cloud of 5 < K points, an empty cloud; support = the first points
    B, N, M, K = 3, 30, 10, 8
    pts, _ = ragged_clouds(B, N, dtype=dtype, generator=g)
    lengths = torch.tensor([30, 5, 0])
    pad = torch.arange(N)[None] >= lengths[:, None]
    pts = torch.where(pad[..., None], pts, torch.rand(B, N, 3, generator=g, dtype=torch.float64).to(dtype))
    pos = pts.transpose(1, 2).contiguous()
    support = pos[:, :, :M].clone()
    support_lengths = lengths.clamp(max=M)
    cases.append(("ragged", pos, support, knn_idx(pos, support, K, lengths, support_lengths), lengths,
                  support_lengths))

    # explicit neighbourhoods: missing entries, rows with 1 or 0 valid entries, non-finite point and support point
    B, N, M, K = 2, 25, 9, 6
    pos = torch.rand(B, 3, N, generator=g, dtype=torch.float64).to(dtype)
    support = torch.rand(B, 3, M, generator=g, dtype=torch.float64).to(dtype)
    idx = torch.randint(0, N, (B, M, K), generator=g)
    idx[torch.rand(B, M, K, generator=g) < 0.3] = -1
    idx[0, 0] = -1          # no valid neighbour
    idx[0, 1, 1:] = -1      # one valid neighbour
    idx[1, 2, :] = 7        # duplicated neighbour (ties in the max-pools)
    pos[0, 1, 3] = float("nan")  # invalid point inside the lengths
    support[1, 0, 4] = float("inf")  # invalid support point
    cases.append(("missing", pos, support, idx, torch.tensor([25, 20]), None))

    out = []
    for name, pos, support, idx, lengths, support_lengths in cases:
        x = torch.randn(pos.shape[0], Cin, pos.shape[2], generator=g, dtype=torch.float64).to(dtype)
        out.append((name, x.to(device), pos.to(device), support.to(device), idx.to(device),
                    None if lengths is None else lengths.to(device),
                    None if support_lengths is None else support_lengths.to(device)))
    return out
