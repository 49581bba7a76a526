"""PointFusion model: shapes, point handling, scale equivariance, gradients, size, learning, compile."""
from __future__ import annotations

import pytest
import torch

import pointfusion
from pointfusion.models import PointFusion, PointFusionConfig


def small(**kw):
    return PointFusion(PointFusionConfig(width=0.25, **kw))


def perturb_depth_heads(model, scale=1e-2):
    """The fill model's depth heads start at zero, which blocks every gradient behind them in the first step;
    tests of gradient flow give them small random weights (as after a first optimizer step)."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for net in model.nets:
            for head in (net.depth0, net.refine[-1]):
                head.weight.copy_(torch.randn(head.weight.shape, generator=g) * scale)
    return model


def camera(B, H, W, f=None):
    f = f or 0.8 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    return K.expand(B, 3, 3).clone()


def points_in_view(B, N, K, H, W, depth=(1.0, 5.0), generator=None):
    u = torch.rand(B, N, generator=generator) * (W - 1)
    v = torch.rand(B, N, generator=generator) * (H - 1)
    z = depth[0] + torch.rand(B, N, generator=generator) * (depth[1] - depth[0])
    x = (u - K[:, 0, 2:3]) / K[:, 0, 0:1] * z
    y = (v - K[:, 1, 2:3]) / K[:, 1, 1:2] * z
    return torch.stack([x, y, z], -1)


def ragged_pair(H, W, N, n1):
    """The seeded small model (eval), two cameras and two clouds of N points in view, the second ragged
    (lengths N, n1)."""
    torch.manual_seed(0)
    model = small().eval()
    K = camera(2, H, W)
    return model, K, points_in_view(2, N, K, H, W), torch.tensor([N, n1])


@pytest.mark.parametrize("H,W", [(32, 48), (37, 53), (64, 64)])
@pytest.mark.parametrize("N", [0, 1, 2, 32])
def test_output_shapes(H, W, N):
    torch.manual_seed(0)
    model = small().eval()
    K = camera(2, H, W)
    out = model(torch.rand(2, 3, H, W), points_in_view(2, N, K, H, W), K)
    assert out["depth"].shape == (2, 1, H, W) and out["gate"].shape == (2, 1, H, W)
    assert len(out["multiscale"]) == 5
    ms = out["multiscale"]
    assert ms[0].shape[-2] >= H and ms[-1].shape[-2] == ms[0].shape[-2] // 16
    assert torch.isfinite(out["depth"]).all() and (out["depth"] > 0).all()
    assert ((out["gate"] > 0) & (out["gate"] < 1)).all()


def test_ragged_and_invalid_points_are_ignored():
    H, W = 32, 40
    model, K, pts, lengths = ragged_pair(H, W, 20, 7)
    ref = model(torch.rand(2, 3, H, W), pts, K, lengths=lengths)
    # append garbage: behind the camera, outside the image, NaN; and padding past the lengths
    bad = torch.tensor([[0.0, 0, -1], [100.0, 0, 1], [float("nan"), 0, 1]]).expand(2, 3, 3)
    torch.manual_seed(0)
    rgb = torch.rand(2, 3, H, W)
    ref = model(rgb, pts, K, lengths=lengths)["depth"]
    mixed = torch.cat([pts[:, :7], bad, pts[:, 7:]], 1)
    mixed[1, 10:] = 123.0  # sample 1: valid points are the first 7 (+ the 3 bad ones), rest is padding
    out = model(rgb, mixed, K, lengths=torch.tensor([23, 10]))["depth"]
    torch.testing.assert_close(out[1], ref[1], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("preset", ["fill", "paper"])
def test_points_given_twice_change_nothing(preset):
    # exact copies are dropped before the 3D branch (they would change its neighbourhoods: 1.5% on real frames)
    torch.manual_seed(0)
    model = perturb_depth_heads(small(**({} if preset == "fill" else {"prior": "none"}))).eval()
    H, W = 32, 40
    K = camera(2, H, W)
    pts = points_in_view(2, 30, K, H, W)
    rgb = torch.rand(2, 3, H, W)
    ref = model(rgb, pts, K, lengths=torch.tensor([30, 12]))["depth"]
    twice = torch.cat([pts, pts.flip(1)], 1)                # the copies in another order, after the originals
    lengths = torch.tensor([60, 60])
    twice[1, 12:30] = float("nan")                          # sample 1: its 12 points, then invalid ones, then copies
    twice[1, 30:48] = float("nan")
    out = model(rgb, twice, K, lengths=lengths)["depth"]
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("tie_break", [True, False])
def test_grid_points_moved_by_1um_change_little(monkeypatch, tie_break):
    """Points on a pixel lattice (what depth maps and projected LiDAR give) sit on half-pixel ties at the stride-2
    scales; the principal-point shift keeps a 1 um move from flipping their pixels (without it, it does)."""
    import pointfusion.models.pointfusion as pm

    if not tie_break:
        monkeypatch.setattr(pm, "TIE_BREAK_PX", (0.0, 0.0))
    torch.manual_seed(0)
    model = perturb_depth_heads(small(), scale=0.3).eval()
    H, W = 48, 64
    K = camera(1, H, W)
    v, u = torch.meshgrid(torch.arange(1.0, H, 4), torch.arange(1.0, W, 4), indexing="ij")  # odd columns, rows
    z = 2.0 + torch.rand(u.shape, generator=torch.Generator().manual_seed(1))  # no 3D kNN ties: pixel ties only
    pts = torch.stack([(u - K[0, 0, 2]) / K[0, 0, 0] * z, (v - K[0, 1, 2]) / K[0, 1, 1] * z, z], -1).reshape(1, -1, 3)
    rgb = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a = model(rgb, pts, K)["depth"]
        b = model(rgb, pts + torch.tensor([1e-6, 1e-6, 0.0]), K)["depth"]
    change = ((b - a).abs() / a).max().item()
    assert (change < 1e-3) if tie_break else (change > 1e-3), change


def test_repeats_marks_later_copies_only():
    from pointfusion.models.pointfusion import _repeats

    p = torch.tensor([[[1.0, 2, 3], [4, 5, 6], [1, 2, 3], [1, 2, 4], [4, 5, 6], [1, 2, 3]],
                      [[0.0, 0, 1], [0, 1, 0], [1, 0, 0], [0, 0, 1], [float("nan"), 0, 1], [float("nan"), 0, 1]]])
    assert _repeats(p).tolist() == [[False, False, True, False, True, True], [False, False, False, True, False, False]]


def test_scale_equivariance():
    torch.manual_seed(0)
    model = small().eval()
    H, W = 32, 32
    K = camera(1, H, W)
    pts = points_in_view(1, 50, K, H, W)
    rgb = torch.rand(1, 3, H, W)
    d1 = model(rgb, pts, K)["depth"]
    d10 = model(rgb, pts * 10, K)["depth"]
    torch.testing.assert_close(d10, d1 * 10, rtol=1e-4, atol=1e-4)  # only float rounding differs


@pytest.mark.parametrize("preset", ["fill", "paper"])
def test_gradients_reach_every_parameter(preset):
    torch.manual_seed(0)
    model = perturb_depth_heads(small()) if preset == "fill" else PointFusion.paper(width=0.25)
    model.train()
    H, W = 32, 32
    K = camera(2, H, W)
    out = model(torch.rand(2, 3, H, W), points_in_view(2, 40, K, H, W), K)
    loss = sum(d.mean() for d in out["multiscale"]) + out["gate"].mean()
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


def test_parameter_counts():
    full = PointFusion()
    n = sum(p.numel() for p in full.parameters())
    n3d = sum(p.numel() for name, p in full.named_parameters() if ".points." in name)
    assert 0.85 * 8.7e6 <= n <= 1.15 * 8.7e6, n
    assert 0.8e6 <= n3d <= 1.4e6, n3d
    no3d = PointFusion(use_3d_branch=False)
    assert sum(p.numel() for p in no3d.parameters()) == n - n3d


@pytest.mark.parametrize("nets", [2, 3, 6])
def test_number_of_fusion_nets(nets):
    model = small(num_fusion_nets=nets).eval()
    H, W = 64, 64
    K = camera(1, H, W)
    out = model(torch.rand(1, 3, H, W), points_in_view(1, 10, K, H, W), K)
    assert len(out["multiscale"]) == nets and out["depth"].shape == (1, 1, H, W)


def test_ablation_no_confidence():
    model = small(use_confidence=False).eval()
    K = camera(1, 32, 32)
    out = model(torch.rand(1, 3, 32, 32), points_in_view(1, 10, K, 32, 32), K)
    assert torch.equal(out["gate"], torch.ones_like(out["gate"]))


def test_eval_is_bitwise_reproducible():
    model = small().eval()
    K = camera(2, 32, 32)
    rgb, pts = torch.rand(2, 3, 32, 32), points_in_view(2, 30, K, 32, 32)
    a, b = model(rgb, pts, K)["depth"], model(rgb, pts, K)["depth"]
    assert torch.equal(a, b)


def test_bf16_autocast_cpu():
    model = small().eval()
    K = camera(1, 32, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(torch.rand(1, 3, 32, 32), points_in_view(1, 20, K, 32, 32), K)
    assert out["depth"].dtype == torch.float32 and torch.isfinite(out["depth"]).all()


@pytest.mark.parametrize("preset,ratio", [("paper", 0.75), ("fill", 0.9)])
def test_small_model_fits_one_synthetic_sample(preset, ratio):
    # the learning test: 60 Adam steps of the small variant on one 32 x 48 synthetic frame with 48 points bring the
    # depth RMSE to below `ratio` of its start (paper: seen 1.50 m -> 0.93 m on the 2-core CPU; the fill model
    # starts at the dense fill of the points, already far better, and must still improve on it)
    from pointfusion.data import SyntheticScenes, uniform_points
    from pointfusion.losses import multiscale_loss

    torch.manual_seed(0)
    frame = SyntheticScenes("indoor", (32, 48)).render([7])
    rgb, gt, K = frame["rgb"], frame["depth_exact"], frame["intrinsics"]
    pts, lengths = uniform_points(gt, K, 48, generator=torch.Generator().manual_seed(0))
    model = (small() if preset == "fill" else PointFusion.paper(width=0.25)).train()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    valid = gt > 0
    rmse = []
    for _ in range(61):
        out = model(rgb, pts, K, lengths=lengths)
        loss = multiscale_loss(out["multiscale"], gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        rmse.append(float(((out["depth"].detach() - gt)[valid] ** 2).mean().sqrt()))
    assert rmse[-1] < 0.75 * rmse[0], (rmse[0], rmse[-1])


@pytest.mark.parametrize("cap", [4096, 8])  # 8: more points than the 3D branch takes (the spread to every point)
@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last])  # channels-last: load_model's CPU
def test_compile_fullgraph(cap, layout):
    model = perturb_depth_heads(small(max_points_3d=cap)).eval().to(memory_format=layout)
    K = camera(1, 32, 32)
    rgb, pts = torch.rand(1, 3, 32, 32), points_in_view(1, 20, K, 32, 32)
    eager = model(rgb, pts, K)["depth"]
    compiled = torch.compile(model, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(compiled(rgb, pts, K)["depth"], eager, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("N", [0, 40])
def test_channels_last_matches_nchw(N):
    """The model moved to channels-last in eval mode (what load_model gives on the CPU) against the same weights in
    NCHW, and its feature maps stay channels-last (cat_channels). Training stays NCHW: there BatchNorm's batch
    statistics in channels-last differ by ~2e-4 relative (against 1e-5 between two NCHW convolution backends)."""
    torch.manual_seed(0)
    nchw = perturb_depth_heads(small()).eval()
    nhwc = small().eval()
    nhwc.load_state_dict(nchw.state_dict())
    nhwc.to(memory_format=torch.channels_last)
    H, W = 48, 64
    K = camera(2, H, W)
    rgb, pts = torch.rand(2, 3, H, W), points_in_view(2, N, K, H, W)
    seen = []
    nhwc.nets[0].inp.register_forward_pre_hook(lambda m, a: seen.append(a[0].is_contiguous(
        memory_format=torch.channels_last) and not a[0].is_contiguous()))
    with torch.no_grad():
        ref, out = nchw(rgb, pts, K), nhwc(rgb, pts, K)
    assert seen == [True]  # the finest Fusion-Net's input: no convolution converts its input back
    for key in ("depth", "gate", "fill"):
        torch.testing.assert_close(out[key], ref[key], rtol=1e-5, atol=1e-6)


def test_cat_channels_keeps_channels_last():
    from pointfusion.models.pointfusion import cat_channels

    cl = torch.channels_last
    a, depth, b = torch.rand(2, 8, 5, 7).contiguous(memory_format=cl), torch.rand(2, 1, 5, 7), torch.rand(2, 3, 5, 7)
    out = cat_channels([a, depth, b])  # a 1-channel map and an NCHW one after a channels-last one
    assert out.is_contiguous(memory_format=cl) and not out.is_contiguous()
    assert torch.equal(out, torch.cat([a, depth, b], 1))
    assert torch.cat([a, depth, b], 1).is_contiguous()  # what torch.cat alone gives (the reason for cat_channels)
    nchw = cat_channels([b, depth, a])  # an NCHW first map: plain torch.cat
    assert nchw.is_contiguous() and torch.equal(nchw, torch.cat([b, depth, a], 1))


def test_load_model_is_channels_last_on_the_cpu():
    model = pointfusion.load_model("pointfusion-small", device="cpu")
    w = model.stem_rgbd[0][0].weight
    assert w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous()


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("N", [0, 40])
def test_cuda_matches_cpu_forward_and_backward(N):
    """The whole model on CUDA (our CUDA kernels + cuDNN) against the CPU: outputs and every parameter gradient."""
    torch.manual_seed(0)
    cpu = perturb_depth_heads(small()).train()
    gpu = small().train().cuda()
    gpu.load_state_dict(cpu.state_dict())
    H, W = 48, 64
    K = camera(2, H, W)
    rgb, pts = torch.rand(2, 3, H, W), points_in_view(2, N, K, H, W)
    pts[1, N // 2:] = float("nan") if N else pts[1, N // 2:]  # ragged: half the second sample's points invalid
    torch.backends.cudnn.allow_tf32 = False
    torch.backends.cuda.matmul.allow_tf32 = False
    outs = []
    for model, dev in ((cpu, "cpu"), (gpu, "cuda")):
        out = model(rgb.to(dev), pts.to(dev), K.to(dev))
        loss = sum(d.log().mean() for d in out["multiscale"]) + out["gate"].mean()
        loss.backward()
        outs.append((out["depth"].detach().cpu(),
                     {n: None if p.grad is None else p.grad.cpu() for n, p in model.named_parameters()}))
    torch.testing.assert_close(outs[1][0], outs[0][0], rtol=1e-3, atol=1e-4)
    # Gradients through five BatchNorm'd Fusion-Nets: elementwise they differ where terms cancel (cuDNN and the CPU
    # sum in different orders), so compare each parameter's whole gradient by its relative L2 error.
    for name, g in outs[0][1].items():
        g_cuda = outs[1][1][name]
        assert (g is None) == (g_cuda is None), name  # N = 0: the point branches take no part on either device
        if g is not None:
            err = (g_cuda - g).norm() / g.norm().clamp_min(1e-12)
            assert err < 2e-2, f"{name}: relative L2 error {err:.2e}"  # seen: H100 1.0e-3, H200 5.5e-3


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_compile_fullgraph_bf16_autocast_cuda():
    """CUDA autocast runs matmuls in bf16; the intrinsics (and so the projections) must stay float32 under
    torch.compile too, where the ops' fake kernels see the dtypes the model passes."""
    model = small().cuda().eval()
    K = camera(1, 32, 48).cuda()
    rgb, pts = torch.rand(1, 3, 32, 48, device="cuda"), points_in_view(1, 20, K.cpu(), 32, 48).cuda()
    with torch.no_grad(), torch.autocast("cuda", dtype=torch.bfloat16):
        eager = model(rgb, pts, K)["depth"]
        compiled = torch.compile(model, fullgraph=True, backend="aot_eager")(rgb, pts, K)["depth"]
    torch.testing.assert_close(compiled, eager, rtol=2e-2, atol=2e-2)


