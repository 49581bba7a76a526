"""pointfusion.nn.FKAConv and pointfusion.ops.fkaconv, values and gradients: LightConvPoint compatibility (the
LCPFKAConv oracle), the masked variable-length contract (pointfusion.reference.fkaconv), edge cases,
determinism, autocast, the reference fallback, and the host overhead (read-backs, the autograd layer).
The ops' gradcheck/opcheck: test_fkaconv_ops.py; compile: test_fkaconv_compile.py; errors and registration:
test_fkaconv_errors.py; CUDA parity: test_fkaconv_cuda.py."""
from __future__ import annotations

import importlib

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion import reference
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from fkaconv_cases import AGG_ARGS, DT, STATS_ARGS, TOL, fkaconv_args, leaves, make_lcp, op_inputs, trainable
from samples import sample_inputs_fkaconv


# ---- LightConvPoint compatibility -----------------------------------------------------------------------------
def test_state_dict_matches_lightconvpoint_and_loads_strict():
    lcp = reference.LCPFKAConv(8, 32, 16, bias=True)
    ours = FKAConv(8, 32, 16, bias=True)
    assert {k: v.shape for k, v in ours.state_dict().items()} == {k: v.shape for k, v in lcp.state_dict().items()}
    ours.load_state_dict(lcp.state_dict(), strict=True)
    lcp2 = reference.LCPFKAConv(8, 32, 16, bias=True)
    lcp2.load_state_dict(ours.state_dict(), strict=True)  # and back
    for k, v in lcp.state_dict().items():
        assert torch.equal(ours.state_dict()[k], v) and torch.equal(lcp2.state_dict()[k], v)
    # norm_radius: a buffer (DDP broadcasts it, optimisers never see it) with LightConvPoint's key and shape
    assert "norm_radius" in dict(ours.named_buffers()) and "norm_radius" not in dict(ours.named_parameters())
    # docs/fkaconv.md#parameters-and-flops, + bias
    assert sum(p.numel() for p in ours.parameters()) == 1138 + 16 * 8 * 32 + 32
    assert "8, 32, kernel_size=16, neighbors=16, bias=True" in repr(ours)


def test_same_seed_same_init_as_lightconvpoint():
    torch.manual_seed(5)
    lcp = reference.LCPFKAConv(4, 6, 16)
    torch.manual_seed(5)
    ours = FKAConv(4, 6, 16)
    for k, v in lcp.state_dict().items():
        assert torch.equal(ours.state_dict()[k], v), k


@pytest.mark.parametrize("bias", [False, True])
@pytest.mark.parametrize("training", [False, True])
def test_module_matches_lightconvpoint(training, bias):
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv()[0]  # dense: every neighbour valid
    lcp = make_lcp(4, 5, bias).train(training)
    ours = FKAConv(4, 5, 16, neighbors=idx.shape[2], bias=bias).to(DT).train(training)
    ours.load_state_dict(lcp.state_dict(), strict=True)
    g = torch.randn(2, 5, support.shape[2], dtype=DT)

    a = leaves(x, pos, support)
    out_lcp = lcp(reference.lcp_gather(a[0], idx), reference.lcp_gather(a[1], idx), a[2])
    grads_lcp = torch.autograd.grad((out_lcp * g).sum(), a + trainable(lcp))
    b = leaves(x, pos, support)
    out = ours(*b, idx)
    grads = torch.autograd.grad((out * g).sum(), b + trainable(ours))

    assert_close(out, out_lcp, **TOL)
    assert_close(ours.norm_radius, lcp.norm_radius.detach(), rtol=1e-12, atol=0)
    if training:
        assert float(ours.norm_radius) != 0.3
    names = ["x", "pos", "support"] + [n for n, p in lcp.named_parameters() if p.requires_grad]
    assert names[3:] == [n for n, _ in ours.named_parameters()]
    for name, got, want in zip(names, grads, grads_lcp):
        assert float(want.abs().sum()) > 0, name
        assert_close(got, want, **TOL, msg=name)


