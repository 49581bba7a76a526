"""pointfusion.nn.FKAConv and the fkaconv ops: LightConvPoint oracle and masked reference, gradients, opcheck,
compile, CPU/CUDA parity, errors, registration."""
from __future__ import annotations

import copy
import importlib

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion import reference
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from conftest import CUDA_SKIP
from samples import sample_inputs_fkaconv

DT = torch.float64
OPS = ("fkaconv_stats", "_fkaconv_stats_backward", "fkaconv_aggregate", "_fkaconv_aggregate_backward")
TOL = dict(rtol=1e-9, atol=1e-11)


def make_lcp(cin, cout, bias=False, seed=0, dtype=DT):
    """An LCPFKAConv with every parameter moved off its init value, so each one matters."""
    torch.manual_seed(seed)
    layer = reference.LCPFKAConv(cin, cout, 16, bias=bias).to(dtype)
    with torch.no_grad():
        for bn in (layer.bn1, layer.bn2):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_(0.0, 0.5)
        layer.alpha.fill_(3.0)
        layer.beta.fill_(0.5)
        layer.norm_radius.fill_(0.3)
        if bias:
            layer.cv.bias.normal_()
    return layer


def leaves(*tensors):
    return [t.detach().clone().requires_grad_() for t in tensors]


def trainable(module):
    return [p for p in module.parameters() if p.requires_grad]


def test_fkaconv_kernels_registered():
    # a missing kernel must never pass its tests through the fallback (docs/conventions.md, reference fallback).
    for op in OPS:
        assert torch._C._dispatch_has_kernel_for_dispatch_key(f"pointfusion::{op}", "CPU"), op
        assert torch._C._dispatch_has_kernel_for_dispatch_key(f"pointfusion::{op}", "Meta"), op
        assert torch._C._dispatch_has_kernel_for_dispatch_key(f"pointfusion::{op}", "Autograd"), op
        if torch.cuda.is_available():
            assert torch._C._dispatch_has_kernel_for_dispatch_key(f"pointfusion::{op}", "CUDA"), op
    assert not pointfusion._config.reference_requested()
    info = pointfusion.info()["ops"]
    assert all(op in info and "CPU" in info[op] for op in OPS)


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


