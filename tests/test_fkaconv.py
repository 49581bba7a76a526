"""pointfusion.ops.fkaconv and pointfusion.nn.FKAConv. First the shared op tester (tests/op_tester.py) on ops.fkaconv,
a composite entry (Python over the raw ops, with no dispatcher op of its own): values and every gradient against
the masked variable-length reference (pointfusion.reference.fkaconv), gradcheck, torch.compile, CPU/CUDA parity of
values and gradients, the registered kernels of the ops it runs, every error message (eagerly and on fake
tensors). Then LightConvPoint compatibility (the LCPFKAConv oracle), invalid values, edge cases, determinism,
autocast, the reference fallback and the host overhead (read-backs, the autograd layer). The raw ops on the tester:
test_fkaconv_ops.py; compile of a block and through Inductor: test_fkaconv_compile.py; nn.FKAConv's argument errors,
the CUDA checks and the value-check switch: test_fkaconv_errors.py; CUDA determinism: test_fkaconv_cuda.py."""
from __future__ import annotations

import importlib

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion import reference
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from fkaconv_cases import (AGG_ARGS, DT, FLAT_GRAD_ARGS, STATS_ARGS, TOL, fkaconv_args, flat_weights, leaves, make_lcp,
                           op_inputs, trainable, with_flat_weights)
from op_tester import ErrorCase, OpSpec, OpTester, Sample
from samples import sample_inputs_fkaconv

TOL32 = dict(rtol=1e-5, atol=1e-5)  # the kernels against the reference, float32 (measured: <= 1.1e-6)
PARITY_TOL32 = dict(rtol=2e-4, atol=2e-5)  # CPU against CUDA, float32 (outputs and gradients)


# ---- the shared op tester (tests/op_tester.py): ops.fkaconv against pointfusion.reference.fkaconv ---------------
def _clean(*tensors):
    """NaN -> 0.5 and inf -> 2: the gradient samples (gradients only at finite values)."""
    return tuple(torch.nan_to_num(t, nan=0.5, posinf=2.0) for t in tensors)


def _weights(cin=4, cout=5, bias=True, dtype=DT, device="cpu"):
    return flat_weights(reference.lcp_weights(make_lcp(cin, cout, bias, dtype=dtype)), device)


def _samples(device, dtype, training=False):
    """Every sample_inputs_fkaconv case with and without bias, as given (non-finite points included) and, where
    it has non-finite values, cleaned."""
    for bias in (True, False):
        w = _weights(bias=bias, dtype=dtype, device=device)
        for _, x, pos, support, idx, lengths, slen in sample_inputs_fkaconv(device, dtype):
            kw = dict(lengths=lengths, support_lengths=slen, training=training)
            yield Sample((x, pos, support, idx) + w, kw)
            if not all(torch.isfinite(t).all() for t in (x, pos, support)):
                yield Sample((*_clean(x, pos, support), idx) + w, kw)


def _compare(out, ref, sample):
    (y, radius), (y_ref, radius_ref) = out, ref
    f64 = y_ref.dtype == torch.float64
    assert y.shape == y_ref.shape and y.dtype == y_ref.dtype, (y.shape, y_ref.shape, y.dtype, y_ref.dtype)
    on_cpu = y.device.type == "cpu"  # float32 on CUDA: the parity tolerance (another summation order)
    assert_close(y.cpu(), y_ref, **(TOL if f64 else TOL32 if on_cpu else PARITY_TOL32))
    assert radius.shape == (1,) and not radius.requires_grad
    radius_tol = dict(rtol=1e-12, atol=0) if f64 else dict(rtol=1e-6, atol=0) if on_cpu else PARITY_TOL32
    assert_close(radius.cpu(), radius_ref, **radius_tol)


def _grad_samples(device):
    """Cleaned cases, float64, with bias, in eval and training."""
    w = _weights(device=device)
    return [Sample((*_clean(x, pos, support), idx) + w, dict(lengths=lengths, support_lengths=slen, training=tr))
            for tr in (False, True) for _, x, pos, support, idx, lengths, slen in sample_inputs_fkaconv(device)]