def test_module_default_support_and_neighbourhoods():
    # support = pos, idx = kNN with self included (LightConvPoint's stride-1 setting)
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(2, 3, 30, generator=g, dtype=DT)
    x = torch.randn(2, 4, 30, generator=g, dtype=DT)
    ours = FKAConv(4, 5, neighbors=6).to(DT).eval()
    d = (pos.transpose(1, 2)[:, :, None] - pos.transpose(1, 2)[:, None]).square().sum(-1)
    idx = d.topk(6, largest=False).indices
    assert (idx[..., 0] == torch.arange(30)).all()
    lcp = reference.LCPFKAConv(4, 5).to(DT).eval()
    lcp.load_state_dict(ours.state_dict())
    assert_close(ours(x, pos), lcp(reference.lcp_gather(x, idx), reference.lcp_gather(pos, idx), pos), **TOL)
    lengths = torch.tensor([30, 12])
    ref, _ = reference.fkaconv(x, pos, pos, pointfusion.ops.knn(pos.transpose(1, 2), pos.transpose(1, 2), 6,
                                                                 queries_lengths=lengths,
                                                                 points_lengths=lengths).idx,
                               reference.lcp_weights(lcp), lengths=lengths, support_lengths=lengths)
    out = ours(x, pos, lengths=lengths)
    assert_close(out, ref, **TOL)
    assert (out[1, :, 12:] == 0).all()


# ---- the masked variable-length contract: against pointfusion.reference.fkaconv --------------------------------
@pytest.mark.parametrize("case", [c[0] for c in sample_inputs_fkaconv()])
@pytest.mark.parametrize("training", [False, True])
def test_fkaconv_matches_reference(case, training):
    name, x, pos, support, idx, lengths, slen = next(c for c in sample_inputs_fkaconv() if c[0] == case)
    lcp = make_lcp(4, 5, bias=True)
    weights = reference.lcp_weights(lcp)
    kw = dict(lengths=lengths, support_lengths=slen, training=training)
    g = torch.randn(x.shape[0], 5, support.shape[2], dtype=DT)
    clean = [torch.nan_to_num(t, nan=0.5, posinf=2.0) for t in (x, pos, support)]  # grads only at finite values

    a = leaves(*clean)
    out_ref, radius_ref = reference.fkaconv(*a, idx, weights, **kw)
    grads_ref = torch.autograd.grad((out_ref * g).sum(), a + trainable(lcp), allow_unused=True)
    b = leaves(*clean)
    out, radius = fkaconv(*b, idx, weights, **kw)
    grads = torch.autograd.grad((out * g).sum(), b + trainable(lcp), allow_unused=True)

    assert_close(out, out_ref, **TOL)
    assert_close(radius, radius_ref, rtol=1e-12, atol=0)
    assert radius.shape == (1,) and not radius.requires_grad
    for i, (got, want) in enumerate(zip(grads, grads_ref)):
        if want is None:
            assert got is None or not got.any(), i
        else:
            assert_close(got, want, **TOL, msg=f"grad {i}")
    # the non-finite originals give the same result: invalid values never reach an output
    out_raw, _ = fkaconv(x, pos, support, idx, weights, **kw)
    assert torch.isfinite(out_raw).all()
    if case != "missing":  # there nan_to_num changed an invalid point only, so both agree
        assert_close(out_raw, out, **TOL)


def test_fkaconv_partial_neighbourhoods_renormalise_to_valid_count():
    # 1 <= valid < K with -1 padding equals the same neighbourhoods truncated to their valid entries
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv()[0]
    weights = reference.lcp_weights(make_lcp(4, 5))
    short = idx[:, :, :5]
    padded = torch.cat([short, torch.full_like(idx[:, :, :3], -1)], 2)
    for training in (False, True):
        a, _ = fkaconv(x, pos, support, short, weights, training=training)
        b, _ = fkaconv(x, pos, support, padded, weights, training=training)
        assert_close(a, b, **TOL)