# ---- the ops: gradcheck, opcheck ---------------------------------------------------------------------------------
def op_inputs(B=2, M=4, K=8, N=12, Cin=3, S=16, dtype=DT, device="cpu", requires_grad=False, seed=0):
    """Random inputs of the ops (M * K >= 32 so that the statistics are well conditioned), with missing entries."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=dtype)  # noqa: E731
    idx = torch.randint(0, N, (B, M, K), generator=g)
    idx[torch.rand(B, M, K, generator=g) < 0.25] = -1
    idx[0, 0] = -1
    norm = lambda: torch.stack([r(B, S) * 0.3, 1 + r(B, S).abs(), r(B, S) * 0.5], 1)  # noqa: E731
    t = dict(x=r(B, N, Cin), u=r(B, M, K, 3), w=torch.rand(B, M, K, generator=g, dtype=dtype) * 2, idx=idx,
             fc1=r(S, 3), norm1=norm(), fc2=r(S, 2 * S) / 4, norm2=norm(), fc3=r(S, 2 * S) / 4)
    t["w"] = torch.where(idx >= 0, t["w"], 0.0)
    return {k: (v.to(device).requires_grad_(requires_grad) if v.dtype.is_floating_point else v.to(device))
            for k, v in t.items()}


STATS_ARGS = ("u", "w", "idx", "fc1", "norm1", "fc2")
AGG_ARGS = ("x", "u", "w", "idx", "fc1", "norm1", "fc2", "norm2", "fc3")


@pytest.mark.parametrize("S", [16, 4])
def test_fkaconv_ops_gradcheck(S):
    t = op_inputs(S=S, requires_grad=True)
    stats = lambda *a: torch.ops.pointfusion.fkaconv_stats(*a)  # noqa: E731
    assert torch.autograd.gradcheck(stats, [t[k] for k in STATS_ARGS], fast_mode=S == 16)
    agg = lambda *a: torch.ops.pointfusion.fkaconv_aggregate(*a)  # noqa: E731
    assert torch.autograd.gradcheck(agg, [t[k] for k in AGG_ARGS], fast_mode=S == 16)


def test_fkaconv_gradcheck_end_to_end():
    # alpha = 0 (distance weights independent of the detached distances) and eval: the layer is a smooth
    # function of x, pos, support and the weights, so finite differences are exact up to O(eps^2)
    _, x, pos, support, idx, lengths, slen = sample_inputs_fkaconv(Cin=2)[2]
    lcp = make_lcp(2, 3, bias=True)
    with torch.no_grad():
        lcp.alpha.zero_()
    w = {k: (v.detach().clone().requires_grad_(v.requires_grad) if v is not None else None)
         for k, v in reference.lcp_weights(lcp).items()}
    keys = ["fc1", "fc2", "bn1_weight", "bn2_bias", "beta", "cv_weight"]
    pos = torch.nan_to_num(pos, nan=0.5)
    support = torch.nan_to_num(support, posinf=2.0)

    def f(x, pos, support, *ws):
        return fkaconv(x, pos, support, idx, {**w, **dict(zip(keys, ws))}, lengths=lengths)[0]

    assert torch.autograd.gradcheck(f, leaves(x, pos, support) + [w[k] for k in keys], fast_mode=True)


@pytest.mark.parametrize("requires_grad", [False, True])
def test_fkaconv_ops_opcheck(device, requires_grad):
    t = op_inputs(device=device, requires_grad=requires_grad)
    torch.library.opcheck(torch.ops.pointfusion.fkaconv_stats.default, tuple(t[k] for k in STATS_ARGS))
    torch.library.opcheck(torch.ops.pointfusion.fkaconv_aggregate.default, tuple(t[k] for k in AGG_ARGS))
    if not requires_grad:
        B, M, S = t["u"].shape[0], t["u"].shape[1], 16
        mean, _ = torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS))
        g = torch.randn_like(mean)
        torch.library.opcheck(torch.ops.pointfusion._fkaconv_stats_backward.default,
                              (g, g.clone(), mean) + tuple(t[k] for k in STATS_ARGS))
        gF = torch.randn(B, M, S, t["x"].shape[2], dtype=DT, device=device)
        torch.library.opcheck(torch.ops.pointfusion._fkaconv_aggregate_backward.default,
                              (gF,) + tuple(t[k] for k in AGG_ARGS))


def test_fkaconv_double_backward_fails_clearly():
    t = op_inputs(requires_grad=True)
    F = torch.ops.pointfusion.fkaconv_aggregate(*(t[k] for k in AGG_ARGS))
    (gx,) = torch.autograd.grad(F.square().sum(), t["x"], create_graph=True)
    with pytest.raises(RuntimeError, match="double backward is not supported"):
        gx.sum().backward()


# ---- torch.compile ------------------------------------------------------------------------------------------
class Block(torch.nn.Module):
    """FKAConv + BatchNorm + ReLU, as in LightConvPoint's Conv wrapper."""

    def __init__(self):
        super().__init__()
        self.conv = FKAConv(4, 6, neighbors=6)
        self.bn = torch.nn.BatchNorm1d(6)

    def forward(self, x, pos, lengths):
        return torch.relu(self.bn(self.conv(x, pos, lengths=lengths)))


def _block_inputs(B, N, seed):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, 4, N, generator=g), torch.rand(B, 3, N, generator=g),
            torch.randint(6, N + 1, (B,), generator=g))


def test_fkaconv_compile_fullgraph_aot_eager():
    torch.manual_seed(0)
    eager = Block().train()
    compiled_state = copy.deepcopy(eager)
    inputs = _block_inputs(2, 40, 0)
    ref = eager(*inputs)
    ref_grads = torch.autograd.grad(ref.square().sum(), list(eager.parameters()))
    for dynamic in (False, True):
        block = copy.deepcopy(compiled_state)
        fn = torch.compile(block, fullgraph=True, backend="aot_eager", dynamic=dynamic)
        out = fn(*inputs)
        grads = torch.autograd.grad(out.square().sum(), list(block.parameters()))
        assert_close(out, ref, rtol=1e-5, atol=1e-5)
        for a, b in zip(grads, ref_grads):
            assert_close(a, b, rtol=1e-4, atol=1e-5)
        assert_close(block.conv.norm_radius, eager.conv.norm_radius)  # the buffer update is in the graph
    out2 = fn(*_block_inputs(3, 33, 1))  # another shape through the dynamic graph
    assert out2.shape == (3, 6, 33)