def _gradcheck_samples(device):
    # alpha = 0 (distance weights independent of the detached distances) and eval: the layer is a smooth
    # function of x, pos, support and the weights, so finite differences are exact up to O(eps^2)
    _, x, pos, support, idx, lengths, _ = sample_inputs_fkaconv(device, Cin=2)[2]
    lcp = make_lcp(2, 3, bias=True)
    with torch.no_grad():
        lcp.alpha.zero_()
    return [Sample((x, *_clean(pos, support), idx) + flat_weights(reference.lcp_weights(lcp), device),
                   dict(lengths=lengths))]


def _compile_case(device):
    weights = {k: None if v is None else v.detach().to(device)
               for k, v in reference.lcp_weights(make_lcp(4, 5, bias=True, dtype=torch.float32)).items()}

    def fn(x, pos, support, idx, lengths):
        return fkaconv(x, pos, support, idx, weights, lengths=lengths, training=True)

    cases = sample_inputs_fkaconv(device, torch.float32)
    return fn, [cases[1][1:6], cases[2][1:6]]  # ragged, then missing entries and non-finite points (other shapes)


def _parity_samples(dtype):
    w = _weights(dtype=dtype)
    return [Sample((*_clean(x, pos, support), idx) + w, dict(lengths=lengths, support_lengths=slen, training=tr))
            for tr in (False, True) for _, x, pos, support, idx, lengths, slen in sample_inputs_fkaconv(dtype=dtype)]


def _parity_tol(dtype):
    return TOL if dtype == torch.float64 else PARITY_TOL32


def _parity_compare(gpu, cpu, sample):
    for i, (a, b) in enumerate(zip(gpu, cpu)):
        assert_close(a.cpu(), b, **_parity_tol(b.dtype), msg=lambda m, i=i: f"output {i}: {m}")


FKACONV_ARGS = ("x", "pos", "support", "idx", "weights", "lengths", "support_lengths")


def _with(**kw):
    """The arguments of ops.fkaconv (FKACONV_ARGS) with some replaced: a value, or a function of the arguments."""
    def make():
        a = dict(fkaconv_args(), lengths=None, support_lengths=None)
        for k, v in kw.items():
            a[k] = v(a) if callable(v) else v
        return tuple(a[k] for k in FKACONV_ARGS)
    return make


def _weights_with(key, value):
    return _with(weights=lambda a: {**a["weights"], key: value})


FKACONV_ERRORS = [
    ErrorCase(_with(x=lambda a: a["x"][0]), RuntimeError, r"x must be \[B, Cin, N\], got \[4, 40\]"),
    ErrorCase(_with(pos=lambda a: a["pos"][:, :2]), RuntimeError,
              r"pos must be \[B, 3, N\] = \[2, 3, 40\], got \[2, 2, 40\]"),
    ErrorCase(_with(support=lambda a: a["support"][:1]), RuntimeError, r"support must be \[B, 3, M\] with B = 2"),
    ErrorCase(_with(idx=lambda a: a["idx"][:, :3]), RuntimeError,
              r"idx must be \[B, M, K\] = \[2, 12, K\], got \[2, 3, 8\]"),
    ErrorCase(_with(idx=lambda a: a["idx"].int()), RuntimeError, "idx must be int64, got torch.int32"),
    ErrorCase(_with(pos=lambda a: a["pos"].half(), support=lambda a: a["support"].half()), RuntimeError,
              "pos must be float32 or float64, got torch.float16"),
    ErrorCase(_with(support=lambda a: a["support"].double()), RuntimeError, "support must have the dtype of pos"),
    ErrorCase(_with(x=lambda a: a["x"].long()), RuntimeError, "x must be a floating-point tensor, got torch.int64"),
    ErrorCase(_with(lengths=torch.tensor([40, 3], dtype=torch.int32)), RuntimeError, "lengths must be int64"),
    ErrorCase(_with(support_lengths=torch.tensor([3])), RuntimeError,
              r"support_lengths must be \[B\] = \[2\], got \[1\]"),
    ErrorCase(_with(idx=lambda a: a["idx"].clone().index_fill_(2, torch.tensor([0]), 40)), ValueError,
              r"idx must lie in \[-1, N\) = \[-1, 40\), got values in \[0, 40\]", reads_values=True),
    ErrorCase(_with(idx=lambda a: a["idx"].clone().index_fill_(2, torch.tensor([0]), -2)), ValueError,
              r"idx must lie in \[-1, N\) = \[-1, 40\), got values in \[-2, 39\]", reads_values=True),
    ErrorCase(_with(lengths=torch.tensor([41, 3])), ValueError,
              r"lengths must lie in \[0, N\] = \[0, 40\], got values in \[3, 41\]", reads_values=True),
    ErrorCase(_with(support_lengths=torch.tensor([-1, 3])), ValueError,
              r"support_lengths must lie in \[0, M\] = \[0, 12\]", reads_values=True),
    ErrorCase(_with(weights=lambda a: {k: v for k, v in a["weights"].items() if k != "alpha"}), RuntimeError,
              r"weights lacks \['alpha'\]"),
    ErrorCase(_weights_with("fc1", torch.zeros(16, 2)), RuntimeError, r"weights\['fc1'\] must be \[S, 3\]"),
    ErrorCase(_weights_with("fc2", torch.zeros(16, 16)), RuntimeError,
              r"weights\['fc2'\] must be \[S, 2S\] = \[16, 32\]"),
    ErrorCase(_weights_with("alpha", torch.ones(2)), RuntimeError,
              r"weights\['alpha'\] must have one element, got \[2\]"),
    ErrorCase(_weights_with("cv_weight", torch.zeros(5, 3, 16)), RuntimeError,
              r"weights\['cv_weight'\] must be \[Cout, Cin, S\] = \[Cout, 4, 16\]"),
    ErrorCase(_weights_with("bn1_bias", torch.zeros(15)), RuntimeError,
              r"weights\['bn1_bias'\] must be \[S\] = \[16\]"),
    ErrorCase(_weights_with("cv_bias", torch.zeros(4)), RuntimeError,
              r"weights\['cv_bias'\] must be \[Cout\] = \[5\]"),
]