def test_fkaconv_degenerate_sizes():
    weights = reference.lcp_weights(make_lcp(3, 2))
    for B, N, M, K in [(0, 5, 4, 3), (2, 0, 4, 3), (2, 5, 0, 3), (2, 5, 4, 0)]:
        x, pos, support = torch.randn(B, 3, N, dtype=DT), torch.rand(B, 3, N, dtype=DT), torch.rand(B, 3, M, dtype=DT)
        idx = torch.randint(0, max(N, 1), (B, M, K)) if N else torch.full((B, M, K), -1)
        out, radius = fkaconv(x, pos, support, idx, weights, training=True)
        assert out.shape == (B, 2, M) and (out == 0).all()
        assert float(radius) == 0.3  # no valid neighbour: radius unchanged
    # a single valid entry in a sample: zero variance, the affine bias, finite gradients
    x, pos, support = torch.randn(1, 3, 4, dtype=DT), torch.rand(1, 3, 4, dtype=DT), torch.rand(1, 3, 2, dtype=DT)
    idx = torch.tensor([[[2, -1], [-1, -1]]])
    a = leaves(x, pos, support)
    out, _ = fkaconv(*a, idx, weights)
    ref, _ = reference.fkaconv(x, pos, support, idx, weights)
    assert_close(out, ref, **TOL)
    assert (out[0, :, 1] == 0).all()
    out.sum().backward()
    assert all(torch.isfinite(t.grad).all() for t in a)


def test_fkaconv_deterministic():
    # forward and backward bitwise reproducible run to run; the ops also for any thread count (ATen's own
    # reductions around them are reproducible for a fixed thread count)
    name, x, pos, support, idx, lengths, slen = sample_inputs_fkaconv(dtype=torch.float32)[1]
    lcp = make_lcp(4, 5, dtype=torch.float32)
    weights = reference.lcp_weights(lcp)

    def run():
        a = leaves(x, pos, support)
        out, _ = fkaconv(*a, idx, weights, lengths=lengths, support_lengths=slen, training=True)
        return [out] + list(torch.autograd.grad(out.square().sum(), a + trainable(lcp)))

    for p, q in zip(run(), run()):
        assert torch.equal(p, q)

    t = op_inputs(dtype=torch.float32, M=40)
    gF = torch.randn(2, 40, 16, 3)
    calls = [lambda: torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS)),
             lambda: (torch.ops.pointfusion.fkaconv_aggregate(*(t[k] for k in AGG_ARGS)),),
             lambda: torch.ops.pointfusion._fkaconv_aggregate_backward(gF, *(t[k] for k in AGG_ARGS))]
    first = [c() for c in calls]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        second = [c() for c in calls]
    finally:
        torch.set_num_threads(threads)
    for p, q in zip(first, second):
        assert all(torch.equal(a, b) for a, b in zip(p, q))


def test_fkaconv_autocast_and_low_precision_features():
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv(dtype=torch.float32)[0]
    conv = FKAConv(4, 5, neighbors=8).eval()
    ref = conv(x, pos, support, idx)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = conv(x, pos, support, idx)
    assert out.dtype == torch.bfloat16  # the mixing GEMM follows autocast; the MLP ran in float32
    assert_close(out.float(), ref, rtol=2e-2, atol=2e-2)
    out16 = conv(x.bfloat16(), pos, support, idx)  # bf16 features: computed in float32, returned in bf16
    assert out16.dtype == torch.bfloat16
    assert_close(out16.float(), conv(x.bfloat16().float(), pos, support, idx), rtol=1e-2, atol=1e-2)


def test_fkaconv_reference_fallback_switch():
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv()[0]
    weights = reference.lcp_weights(make_lcp(4, 5))
    pointfusion.set_use_reference(True)
    try:
        pointfusion._config._warned_reference = False
        with pytest.warns(RuntimeWarning, match="reference"):
            out, _ = fkaconv(x, pos, support, idx, weights)
    finally:
        pointfusion.set_use_reference(False)
    assert_close(out, fkaconv(x, pos, support, idx, weights)[0], **TOL)


# ---- host overhead: no read-back without validation, one with it, no Python autograd layer without grad ----------
_READBACKS = ("item", "tolist", "__bool__", "__int__", "__float__", "__index__", "cpu", "numpy")


def _count_readbacks(monkeypatch, fail: bool):
    """Patches every way Python reads a tensor's values back (each a device sync on an accelerator); returns the
    list of calls, or raises at the first one when ``fail``."""
    calls = []
    for name in _READBACKS:
        original = getattr(torch.Tensor, name)

        def patched(self, *args, _name=name, _original=original, **kwargs):
            if fail:
                raise AssertionError(f"host read-back torch.Tensor.{_name}")
            calls.append(_name)
            return _original(self, *args, **kwargs)
        monkeypatch.setattr(torch.Tensor, name, patched)
    return calls