def test_fkaconv_compile_inductor_smoke():
    # the ops through Inductor, forward and backward (the whole block is covered with aot_eager above: through
    # Inductor its ~60 small ATen ops would cost far more C++ compilation than the CI budget allows)
    t = op_inputs(dtype=torch.float32, requires_grad=True)

    def f(*args):
        mean, m2 = torch.ops.pointfusion.fkaconv_stats(*args[1:7])
        return torch.ops.pointfusion.fkaconv_aggregate(*args).sum() + mean.sum() + m2.sum()

    args = [t[k] for k in AGG_ARGS]
    try:
        out = torch.compile(f, fullgraph=True)(*args)
    except Exception as err:  # noqa: BLE001 - only a missing C++ toolchain is an acceptable reason
        if "compiler" in str(err).lower() or "cpp" in str(err).lower():
            pytest.skip(f"Inductor cannot compile here: {err}")
        raise
    assert_close(out, f(*args), rtol=1e-5, atol=1e-4)
    inputs = [t["x"], t["u"], t["w"], t["fc2"], t["norm1"]]
    for a, b in zip(torch.autograd.grad(out, inputs), torch.autograd.grad(f(*args), inputs)):
        assert_close(a, b, rtol=1e-5, atol=1e-4)


# ---- errors -----------------------------------------------------------------------------------------------------
def _args():
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv(dtype=torch.float32)[0]
    weights = reference.lcp_weights(make_lcp(4, 5, dtype=torch.float32))
    return dict(x=x, pos=pos, support=support, idx=idx, weights=weights)


def _with(**kw):
    def make():
        a = _args()
        for k, v in kw.items():
            a[k] = v(a) if callable(v) else v
        return a
    return make


def _weights_with(key, value):
    return _with(weights=lambda a: {**a["weights"], key: value})


FKACONV_ERRORS = [
    (_with(x=lambda a: a["x"][0]), RuntimeError, r"x must be \[B, Cin, N\], got \[4, 40\]"),
    (_with(pos=lambda a: a["pos"][:, :2]), RuntimeError, r"pos must be \[B, 3, N\] = \[2, 3, 40\], got \[2, 2, 40\]"),
    (_with(support=lambda a: a["support"][:1]), RuntimeError, r"support must be \[B, 3, M\] with B = 2"),
    (_with(idx=lambda a: a["idx"][:, :3]), RuntimeError, r"idx must be \[B, M, K\] = \[2, 12, K\], got \[2, 3, 8\]"),
    (_with(idx=lambda a: a["idx"].int()), RuntimeError, "idx must be int64, got torch.int32"),
    (_with(pos=lambda a: a["pos"].half(), support=lambda a: a["support"].half()), RuntimeError,
     "pos must be float32 or float64, got torch.float16"),
    (_with(support=lambda a: a["support"].double()), RuntimeError, "support must have the dtype of pos"),
    (_with(x=lambda a: a["x"].long()), RuntimeError, "x must be a floating-point tensor, got torch.int64"),
    (_with(lengths=torch.tensor([40, 3], dtype=torch.int32)), RuntimeError, "lengths must be int64"),
    (_with(support_lengths=torch.tensor([3])), RuntimeError, r"support_lengths must be \[B\] = \[2\], got \[1\]"),
    (_with(idx=lambda a: a["idx"].clone().index_fill_(2, torch.tensor([0]), 40)), ValueError,
     r"idx must lie in \[-1, N\) = \[-1, 40\), got values in \[0, 40\]"),
    (_with(idx=lambda a: a["idx"].clone().index_fill_(2, torch.tensor([0]), -2)), ValueError,
     r"idx must lie in \[-1, N\) = \[-1, 40\), got values in \[-2, 39\]"),
    (_with(lengths=torch.tensor([41, 3])), ValueError, r"lengths must lie in \[0, N\] = \[0, 40\], got values in \[3, 41\]"),  # noqa: E501 (one message or literal, kept greppable)
    (_with(support_lengths=torch.tensor([-1, 3])), ValueError, r"support_lengths must lie in \[0, M\] = \[0, 12\]"),
    (_with(weights=lambda a: {k: v for k, v in a["weights"].items() if k != "alpha"}), RuntimeError,
     r"weights lacks \['alpha'\]"),
    (_weights_with("fc1", torch.zeros(16, 2)), RuntimeError, r"weights\['fc1'\] must be \[S, 3\]"),
    (_weights_with("fc2", torch.zeros(16, 16)), RuntimeError, r"weights\['fc2'\] must be \[S, 2S\] = \[16, 32\]"),
    (_weights_with("alpha", torch.ones(2)), RuntimeError, r"weights\['alpha'\] must have one element, got \[2\]"),
    (_weights_with("cv_weight", torch.zeros(5, 3, 16)), RuntimeError,
     r"weights\['cv_weight'\] must be \[Cout, Cin, S\] = \[Cout, 4, 16\]"),
    (_weights_with("bn1_bias", torch.zeros(15)), RuntimeError, r"weights\['bn1_bias'\] must be \[S\] = \[16\]"),
    (_weights_with("cv_bias", torch.zeros(4)), RuntimeError, r"weights\['cv_bias'\] must be \[Cout\] = \[5\]"),
]