# ---- the fill model and the paper preset ---------------------------------------------------------------------
def test_untrained_fill_model_is_the_fill():
    """Zero-initialised residual heads: before training the model's depth is exactly its dense fill (and the fill
    is the op's, at the padded grid, cropped)."""
    from pointfusion import ops

    H, W = 37, 53
    model, K, pts, lengths = ragged_pair(H, W, 60, 9)
    out = model(torch.rand(2, 3, H, W), pts, K, lengths=lengths)
    torch.testing.assert_close(out["depth"], out["fill"], rtol=1e-5, atol=0)
    from pointfusion.models.pointfusion import TIE_BREAK_PX

    K_tie = K.clone()
    K_tie[:, 0, 2] += TIE_BREAK_PX[0]
    K_tie[:, 1, 2] += TIE_BREAK_PX[1]
    fill = ops.densify(pts, K_tie, (48, 64), lengths=lengths, sectors=model.config.fill_sectors).depth[..., :H, :W]
    torch.testing.assert_close(out["fill"], fill, rtol=1e-5, atol=1e-6)
    for d in out["multiscale"]:
        assert torch.isfinite(d).all() and (d > 0).all()


def test_paper_preset():
    paper = PointFusion.paper(width=0.25)
    assert paper.config.prior == "none" and not paper.config.guidance and not paper.config.point_depth_feature
    assert PointFusionConfig.paper(width=0.5).width == 0.5
    # the paper's network keeps its parameter count; the fill model adds the guidance inputs (a few thousand)
    n_paper = sum(p.numel() for p in PointFusion.paper().parameters())
    n_fill = sum(p.numel() for p in PointFusion().parameters())
    assert 0.9 * 8.7e6 <= n_paper <= n_fill <= 1.1 * 8.7e6, (n_paper, n_fill)
    K = camera(1, 32, 32)
    out = paper.eval()(torch.rand(1, 3, 32, 32), points_in_view(1, 10, K, 32, 32), K)
    assert "fill" not in out and torch.isfinite(out["depth"]).all()


