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
