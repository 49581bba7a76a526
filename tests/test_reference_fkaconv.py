"""Tests of the FKAConv references in pointfusion.reference: the LightConvPoint FKAConv oracle
(reference.lightconvpoint) and the masked fkaconv reference. CPU, float64, a few seconds. The support sampler's
reference: test_reference_sampling.py."""
import copy

import pytest
import torch
from torch.testing import assert_close

from pointfusion.reference import (
    LCPFKAConv,
    fkaconv,
    lcp_gather,
    lcp_weights,
    sample_support,
)

from fkaconv_cases import ALPHA, BETA, DT, RADIUS0, leaves, make_lcp

NAN, INF = float("nan"), float("inf")


def knn_idx(pos, support, k):
    """Brute-force kNN, nearest first: pos [B, 3, N], support [B, 3, M] -> [B, M, k] int64."""
    d = (support.transpose(1, 2)[:, :, None] - pos.transpose(1, 2)[:, None]).square().sum(-1)
    return d.topk(k, largest=False).indices


def make_cloud(gen, B, N, M, K, cin):
    """Random clouds in the unit cube, support points drawn from the input points, exact kNN."""
    pos = torch.rand(B, 3, N, generator=gen, dtype=DT)
    x = torch.randn(B, cin, N, generator=gen, dtype=DT)
    sid = torch.stack([torch.randperm(N, generator=gen)[:M] for _ in range(B)])
    support = torch.gather(pos, 2, sid[:, None].expand(B, 3, M)).clone()
    return x, pos, support, knn_idx(pos, support, K)


def masked_max_distance(pos, support, idx):
    """Per support point, max distance to its valid (idx >= 0) neighbours: [B, M]."""
    r = (lcp_gather(pos, idx.clamp_min(0)) - support[..., None]).norm(dim=1)
    return r.masked_fill(idx < 0, 0.0).amax(2)


# --------------------------------------------------------------------------------------------------
# LCPFKAConv: the weight-compatibility oracle


def test_lcp_module_has_lightconvpoint_state_dict_layout():
    layer = LCPFKAConv(8, 32, 16, bias=True)
    shapes = {k: tuple(v.shape) for k, v in layer.state_dict().items()}
    assert shapes == {
        "norm_radius": (1,), "alpha": (1,), "beta": (1,),
        "cv.weight": (32, 8, 1, 16), "cv.bias": (32,),
        "fc1.weight": (16, 3, 1, 1), "fc2.weight": (16, 32, 1, 1), "fc3.weight": (16, 32, 1, 1),
        "bn1.weight": (16,), "bn1.bias": (16,), "bn2.weight": (16,), "bn2.bias": (16,),
    }
    assert isinstance(layer.norm_radius, torch.nn.Parameter) and not layer.norm_radius.requires_grad
    assert [float(getattr(layer, k).detach()) for k in ("norm_radius", "alpha", "beta")] == [1.0] * 3
    trainable = sum(p.numel() for p in LCPFKAConv(8, 32).parameters() if p.requires_grad)
    # alpha, beta 2 + fc1 16*3 + fc2, fc3 16*32 each + bn1, bn2 2*16 each = 1138; cv 16*Cin*Cout, bias=False
    assert trainable == 1138 + 16 * 8 * 32


# --------------------------------------------------------------------------------------------------
# fkaconv == LCPFKAConv when nothing is masked