def test_config_from_dict_before_the_fill_model_is_the_paper():
    old = {k: v for k, v in PointFusionConfig(width=0.25).__dict__.items()
           if k not in PointFusionConfig.PAPER}
    cfg = PointFusionConfig.from_dict(old)
    assert cfg.prior == "none" and cfg.width == 0.25
    assert PointFusionConfig.from_dict({"prior": "fill", "channels": [8, 8, 8, 8, 8]}).channels == (8,) * 5
    with pytest.raises(ValueError, match="unknown field"):
        PointFusionConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="prior must be"):
        PointFusion(prior="linear")


def test_constructor_leaves_the_callers_config_alone():
    cfg = PointFusionConfig(width=0.25)
    PointFusion(cfg, use_confidence=False)
    assert cfg.use_confidence


@pytest.mark.parametrize("N", [20000, 100000])
def test_dense_inputs(N):
    """A full LiDAR scan / AR depth map: the fill uses every point, the 3D branch an evenly spread subset of
    max_points_3d; the output stays finite and within the range of the points."""
    torch.manual_seed(0)
    model = small().eval()
    H, W = 48, 64
    K = camera(1, H, W)
    pts = points_in_view(1, N, K, H, W, depth=(2.0, 4.0))
    with torch.no_grad():
        out = model(torch.rand(1, 3, H, W), pts, K)
    d = out["depth"]
    assert torch.isfinite(d).all() and d.min() >= 2.0 * (1 - 1e-4) and d.max() <= 4.0 * (1 + 1e-4)