@pytest.mark.parametrize("case,exc,msg", FKACONV_ERRORS)
def test_fkaconv_errors(case, exc, msg):
    a = case()
    kw = {k: a.pop(k) for k in ("lengths", "support_lengths") if k in a}
    with pytest.raises(exc, match="pointfusion::fkaconv: " + msg):
        fkaconv(a["x"], a["pos"], a["support"], a["idx"], a["weights"], **kw)


def test_module_errors():
    with pytest.raises(ValueError, match="in_channels must be a positive int, got 0"):
        FKAConv(0, 4)
    with pytest.raises(ValueError, match="neighbors must be a positive int"):
        FKAConv(4, 4, neighbors=2.5)
    conv = FKAConv(4, 5)
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: weights\['cv_weight'\] must be"):
        conv(torch.randn(2, 3, 40), torch.rand(2, 3, 40))  # 3 channels into a 4-channel layer


def _op_case(op, change):
    t = op_inputs(dtype=torch.float32)
    t.update(change(t))
    return [t[k] for k in (STATS_ARGS if op == "fkaconv_stats" else AGG_ARGS)]


OP_ERRORS = [
    ("fkaconv_stats", lambda t: {"u": t["u"][..., :2]}, r"u must be \[B, M, K, 3\], got \[2, 4, 8, 2\]"),
    ("fkaconv_stats", lambda t: {k: t[k].half() for k in ("u", "w", "fc1", "norm1", "fc2")},
     "u must be float32 or float64"),
    ("fkaconv_stats", lambda t: {"w": t["w"][:, :, :4]}, r"w must be \[B, M, K\] = \[2, 4, 8\], got \[2, 4, 4\]"),
    ("fkaconv_stats", lambda t: {"idx": t["idx"][:1]}, r"idx must be \[B, M, K\] = \[2, 4, 8\]"),
    ("fkaconv_stats", lambda t: {"idx": t["idx"].int()}, "idx must be int64"),
    ("fkaconv_stats", lambda t: {"fc1": t["fc1"][:, :2]}, r"fc1 must be \[S, 3\] with S >= 1"),
    ("fkaconv_stats", lambda t: {"norm1": t["norm1"][:, :2]}, r"norm1 must be \[B, 3, S\] = \[2, 3, 16\]"),
    ("fkaconv_stats", lambda t: {"fc2": t["fc2"][:, :16]}, r"fc2 must be \[S, 2S\] = \[16, 32\]"),
    ("fkaconv_stats", lambda t: {"w": t["w"].double()}, r"w must have the dtype of u"),
    ("fkaconv_stats", lambda t: {"idx": torch.full_like(t["idx"], -3)}, "idx must be >= -1"),
    ("fkaconv_aggregate", lambda t: {"x": t["x"][0]}, r"x must be \[B, N, Cin\] with B = 2, got \[12, 3\]"),
    ("fkaconv_aggregate", lambda t: {"x": t["x"].double()}, "x must have the dtype of u"),
    ("fkaconv_aggregate", lambda t: {"norm2": t["norm2"][:1]}, r"norm2 must be \[B, 3, S\] = \[2, 3, 16\]"),
    ("fkaconv_aggregate", lambda t: {"fc3": t["fc3"].t()}, r"fc3 must be \[S, 2S\] = \[16, 32\]"),
    ("fkaconv_aggregate", lambda t: {"idx": t["idx"].clamp_min(0) + 12}, r"idx must lie in \[-1, N\) = \[-1, 12\)"),
]