@pytest.mark.parametrize("explicit_lengths", [False, True])
@pytest.mark.parametrize("bias", [False, True])
@pytest.mark.parametrize("training", [False, True])
def test_fkaconv_matches_lcp_forward_radius_and_gradients(training, bias, explicit_lengths):
    gen = torch.Generator().manual_seed(1)
    B, N, M, K, cin, cout = 2, 40, 12, 8, 4, 5
    x, pos, support, idx = make_cloud(gen, B, N, M, K, cin)
    g = torch.randn(B, cout, M, generator=gen, dtype=DT)
    lcp = make_lcp(cin, cout, bias).train(training)
    ref = copy.deepcopy(lcp)

    ins_lcp = leaves(x, pos, support)
    out_lcp = lcp(lcp_gather(ins_lcp[0], idx), lcp_gather(ins_lcp[1], idx), ins_lcp[2])
    (out_lcp * g).sum().backward()

    ins = leaves(x, pos, support)
    kw = {}
    if explicit_lengths:
        kw = {"lengths": torch.full((B,), N), "support_lengths": torch.full((B,), M)}
    weights = lcp_weights(ref)
    out, radius = fkaconv(*ins, idx, weights, training=training, **kw)
    (out * g).sum().backward()

    assert_close(out, out_lcp, rtol=1e-10, atol=1e-12)
    assert radius.shape == (1,) and not radius.requires_grad
    assert_close(radius, lcp.norm_radius.detach(), rtol=1e-12, atol=0)
    expected = RADIUS0
    if training:
        expected = 0.9 * RADIUS0 + 0.1 * float(masked_max_distance(pos, support, idx).mean())
    assert_close(float(radius), expected, rtol=1e-12, atol=0)
    assert float(weights["norm_radius"]) == RADIUS0  # inputs are not mutated

    for name, a, b in zip(("x", "pos", "support"), ins, ins_lcp):
        assert float(b.grad.abs().sum()) > 0
        assert_close(a.grad, b.grad, rtol=1e-9, atol=1e-12, msg=name)
    for (name, p), q in zip(ref.named_parameters(), lcp.parameters()):
        if not p.requires_grad:
            assert p.grad is None and q.grad is None, name
            continue
        assert float(q.grad.abs().sum()) > 0, name
        assert_close(p.grad, q.grad, rtol=1e-9, atol=1e-12, msg=name)


@pytest.mark.parametrize("training", [False, True])
def test_uniform_partial_neighbourhoods_match_lcp_on_truncated_idx(training):
    """Every row with the same Kv < K valid entries (in shuffled slots) == LCP with K = Kv."""
    gen = torch.Generator().manual_seed(2)
    B, N, M, K, kv = 2, 40, 12, 8, 5
    x, pos, support, idx = make_cloud(gen, B, N, M, K, 4)
    masked = torch.where(torch.arange(K) < kv, idx, -1)
    masked = torch.gather(masked, 2, torch.argsort(torch.rand(B, M, K, generator=gen), dim=2))
    lcp = make_lcp(4, 5, bias=True).train(training)
    ref = copy.deepcopy(lcp)

    out_lcp = lcp(lcp_gather(x, idx[..., :kv]), lcp_gather(pos, idx[..., :kv]), support)
    out, radius = fkaconv(x, pos, support, masked, lcp_weights(ref), training=training)
    assert_close(out, out_lcp, rtol=1e-10, atol=1e-12)
    assert_close(radius, lcp.norm_radius.detach(), rtol=1e-12, atol=0)


# --------------------------------------------------------------------------------------------------
# Masking: padding, non-finite points, missing neighbours