@pytest.mark.parametrize("training", [False, True])
def test_fkaconv_no_host_sync_without_validation(monkeypatch, training):
    """With validation off, the accelerator path (run here on the CPU: its checks are made to behave like
    CUDA's) reads nothing back, forward or backward: no .item(), no bool(t), no Python branch on tensor values.
    Out-of-range indices then count as missing neighbours, as on CUDA."""
    mod = importlib.import_module("pointfusion.ops.fkaconv")  # the module (pointfusion.ops.fkaconv is the function)

    _, x, pos, support, idx, lengths, _ = sample_inputs_fkaconv(dtype=torch.float32)[2]  # missing, NaN, lengths
    N = pos.shape[2]
    conv = FKAConv(x.shape[1], 6, neighbors=idx.shape[2]).train(training)
    bad = idx.clone()
    bad[0, 2, 0], bad[1, 3, 1] = N + 5, -7  # out of range: missing when unchecked
    want = conv(x, pos, support, torch.where((bad < 0) | (bad >= N), -1, bad), lengths=lengths)
    want_radius = conv.norm_radius.clone()
    conv.norm_radius.fill_(1.0)
    monkeypatch.setattr(mod, "_ALWAYS_CHECKED", ())
    _count_readbacks(monkeypatch, fail=True)
    with pointfusion.validation(False):
        xx, pp, ss = leaves(x, pos, support)
        out = conv(xx, pp, ss, bad, lengths=lengths)
        radius = conv.norm_radius.clone()
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        conv(xx, pp, lengths=lengths).sum()  # support = pos: the shared validity path, default kNN neighbourhoods
    monkeypatch.undo()
    assert torch.equal(out, want) and torch.equal(radius, want_radius)
    assert all(t.grad is not None and torch.isfinite(t.grad).all() for t in (xx, pp, ss))


def test_fkaconv_validation_reads_back_once(monkeypatch):
    """With validation on, the accelerator path's value checks (lengths, support_lengths, idx) share one read-back,
    and still raise for the first bad argument."""
    mod = importlib.import_module("pointfusion.ops.fkaconv")  # the module (pointfusion.ops.fkaconv is the function)

    a = fkaconv_args()
    B, N, M = a["pos"].shape[0], a["pos"].shape[2], a["support"].shape[2]
    monkeypatch.setattr(mod, "_ALWAYS_CHECKED", ())
    calls = _count_readbacks(monkeypatch, fail=False)
    fkaconv(a["x"], a["pos"], a["support"], a["idx"], a["weights"], lengths=torch.full((B,), N),
            support_lengths=torch.full((B,), M))
    assert calls == ["tolist"]
    with pytest.raises(ValueError, match=r"support_lengths must lie in \[0, M\]"):
        fkaconv(a["x"], a["pos"], a["support"], a["idx"], a["weights"], support_lengths=torch.full((B,), M + 1))


def test_call_op_without_grad_skips_the_python_autograd_layer(monkeypatch):
    """call_op redispatches below autograd when no gradient can be needed (same result, no graph), and goes
    through the registered autograd when one can."""
    import torch._library.autograd as lib_autograd

    from pointfusion.ops._common import call_op

    t = op_inputs(dtype=torch.float64)
    op = torch.ops.pointfusion.fkaconv_stats.default
    args = [t[k] for k in STATS_ARGS]
    want = op(*args)
    with torch.no_grad():
        got = call_op(op, *args)
    assert all(torch.equal(a, b) for a, b in zip(want, got)) and got[0].grad_fn is None
    got = call_op(op, *args)  # nothing requires grad
    assert all(torch.equal(a, b) for a, b in zip(want, got))
    u = args[0].detach().requires_grad_()
    mean, _ = call_op(op, u, *args[1:])
    assert mean.grad_fn is not None
    mean.sum().backward()
    assert u.grad is not None and torch.isfinite(u.grad).all()
    assert lib_autograd is not None