def test_subset_for_the_3d_branch():
    model = small(max_points_3d=4)
    sub, n = model._subset_3d(torch.tensor([10, 3, 4]), 10)
    assert sub.tolist() == [[0, 2, 5, 7], [0, 1, 2, 3], [0, 1, 2, 3]] and n.tolist() == [4, 3, 4]
    assert model._subset_3d(torch.tensor([3]), 4) == (None, model._subset_3d(torch.tensor([3]), 4)[1])


def test_point_branch_spreads_the_subset_to_every_point():
    """Beyond max_points_3d, every pixel with a point gets the 3D features of its nearest subset point; with the
    subset being every point and spread the identity, the branch equals the plain path."""
    torch.manual_seed(0)
    branch = PointFusion(PointFusionConfig(width=0.25)).nets[0].points.eval()
    C, H, W, N = branch.conv1.in_channels - 1, 12, 16, 40
    feat = torch.rand(1, C, H, W)
    pix = torch.randperm(H * W)[:N].view(1, N)                      # one point per pixel
    xyz = torch.rand(1, N, 3)
    logz = torch.rand(1, N)

    def geometry(p):
        return p.transpose(1, 2).contiguous(), pointfusion.ops.knn(p, p, branch.conv1.neighbors).idx

    pos, idx = geometry(xyz)
    n = torch.tensor([N])
    with torch.no_grad():
        plain = branch(feat, pix, pos, idx, n, logz)
        ident = branch(feat, pix, pos, idx, n, logz, torch.arange(N).view(1, N), torch.arange(N).view(1, N))
        assert torch.equal(plain, ident)
        sub = torch.arange(0, N, 4).view(1, -1)                      # every 4th point
        M = sub.shape[1]
        pos_s, idx_s = geometry(xyz[:, ::4])
        spread = pointfusion.ops.knn(xyz, xyz[:, ::4], 1).idx[..., 0]
        out = branch(feat, pix, pos_s, idx_s, torch.tensor([M]), logz[:, ::4], sub, spread)
        alone = branch(feat, pix[:, ::4], pos_s, idx_s, torch.tensor([M]), logz[:, ::4])
    hit = torch.zeros(H * W, dtype=torch.bool)
    hit[pix[0]] = True
    has = out.abs().sum(1).flatten() > 0
    assert torch.equal(has, hit)                                     # every point's pixel, and only those
    assert (alone.abs().sum(1).flatten() > 0).sum() == M             # the subset alone covers M pixels
    # a subset point keeps its own features; another point gets its nearest subset point's
    flat, flat_alone = out.flatten(2)[0], alone.flatten(2)[0]
    assert torch.equal(flat[:, pix[0, sub[0]]], flat_alone[:, pix[0, sub[0]]])
    j = 1
    assert torch.equal(flat[:, pix[0, j]], flat_alone[:, pix[0, 4 * spread[0, j]]])