def ragged_case(gen, cin):
    """Two clean clouds (30 and 22 points, 10 and 7 support points, 1..K valid neighbours per row)
    and the same batch padded to N=36, M=12 with garbage, NaN and inf, and with masked neighbour
    slots pointing at padded or out-of-range indices instead of -1."""
    n, m, K, Np, Mp = [30, 22], [10, 7], 8, 36, 12
    clean = []
    for nb, mb in zip(n, m):
        x, pos, sup, idx = make_cloud(gen, 1, nb, mb, K, cin)
        keep = torch.randint(1, K + 1, (1, mb, 1), generator=gen)
        keep[0, 0] = 1
        keep[0, 1] = K
        clean.append((x, pos, sup, torch.where(torch.arange(K) < keep, idx, -1)))

    x_p = torch.randn(2, cin, Np, generator=gen, dtype=DT) * 1e3
    pos_p = torch.randn(2, 3, Np, generator=gen, dtype=DT) * 1e3
    sup_p = torch.randn(2, 3, Mp, generator=gen, dtype=DT) * 1e3
    x_p[:, 0, -1] = NAN
    pos_p[:, 1, -2] = NAN
    pos_p[:, :, -3] = INF
    sup_p[:, 2, -1] = NAN
    idx_p = torch.randint(-2, Np + 3, (2, Mp, K), generator=gen)
    for b, (x, pos, sup, idx) in enumerate(clean):
        nb, mb = n[b], m[b]
        x_p[b, :, :nb] = x[0]
        pos_p[b, :, :nb] = pos[0]
        sup_p[b, :, :mb] = sup[0]
        junk = torch.randint(nb, Np + 3, (mb, K), generator=gen)  # padded or out of range
        idx_p[b, :mb] = torch.where(idx[0] >= 0, idx[0], junk)
    return clean, (x_p, pos_p, sup_p, idx_p), torch.tensor(n), torch.tensor(m)


def test_padding_invariance_eval_forward_and_gradients():
    gen = torch.Generator().manual_seed(3)
    clean, (x_p, pos_p, sup_p, idx_p), n, m = ragged_case(gen, cin=3)
    layer_p = make_lcp(3, 4, bias=True)
    layer_c = copy.deepcopy(layer_p)
    g = torch.randn(2, 4, 12, generator=gen, dtype=DT)

    ins_p = leaves(x_p, pos_p, sup_p)
    out_p, radius = fkaconv(*ins_p, idx_p, lcp_weights(layer_p), lengths=n, support_lengths=m)
    (out_p * g).sum().backward()
    assert float(radius) == RADIUS0

    for b, (x, pos, sup, idx) in enumerate(clean):
        nb, mb = int(n[b]), int(m[b])
        ins = leaves(x, pos, sup)
        out, _ = fkaconv(*ins, idx, lcp_weights(layer_c))
        (out * g[b:b + 1, :, :mb]).sum().backward()

        assert_close(out_p[b, :, :mb], out[0], rtol=1e-10, atol=1e-12)
        assert (out_p[b, :, mb:] == 0).all()  # no bias on padded rows either
        for name, t_p, t, size in zip(("x", "pos", "support"), ins_p, ins, (nb, nb, mb)):
            assert_close(t_p.grad[b, :, :size], t.grad[0], rtol=1e-9, atol=1e-12, msg=name)
            assert (t_p.grad[b, :, size:] == 0).all(), name
    for (name, p), q in zip(layer_p.named_parameters(), layer_c.parameters()):
        if p.requires_grad:
            assert_close(p.grad, q.grad, rtol=1e-9, atol=1e-12, msg=name)


def test_padding_invariance_training_radius():
    """Training changes only R: R is the batch mean over valid support points of their max valid
    distance, and each sample then equals its unpadded eval-mode run with the updated R."""
    gen = torch.Generator().manual_seed(4)
    clean, (x_p, pos_p, sup_p, idx_p), n, m = ragged_case(gen, cin=3)
    layer = make_lcp(3, 4, bias=True)
    out_p, radius = fkaconv(x_p, pos_p, sup_p, idx_p, lcp_weights(layer), lengths=n,
                            support_lengths=m, training=True)

    maxima = torch.cat([masked_max_distance(pos, sup, idx)[0] for _, pos, sup, idx in clean])
    assert_close(float(radius), 0.9 * RADIUS0 + 0.1 * float(maxima.mean()), rtol=1e-12, atol=0)

    with torch.no_grad():
        layer.norm_radius.copy_(radius)
    for b, (x, pos, sup, idx) in enumerate(clean):
        out, same = fkaconv(x, pos, sup, idx, lcp_weights(layer))
        assert_close(out_p[b, :, :int(m[b])], out[0], rtol=1e-10, atol=1e-12)
        assert (out_p[b, :, int(m[b]):] == 0).all()
        assert_close(same, radius)