@pytest.mark.parametrize("op,change,msg", OP_ERRORS)
def test_fkaconv_op_errors(op, change, msg):
    args = _op_case(op, change)
    exc = ValueError if "lie in" in msg or ">= -1" in msg else RuntimeError
    with pytest.raises(exc, match=f"pointfusion::{op}: " + msg):
        getattr(torch.ops.pointfusion, op)(*args)
    if exc is RuntimeError:  # the fake kernels raise the same errors (values are not checked there)
        from torch._subclasses.fake_tensor import FakeTensorMode

        with FakeTensorMode() as mode:
            fake = [mode.from_tensor(a) for a in args]
            with pytest.raises(exc, match=f"pointfusion::{op}: " + msg):
                getattr(torch.ops.pointfusion, op)(*fake)


def test_fkaconv_op_kernel_size_limit_cpu():
    t = op_inputs(S=65, dtype=torch.float32)
    with pytest.raises(RuntimeError, match="pointfusion::fkaconv_stats: the CPU kernels support S <= 64"):
        torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS))


# ---- CUDA --------------------------------------------------------------------------------------------------------
def _cuda(t):
    return None if t is None else t.cuda()


@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("training", [False, True])
def test_fkaconv_cpu_cuda_parity(dtype, training):
    lcp = make_lcp(4, 5, bias=True, dtype=dtype)
    tol = TOL if dtype == torch.float64 else dict(rtol=2e-4, atol=2e-5)
    for name, x, pos, support, idx, lengths, slen in sample_inputs_fkaconv(dtype=dtype):
        clean = [torch.nan_to_num(t, nan=0.5, posinf=2.0) for t in (x, pos, support)]
        g = torch.randn(x.shape[0], 5, support.shape[2], dtype=dtype)
        results = []
        for dev in ("cpu", "cuda"):
            module = copy.deepcopy(lcp).to(dev)
            w = reference.lcp_weights(module)
            a = [t.to(dev).requires_grad_() for t in clean]
            kw = dict(lengths=None if lengths is None else lengths.to(dev),
                      support_lengths=None if slen is None else slen.to(dev), training=training)
            out, radius = fkaconv(*a, idx.to(dev), w, **kw)
            grads = torch.autograd.grad((out * g.to(dev)).sum(), a + trainable(module))
            results.append([out, radius] + list(grads))
        for i, (c, d) in enumerate(zip(*results)):
            assert_close(d.cpu(), c, **tol, msg=f"{name}: output {i}")


