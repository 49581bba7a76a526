"""Shared input generators: the tests and the benchmarks draw the same cases (pytorch3d's pattern)."""
from __future__ import annotations

import os
from pathlib import Path

import torch

# The real RGB-D frames of docs/data.md ("Real evaluation frames"), not in the repository: the folder named by
# POINTFUSION_RGBD, by default shared/data/rgbd next to the checkout. The tests that read them skip without them.
REAL_FRAMES = Path(os.environ.get("POINTFUSION_RGBD",
                                  Path(__file__).resolve().parents[2] / "shared" / "data" / "rgbd"))
REAL_FRAMES_MISSING = "the real frames of docs/data.md are not there (set POINTFUSION_RGBD)"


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


# ---- projection, sparse depth, scatter, gather --------------------------------------------------------------------
def camera(H: int, W: int, *, B=None, dtype=torch.float32, device="cpu", generator=None, skew: float = 0.0):
    """Intrinsics of an H x W grid with a ~70 degree horizontal field of view: [3, 3], or [B, 3, 3] with a small
    random change per batch."""
    f = 0.7 * W
    K = torch.tensor([[f, skew, (W - 1) / 2], [0.0, 1.05 * f, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    if B is not None:
        K = K * (1 + 0.05 * torch.rand(B, 3, 3, generator=generator, dtype=torch.float64))
        K[:, 2] = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        K[:, 1, 0] = 0.0
    return K.to(dtype).to(device)


def rigid(B=None, *, dtype=torch.float32, device="cpu", generator=None, angle: float = 0.3):
    """World -> camera transforms [4, 4] (or [B, 4, 4]): a random rotation of up to `angle` rad and a small shift."""
    n = 1 if B is None else B
    axis = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    axis = axis / axis.norm(dim=1, keepdim=True)
    theta = angle * torch.rand(n, 1, 1, generator=generator, dtype=torch.float64)
    S = torch.zeros(n, 3, 3, dtype=torch.float64)
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    S = S - S.transpose(1, 2)
    R = torch.eye(3, dtype=torch.float64) + theta.sin() * S + (1 - theta.cos()) * (S @ S)  # Rodrigues
    E = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    E[:, :3, :3] = R
    E[:, :3, 3] = 0.2 * torch.randn(n, 3, generator=generator, dtype=torch.float64)
    return (E[0] if B is None else E).to(dtype).to(device)


def scene_points(B: int, N: int, *, dtype=torch.float32, device="cpu", generator=None, behind: float = 0.1,
                 spread: float = 1.2):
    """[B, N, 3] points mostly in front of a camera at the origin (z in [0.5, 10]); a fraction `behind` has
    z <= 0, and |x|, |y| reach past the field of view so that some points fall outside the grid."""
    z = 0.5 + 9.5 * torch.rand(B, N, generator=generator, dtype=torch.float64)
    z = torch.where(torch.rand(B, N, generator=generator) < behind, -z, z)
    xy = spread * (2 * torch.rand(B, N, 2, generator=generator, dtype=torch.float64) - 1) * z.abs().unsqueeze(-1)
    return torch.cat([xy, z.unsqueeze(-1)], -1).to(dtype).to(device)


def sample_inputs_project_points(device="cpu", dtype=torch.float32, requires_grad=False):
    """(points, intrinsics, extrinsics, lengths, H, W) cases: ragged clouds with garbage padding and an empty
    cloud, non-finite points, points behind the camera, exactly on pixel borders and at z = 0, per-batch K with
    skew, world-frame points with extrinsics [B, 4, 4] and [4, 4], N = 0, B = 0."""
    g = torch.Generator().manual_seed(4321)
    kw = dict(dtype=dtype, device=device, generator=g)
    cases = []
    # ragged camera-frame clouds, one K for all, garbage padding (NaN / -1e3), an empty cloud
    pts = scene_points(4, 60, **kw)
    lengths = torch.tensor([60, 0, 17, 41], device=device)
    pad = torch.arange(60, device=device).view(1, 60) >= lengths.view(4, 1)
    pts = torch.where(pad.unsqueeze(-1), torch.full_like(pts, float("nan")), pts)
    pts[3, 50:] = -1e3
    cases.append((pts, camera(12, 16, **kw), None, lengths, 12, 16))
    # non-finite points inside the cloud, z = 0, points exactly on pixel borders (u = i + 0.5 -> pixel i + 1)
    pts = scene_points(2, 40, **kw)
    pts[0, 3, 0], pts[0, 4, 1], pts[0, 5, 2], pts[1, 6, 2] = float("nan"), float("inf"), float("-inf"), 0.0
    K = torch.tensor([[2.0, 0, 0], [0, 2.0, 0], [0, 0, 1]], dtype=dtype, device=device)
    border = torch.tensor([[1.25, 0.75, 1.0], [-0.25, -0.25, 1.0], [3.75, 2.25, 1.0], [4.0, 1.0, 2.0]],
                          dtype=dtype, device=device)  # u, v = 2.5, 1.5 / -0.5, -0.5 / 7.5, 4.5 / 4, 1
    pts[1, :4] = border
    cases.append((pts, K, None, None, 5, 8))
    # world frame: per-batch K with skew and per-batch extrinsics
    pts = scene_points(3, 50, **kw)
    cases.append((pts, camera(9, 13, B=3, skew=0.4, **kw), rigid(3, **kw), None, 9, 13))
    # one extrinsics for the batch, lengths, a tall grid
    pts = scene_points(2, 30, **kw)
    cases.append((pts, camera(20, 6, **kw), rigid(**kw), torch.tensor([30, 12], device=device), 20, 6))
    # empty inputs
    cases.append((scene_points(2, 0, **kw), camera(4, 4, **kw), None, None, 4, 4))
    cases.append((scene_points(0, 5, **kw), camera(4, 4, **kw), rigid(**kw), None, 4, 4))
    out = []
    for p, K, E, L, H, W in cases:
        if requires_grad:
            p = torch.nan_to_num(p, nan=0.5, posinf=2.0, neginf=-2.0)
            p = torch.where(p[..., 2:3] == 0, p + torch.tensor([0.0, 0.0, 0.25], dtype=dtype, device=device), p)
            p, K = p.detach().requires_grad_(), K.detach().requires_grad_()
            E = None if E is None else E.detach().requires_grad_()
        out.append((p, K, E, L, H, W))
    return out


def collide_pix(B: int, N: int, P: int, *, device="cpu", generator=None, dropped: float = 0.2):
    """[B, N] int64 pixel indices with many points per pixel (N >> P possible) and a fraction `dropped` of -1."""
    pix = torch.randint(0, P, (B, N), generator=generator)
    pix = torch.where(torch.rand(B, N, generator=generator) < dropped, -1, pix)
    return pix.to(device)


def sample_inputs_sparse_depth(device="cpu", dtype=torch.float32, requires_grad=False):
    """(pix, depth, H, W) cases: crowded pixels, exact depth ties, non-finite / zero / negative depths, dropped
    points, a projection of a scene, N = 0, B = 0."""
    g = torch.Generator().manual_seed(99)
    cases = []
    pix = collide_pix(3, 80, 6 * 5, device=device, generator=g)
    depth = (0.5 + 10 * torch.rand(3, 80, generator=g, dtype=torch.float64)).to(dtype).to(device)
    depth[0, 1:4] = depth[0, 0]          # equal depths ...
    pix[0, 0:4] = 7                      # ... in one pixel
    depth[1, 0], depth[1, 1], depth[1, 2], depth[1, 3] = float("nan"), float("inf"), 0.0, -2.0
    pix[1, 0:4] = 3                      # invalid depths only in pixel 3 of batch 1: it stays empty
    cases.append((pix, depth, 6, 5))
    pts = scene_points(2, 200, dtype=dtype, device=device, generator=g)
    pix, _, depth = sample_project(pts, camera(10, 14, dtype=dtype, device=device), 10, 14)
    cases.append((pix, depth, 10, 14))
    cases.append((torch.zeros(2, 0, dtype=torch.int64, device=device), torch.zeros(2, 0, dtype=dtype, device=device),
                  3, 4))
    cases.append((torch.zeros(0, 5, dtype=torch.int64, device=device), torch.zeros(0, 5, dtype=dtype, device=device),
                  3, 4))
    if requires_grad:
        cases = [(p, torch.nan_to_num(d, nan=1.0, posinf=2.0).detach().requires_grad_(), H, W) for p, d, H, W in cases]
    return cases


def sample_project(points, K, H, W):
    """The (pix, uv, depth) of the reference projection, for cases that need realistic pixels."""
    from pointfusion import reference

    return reference.project_points(points, K, (H, W))


def sample_inputs_scatter(device="cpu", dtype=torch.float32, requires_grad=False):
    """(features, pix, H, W) cases: crowded pixels with exact feature ties, dropped points, C = 1 and C = 11 (not a
    multiple of the CUDA channel group), more points than pixels, N = 0, B = 0, C = 0."""
    g = torch.Generator().manual_seed(7)
    cases = []
    for B, C, N, H, W in [(3, 11, 70, 4, 5), (2, 1, 200, 3, 3), (1, 9, 40, 16, 20)]:
        f = torch.randn(B, C, N, generator=g, dtype=torch.float64).to(dtype).to(device)
        pix = collide_pix(B, N, H * W, device=device, generator=g)
        cases.append((f, pix, H, W))
    f, pix = cases[0][0], cases[0][1]
    pix[0, :3] = 5
    f[0, :, 1] = f[0, :, 0]   # a two-way tie for the maximum (or not) in pixel 5
    f[0, :, 2] = f[0, :, 0] - 1
    cases.append((torch.zeros(2, 3, 0, dtype=dtype, device=device), torch.zeros(2, 0, dtype=torch.int64, device=device),
                  3, 4))
    cases.append((torch.zeros(0, 3, 5, dtype=dtype, device=device), torch.zeros(0, 5, dtype=torch.int64, device=device),
                  3, 4))
    cases.append((torch.zeros(2, 0, 5, dtype=dtype, device=device), collide_pix(2, 5, 12, device=device, generator=g),
                  3, 4))
    if requires_grad:
        cases = [(f.detach().requires_grad_(), pix, H, W) for f, pix, H, W in cases]
    return cases


def sample_inputs_gather(device="cpu", dtype=torch.float32, requires_grad=False):
    """(image, pix) cases: contiguous, channels-last, cropped, channel-sliced and expanded images, a 1 x 1 and a
    1-wide grid, dropped points, N = 0, B = 0."""
    g = torch.Generator().manual_seed(11)
    cases = []
    img = torch.randn(3, 6, 7, 9, generator=g, dtype=torch.float64).to(dtype).to(device)
    pix = collide_pix(3, 50, 63, device=device, generator=g)
    cases.append((img, pix))
    cases.append((img.contiguous(memory_format=torch.channels_last), pix))
    big = torch.randn(2, 8, 10, 12, generator=g, dtype=torch.float64).to(dtype).to(device)
    cases.append((big[:, 1:6, 2:9, 3:11], collide_pix(2, 30, 56, device=device, generator=g)))   # crop: copied
    cases.append((big[:, 1:6], collide_pix(2, 30, 120, device=device, generator=g)))   # channel slice: in place
    cases.append((big[:1, :1].expand(2, 8, 10, 12), collide_pix(2, 30, 120, device=device, generator=g)))  # stride 0
    cases.append((torch.randn(2, 3, 1, 1, generator=g, dtype=torch.float64).to(dtype).to(device),
                  collide_pix(2, 4, 1, device=device, generator=g)))
    cases.append((torch.randn(1, 2, 5, 1, generator=g, dtype=torch.float64).to(dtype).to(device)
                  .contiguous(memory_format=torch.channels_last), collide_pix(1, 8, 5, device=device, generator=g)))
    cases.append((img, torch.zeros(3, 0, dtype=torch.int64, device=device)))
    cases.append((img[:0], torch.zeros(0, 4, dtype=torch.int64, device=device)))
    if requires_grad:
        cases = [(i.detach().requires_grad_(), p) for i, p in cases]
    return cases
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