@pytest.mark.parametrize("training", [False, True])
def test_non_finite_points_inside_lengths_are_excluded_like_padding(training):
    gen = torch.Generator().manual_seed(5)
    N, M, K = 30, 10, 8
    x, pos, sup, idx = make_cloud(gen, 1, N, M, K, 3)

    # Dirty cloud: 4 non-finite points inserted among the 30, one non-finite support point.
    bad = torch.tensor([3, 11, 17, 25])
    good = torch.tensor([i for i in range(N + 4) if i not in bad.tolist()])
    pos_d = torch.zeros(1, 3, N + 4, dtype=DT)
    pos_d[..., good] = pos
    pos_d[0, :, 3] = torch.tensor([NAN, 0.5, 0.5])
    pos_d[0, :, 11] = INF
    pos_d[0, :, 17] = torch.tensor([0.5, 0.5, -INF])
    pos_d[0, :, 25] = NAN
    x_d = torch.randn(1, 3, N + 4, generator=gen, dtype=DT)
    x_d[..., good] = x
    hit = torch.rand(1, M, K, generator=gen) < 0.3
    hit[..., 0] = False  # keep the support point itself as a valid neighbour
    idx_d = torch.where(hit, bad[torch.randint(0, 4, (1, M, K), generator=gen)], good[idx])
    idx_c = torch.where(hit, -1, idx)
    j = 4  # the non-finite support point, with valid-looking neighbours
    sup_d = torch.cat([sup[..., :j], torch.tensor([[[NAN], [0.5], [0.5]]], dtype=DT), sup[..., j:]], 2)
    idx_d = torch.cat([idx_d[:, :j], good[idx[:, :1]], idx_d[:, j:]], 1)
    rows = [i for i in range(M + 1) if i != j]

    layer_d = make_lcp(3, 4, bias=True)
    layer_c = copy.deepcopy(layer_d)
    ins_d = leaves(x_d, pos_d, sup_d)
    out_d, radius_d = fkaconv(*ins_d, idx_d, lcp_weights(layer_d), training=training)
    ins_c = leaves(x, pos, sup)
    out_c, radius_c = fkaconv(*ins_c, idx_c, lcp_weights(layer_c), training=training)
    g = torch.randn(1, 4, M, generator=gen, dtype=DT)
    (out_d[..., rows] * g).sum().backward()
    (out_c * g).sum().backward()

    assert_close(out_d[..., rows], out_c, rtol=1e-10, atol=1e-12)
    assert (out_d[..., j] == 0).all()
    assert_close(radius_d, radius_c, rtol=1e-12, atol=0)
    assert_close(ins_d[0].grad[..., good], ins_c[0].grad, rtol=1e-9, atol=1e-12)
    assert_close(ins_d[1].grad[..., good], ins_c[1].grad, rtol=1e-9, atol=1e-12)
    assert_close(ins_d[2].grad[..., rows], ins_c[2].grad, rtol=1e-9, atol=1e-12)
    assert (ins_d[0].grad[..., bad] == 0).all() and (ins_d[1].grad[..., bad] == 0).all()
    assert (ins_d[2].grad[..., j] == 0).all()