@CUDA_SKIP
@pytest.mark.cuda
@pytest.mark.parametrize("K,Cin,M", [(1, 1, 50), (16, 64, 300), (20, 70, 65), (33, 32, 40), (70, 5, 17)])
def test_fkaconv_ops_cuda_match_cpu(K, Cin, M):
    # every lane/channel loop shape: K below, at and above the warp size, Cin not a multiple of 32
    t = op_inputs(B=3, M=M, K=K, N=90, Cin=Cin, dtype=DT)
    tc = {k: v.cuda() for k, v in t.items()}
    for op, names in (("fkaconv_stats", STATS_ARGS), ("fkaconv_aggregate", AGG_ARGS)):
        cpu = getattr(torch.ops.pointfusion, op)(*(t[k] for k in names))
        gpu = getattr(torch.ops.pointfusion, op)(*(tc[k] for k in names))
        for c, d in zip(cpu if isinstance(cpu, tuple) else (cpu,), gpu if isinstance(gpu, tuple) else (gpu,)):
            assert_close(d.cpu(), c, **TOL)
    mean, _ = torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS))
    gm, gs = torch.randn_like(mean), torch.randn_like(mean)
    cpu = torch.ops.pointfusion._fkaconv_stats_backward(gm, gs, mean, *(t[k] for k in STATS_ARGS))
    gpu = torch.ops.pointfusion._fkaconv_stats_backward(gm.cuda(), gs.cuda(), mean.cuda(), *(tc[k] for k in STATS_ARGS))
    for c, d in zip(cpu, gpu):
        assert_close(d.cpu(), c, **TOL)
    gF = torch.randn(3, M, 16, Cin, dtype=DT)
    cpu = torch.ops.pointfusion._fkaconv_aggregate_backward(gF, *(t[k] for k in AGG_ARGS))
    gpu = torch.ops.pointfusion._fkaconv_aggregate_backward(gF.cuda(), *(tc[k] for k in AGG_ARGS))
    for c, d in zip(cpu, gpu):
        assert_close(d.cpu(), c, **TOL)


@CUDA_SKIP
@pytest.mark.cuda
def test_fkaconv_cuda_deterministic(monkeypatch):
    # the kernels use no atomics; with deterministic algorithms on, the ATen ops around them (gather backward,
    # the cuBLAS GEMM) take their deterministic paths too
    monkeypatch.setenv("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    conv = FKAConv(32, 32).cuda().train()
    x = torch.randn(4, 32, 700, device="cuda", requires_grad=True)
    pos = torch.rand(4, 3, 700, device="cuda", requires_grad=True)
    runs = []
    state = copy.deepcopy(conv.state_dict())  # a training forward updates the running radius: start both runs equal
    torch.use_deterministic_algorithms(True)
    try:
        for _ in range(2):
            conv.load_state_dict(state)
            out = conv(x, pos)
            runs.append([out] + list(torch.autograd.grad(out.square().sum(), [x, pos] + trainable(conv))))
    finally:
        torch.use_deterministic_algorithms(False)
    for a, b in zip(*runs):
        assert torch.equal(a, b)


@CUDA_SKIP
@pytest.mark.cuda
def test_fkaconv_cuda_errors_and_validation():
    a = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in _args().items()}
    w = {k: (v.cuda() if v is not None else None) for k, v in a["weights"].items()}
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: x must be on the device of pos \(cuda:0\)"):
        fkaconv(a["x"].cpu(), a["pos"], a["support"], a["idx"], w)
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: weights\['fc1'\] must be on the device of pos"):
        fkaconv(a["x"], a["pos"], a["support"], a["idx"], {**w, "fc1": w["fc1"].cpu()})
    bad = a["idx"].clone()
    bad[0, 0, 0] = 40
    with pytest.raises(ValueError, match=r"idx must lie in \[-1, N\) = \[-1, 40\)"):
        fkaconv(a["x"], a["pos"], a["support"], bad, w)
    with pointfusion.validation(False):  # unchecked: out of range is memory-safe and means missing
        out, _ = fkaconv(a["x"], a["pos"], a["support"], bad, w)
    ref, _ = fkaconv(a["x"], a["pos"], a["support"], torch.where(bad >= 40, -1, bad), w)
    assert_close(out, ref)
    t = op_inputs(S=8, dtype=torch.float32, device="cuda")
    with pytest.raises(RuntimeError, match="pointfusion::fkaconv_stats: the CUDA kernels support S = 16"):
        torch.ops.pointfusion.fkaconv_stats(*(t[k] for k in STATS_ARGS))
    t = op_inputs(dtype=torch.float32, device="cuda")
    with pytest.raises(RuntimeError, match="pointfusion::fkaconv_aggregate: x must be on the device of u"):
        torch.ops.pointfusion.fkaconv_aggregate(*(t[k].cpu() if k == "x" else t[k] for k in AGG_ARGS))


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

    a = _args()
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