class TestFKAConvOp(OpTester):
    spec = OpSpec(
        name="fkaconv", composite=True, call=with_flat_weights(fkaconv), reference=with_flat_weights(reference.fkaconv),
        samples=_samples, variants=[dict(training=False), dict(training=True)], compare=_compare,
        grad_args=FLAT_GRAD_ARGS, grad_samples=_grad_samples, grad_tol=TOL, gradcheck_samples=_gradcheck_samples,
        compile=_compile_case, parity_samples=_parity_samples, parity_compare=_parity_compare,
        parity_grad_tol=_parity_tol, errors=FKACONV_ERRORS, kernels=("CPU", "Meta", "Autograd"),
        also_registered=("fkaconv_stats", "fkaconv_aggregate"),
        error_call=lambda x, pos, support, idx, w, L, SL: fkaconv(x, pos, support, idx, w, lengths=L,
                                                                  support_lengths=SL))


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


# ---- invalid values, edge cases, determinism, autocast, the fallback (values against the reference: the tester) ---
@pytest.mark.parametrize("case", [c[0] for c in sample_inputs_fkaconv()])
@pytest.mark.parametrize("training", [False, True])
def test_fkaconv_invalid_values_never_reach_an_output(case, training):
    # non-finite values of invalid points give a finite output, the same as with those values replaced (where the
    # replacement changed an invalid point only); the radius is detached
    _, x, pos, support, idx, lengths, slen = next(c for c in sample_inputs_fkaconv() if c[0] == case)
    weights = reference.lcp_weights(make_lcp(4, 5, bias=True))
    kw = dict(lengths=lengths, support_lengths=slen, training=training)
    out, radius = fkaconv(*leaves(*_clean(x, pos, support)), idx, weights, **kw)
    assert radius.shape == (1,) and not radius.requires_grad and out.requires_grad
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


# ---- host overhead: no read-back with the value checks off, one with them on, no autograd layer without grad ----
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
    """With the value checks off, the accelerator path (run here on the CPU: its checks are made to behave like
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
    with pointfusion.value_checks(False):
        xx, pp, ss = leaves(x, pos, support)
        out = conv(xx, pp, ss, bad, lengths=lengths)
        radius = conv.norm_radius.clone()
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        conv(xx, pp, lengths=lengths).sum()  # support = pos: the shared validity path, default kNN neighbourhoods
    monkeypatch.undo()
    assert torch.equal(out, want) and torch.equal(radius, want_radius)
    assert all(t.grad is not None and torch.isfinite(t.grad).all() for t in (xx, pp, ss))


def test_fkaconv_validation_reads_back_once(monkeypatch):
    """With the value checks on, the accelerator path's value checks (lengths, support_lengths, idx) share one
    read-back, and still raise for the first bad argument."""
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