def test_variable_neighbour_counts_match_hand_computed_renormalisation():
    """Weights chosen so that y_m = sum over valid k of x_k * w_mk, with
    w_mk = Kv * sigmoid(-alpha r + beta) / (sum over valid k of sigmoid(...) + 1e-6)."""
    gen = torch.Generator().manual_seed(6)
    N, M, K = 25, 6, 6
    x, pos, sup, idx = make_cloud(gen, 1, N, M, K, 1)
    counts = torch.arange(1, M + 1)[None, :, None]  # row m has m + 1 valid neighbours
    idx = torch.where(torch.arange(K) < counts, idx, -1)
    # A padded point with NaN feature and coordinates, named by row 0's masked slots.
    x = torch.cat([x, torch.full((1, 1, 1), NAN, dtype=DT)], 2)
    pos = torch.cat([pos, torch.full((1, 3, 1), NAN, dtype=DT)], 2)
    idx[0, 0, 1:] = N

    layer = make_lcp(1, 1)
    with torch.no_grad():
        layer.bn2.weight.zero_()
        layer.bn2.bias.fill_(1.0)  # h2 == 1 on every valid entry
        layer.fc3.weight.zero_()
        layer.fc3.weight[:, 0] = 1.0  # A_s = ReLU(h2_0) * w = w
        layer.cv.weight.zero_()
        layer.cv.weight[0, 0, 0, 0] = 1.0  # y = sum_k x_k A_0k
    out, _ = fkaconv(x, pos, sup, idx, lcp_weights(layer), lengths=torch.tensor([N]))

    for mi in range(M):
        ks = [k for k in idx[0, mi].tolist() if 0 <= k < N]
        assert len(ks) == mi + 1
        r = (pos[0][:, ks] - sup[0][:, mi:mi + 1]).norm(dim=0)
        wt = torch.sigmoid(-ALPHA * r + BETA)
        w = len(ks) * wt / (wt.sum() + 1e-6)
        assert_close(out[0, 0, mi], (x[0, 0, ks] * w).sum(), rtol=1e-12, atol=1e-14)


def test_single_valid_entry_gives_affine_bias_and_empty_cloud_gives_zero():
    gen = torch.Generator().manual_seed(7)
    cin, cout = 3, 4
    x, pos, sup, idx = make_cloud(gen, 2, 10, 4, 5, cin)
    idx[0] = -1
    idx[0, 0, 2] = 7  # sample 0: one valid entry (support 0, neighbour 7)
    lengths = torch.tensor([10, 0])  # sample 1: empty cloud
    layer = make_lcp(cin, cout, bias=True)
    ins = leaves(x, pos, sup)
    out, radius = fkaconv(*ins, idx, lcp_weights(layer), lengths=lengths, training=True)
    out.square().sum().backward()

    with torch.no_grad():
        r = (pos[0, :, 7] - sup[0, :, 0]).norm()
        wt = torch.sigmoid(-ALPHA * r + BETA)
        w = wt / (wt + 1e-6)  # Kv = 1
        # One entry: variance 0, so each InstanceNorm returns its affine bias, whatever it is fed.
        h2 = torch.relu(layer.bn2.bias)
        a = torch.relu(layer.fc3.weight.flatten(1) @ torch.cat([h2, h2 * w])) * w
        feat = torch.outer(x[0, :, 7], a)  # [Cin, S]
        y = torch.einsum("ocs,cs->o", layer.cv.weight.squeeze(2), feat) + layer.cv.bias
    assert_close(out[0, :, 0], y, rtol=1e-12, atol=1e-14)
    assert (out[0, :, 1:] == 0).all() and (out[1] == 0).all()
    assert_close(float(radius), 0.9 * RADIUS0 + 0.1 * float(r), rtol=1e-12, atol=0)
    for t in ins:
        assert torch.isfinite(t.grad).all()
    assert (ins[0].grad[1] == 0).all()
    for p in layer.parameters():
        assert p.grad is None or torch.isfinite(p.grad).all()

    # A batch without any valid entry: all zeros, radius unchanged even in training.
    out0, radius0 = fkaconv(x, pos, sup, idx, lcp_weights(layer), lengths=torch.tensor([0, 0]),
                            training=True)
    assert (out0 == 0).all() and float(radius0) == RADIUS0