def test_image_guidance_starts_as_the_network_without_it():
    """``image_guidance`` adds the image to every Fusion-Net's input with zero weights: a fresh model's image
    weights are zero, and a network grown from one without it (``load_grown_state_dict``) computes exactly what
    that one did, until training moves the image weights."""
    H, W = 37, 53
    model, K, pts, lengths = ragged_pair(H, W, 60, 9)
    perturb_depth_heads(model)
    grown = small(image_guidance=True).eval()
    for net in grown.nets:
        assert not net.inp[0].weight[:, -3:].any()
    grown.load_grown_state_dict(model.state_dict())
    rgb = torch.rand(2, 3, H, W)
    with torch.no_grad():
        torch.testing.assert_close(grown(rgb, pts, K, lengths=lengths)["depth"],
                                   model(rgb, pts, K, lengths=lengths)["depth"], rtol=0, atol=0)
        for net in grown.nets:
            net.inp[0].weight[:, -3:].normal_(0, 0.1)
        a = grown(rgb, pts, K, lengths=lengths)["depth"]
        b = grown(torch.full_like(rgb, 0.5), pts, K, lengths=lengths)["depth"]
    assert (a - b).abs().max() > 1e-4  # the image now reaches the depth
    with pytest.raises(RuntimeError, match="size mismatch"):
        PointFusion(PointFusionConfig(width=0.5, image_guidance=True)).load_grown_state_dict(model.state_dict())