@pytest.mark.parametrize("N, K", [(0, 4), (10, 0)])
def test_degenerate_sizes_give_zeros(N, K):
    """No input point at all (N = 0, e.g. a batch of images without points) or no neighbour slot."""
    layer = make_lcp(3, 4, bias=True)
    x = torch.randn(2, 3, N, dtype=DT, requires_grad=True)
    pos = torch.rand(2, 3, N, dtype=DT)
    sup = torch.rand(2, 3, 5, dtype=DT)
    idx = torch.randint(-1, max(N, 1), (2, 5, K))
    out, radius = fkaconv(x, pos, sup, idx, lcp_weights(layer), training=True)
    assert out.shape == (2, 4, 5) and (out == 0).all() and float(radius) == RADIUS0
    out.sum().backward()
    assert x.grad.shape == x.shape and (x.grad == 0).all()


# --------------------------------------------------------------------------------------------------
# gradcheck


def small_masked_case():
    gen = torch.Generator().manual_seed(8)
    B, N, M, K, cin, cout = 2, 12, 6, 6, 2, 3  # M * K = 36
    x, pos, sup, idx = make_cloud(gen, B, N, M, K, cin)
    idx[0, 1, 3:] = -1
    idx[1, 2, 1:] = -1
    kw = {"lengths": torch.tensor([12, 10]), "support_lengths": torch.tensor([6, 5])}
    return x, pos, sup, idx, kw, make_lcp(cin, cout, bias=True, S=4)


@pytest.mark.parametrize("training", [False, True])
def test_gradcheck_features_and_weights(training):
    x, pos, sup, idx, kw, layer = small_masked_case()
    base = {k: (None if v is None else v.detach()) for k, v in lcp_weights(layer).items()}
    names = [k for k in base if k != "norm_radius"]
    wts = leaves(*(base[k] for k in names))

    def f(x, *wts):
        weights = dict(base, **dict(zip(names, wts)))
        return fkaconv(x, pos, sup, idx, weights, training=training, **kw)[0]

    assert torch.autograd.gradcheck(f, (x.clone().requires_grad_(), *wts))


def test_gradcheck_positions_with_alpha_zero():
    """The distances are detached (as in LCP), so finite differences on pos/support only match
    autograd when the output does not depend on them through the distance weights: alpha = 0."""
    x, pos, sup, idx, kw, layer = small_masked_case()
    with torch.no_grad():
        layer.alpha.zero_()
    weights = {k: (None if v is None else v.detach()) for k, v in lcp_weights(layer).items()}

    def f(pos, sup):
        return fkaconv(x, pos, sup, idx, weights, **kw)[0]

    assert torch.autograd.gradcheck(f, tuple(leaves(pos, sup)))


def test_input_errors():
    x, pos, sup, idx, kw, layer = small_masked_case()
    w = lcp_weights(layer)
    with pytest.raises(ValueError, match="fkaconv: idx must be int64"):
        fkaconv(x, pos, sup, idx.int(), w)
    with pytest.raises(ValueError, match="fkaconv: lengths must lie in"):
        fkaconv(x, pos, sup, idx, w, lengths=torch.tensor([13, 1]))
    with pytest.raises(ValueError, match="fkaconv: weights lacks"):
        fkaconv(x, pos, sup, idx, {k: v for k, v in w.items() if k != "beta"})
    with pytest.raises(ValueError, match="fkaconv: expected pos"):
        fkaconv(x, pos[:, :, :5], sup, idx, w)
    with pytest.raises(ValueError, match="fkaconv: expected fc1"):
        fkaconv(x, pos, sup, idx, dict(w, cv_weight=w["cv_weight"][:, :1]))
    pts = pos.transpose(1, 2)
    with pytest.raises(ValueError, match="sample_support: method"):
        sample_support(pts, 4, method="grid")
    with pytest.raises(ValueError, match=r"sample_support: points must be \[B, N, 3\]"):
        sample_support(pts[..., :2], 4)
    with pytest.raises(ValueError, match="sample_support: n must be"):
        sample_support(pts, -1)
