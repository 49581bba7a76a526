"""The raw fkaconv ops on the shared op tester (tests/op_tester.py): fkaconv_stats and fkaconv_aggregate against their
oracle (tests/fkaconv_cases.py, written from csrc/include/pointfusion/fkaconv_common.h), values and gradients, in
float64; gradcheck (S = 16 and 4); opcheck of each op and of its backward op; CPU/CUDA parity of values and
gradients at every lane/channel loop shape of the CUDA kernels; the registered kernels; every error message of the
C++ checks and of the fake kernels, and the CPU kernels' size limit. Then the double-backward error.
ops.fkaconv on the tester: tests/test_fkaconv.py."""
from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

import pointfusion.ops  # noqa: F401 - registers torch.ops.pointfusion

from fkaconv_cases import (AGG_ARGS, DT, STATS_ARGS, TOL, fkaconv_aggregate_reference, fkaconv_stats_reference,
                           op_inputs)
from op_tester import ErrorCase, OpSpec, OpTester, Sample

# value and gradient samples: the default rows (M * K = 32, missing entries, a row without any valid entry), S = 4
# (CPU only), K above and Cin not a multiple of 8, one neighbour per row, and Cin = 70 across the CPU kernels' SIMD
# tiles (blocks of four vectors, single vectors and a scalar tail, csrc/cpu/fkaconv_cpu.cpp)
SHAPES = [dict(), dict(S=4, seed=1), dict(B=3, M=17, K=20, N=30, Cin=5, seed=2),
          dict(B=1, M=3, K=1, N=2, Cin=1, seed=3), dict(B=2, M=9, K=16, N=40, Cin=70, seed=4)]
# parity: every lane/channel loop shape of the CUDA kernels, (K, Cin, M): K below, at and above the warp size, Cin not
# a multiple of 32
PARITY_SHAPES = [(1, 1, 50), (16, 64, 300), (20, 70, 65), (33, 32, 40), (70, 5, 17)]


# ---- error cases: the C++ checks and the fake kernels' twins ------------------------------------------------------
def _op_case(names, change=lambda t: {}, **inputs):
    """The arguments ``names`` of a raw op from op_inputs(**inputs), float32, with ``change(t)`` replaced."""
    def make():
        t = op_inputs(dtype=torch.float32, **inputs)
        t.update(change(t))
        return tuple(t[k] for k in names)
    return make


def _stats(change=lambda t: {}, **inputs):
    return _op_case(STATS_ARGS, change, **inputs)


def _agg(change=lambda t: {}, **inputs):
    return _op_case(AGG_ARGS, change, **inputs)


STATS_ERRORS = [
    ErrorCase(_stats(lambda t: {"u": t["u"][..., :2]}), RuntimeError, r"u must be \[B, M, K, 3\], got \[2, 4, 8, 2\]"),
    ErrorCase(_stats(lambda t: {k: t[k].half() for k in ("u", "w", "fc1", "norm1", "fc2")}), RuntimeError,
              "u must be float32 or float64"),
    ErrorCase(_stats(lambda t: {"w": t["w"][:, :, :4]}), RuntimeError,
              r"w must be \[B, M, K\] = \[2, 4, 8\], got \[2, 4, 4\]"),
    ErrorCase(_stats(lambda t: {"idx": t["idx"][:1]}), RuntimeError, r"idx must be \[B, M, K\] = \[2, 4, 8\]"),
    ErrorCase(_stats(lambda t: {"idx": t["idx"].int()}), RuntimeError, "idx must be int64"),
    ErrorCase(_stats(lambda t: {"fc1": t["fc1"][:, :2]}), RuntimeError, r"fc1 must be \[S, 3\] with S >= 1"),
    ErrorCase(_stats(lambda t: {"norm1": t["norm1"][:, :2]}), RuntimeError,
              r"norm1 must be \[B, 3, S\] = \[2, 3, 16\]"),
    ErrorCase(_stats(lambda t: {"fc2": t["fc2"][:, :16]}), RuntimeError, r"fc2 must be \[S, 2S\] = \[16, 32\]"),
    ErrorCase(_stats(lambda t: {"w": t["w"].double()}), RuntimeError, r"w must have the dtype of u"),
    ErrorCase(_stats(lambda t: {"idx": torch.full_like(t["idx"], -3)}), ValueError, "idx must be >= -1",
              reads_values=True),
    ErrorCase(_stats(S=65), RuntimeError, "the CPU kernels support S <= 64", backend_only=True),
]
AGGREGATE_ERRORS = [
    ErrorCase(_agg(lambda t: {"x": t["x"][0]}), RuntimeError, r"x must be \[B, N, Cin\] with B = 2, got \[12, 3\]"),
    ErrorCase(_agg(lambda t: {"x": t["x"].double()}), RuntimeError, "x must have the dtype of u"),
    ErrorCase(_agg(lambda t: {"norm2": t["norm2"][:1]}), RuntimeError, r"norm2 must be \[B, 3, S\] = \[2, 3, 16\]"),
    ErrorCase(_agg(lambda t: {"fc3": t["fc3"].t()}), RuntimeError, r"fc3 must be \[S, 2S\] = \[16, 32\]"),
    ErrorCase(_agg(lambda t: {"idx": t["idx"].clamp_min(0) + 12}), ValueError,
              r"idx must lie in \[-1, N\) = \[-1, 12\)", reads_values=True),
]


# ---- the shared op tester ---------------------------------------------------------------------------------------
def _args(names, **inputs) -> tuple:
    t = op_inputs(**inputs)
    return tuple(t[k] for k in names)


def _compare(out, ref, sample):
    out, ref = (out, ref) if isinstance(out, tuple) else ((out,), (ref,))
    assert len(out) == len(ref)
    for got, want in zip(out, ref):
        assert got.shape == want.shape and got.dtype == want.dtype, (got.shape, want.shape, got.dtype, want.dtype)
        assert_close(got.cpu(), want, **TOL)


def _spec(name, names, reference, grad_args, errors, private_opcheck):
    """The spec of one raw op (``names``: its argument names in op_inputs)."""
    return OpSpec(
        name=name, call=getattr(torch.ops.pointfusion, name), reference=reference, dtypes=(DT,), compare=_compare,
        # the CUDA kernels support S = 16 only (test_fkaconv_errors.py checks their error for S = 4)
        samples=lambda device, dtype: [Sample(_args(names, device=device, dtype=dtype, **kw)) for kw in SHAPES
                                       if device == "cpu" or kw.get("S", 16) == 16],
        grad_args=grad_args, grad_tol=TOL,
        gradcheck_samples=lambda device: [Sample(_args(names, S=S, device=device)) for S in (16, 4)],
        opcheck_samples=lambda device: [_args(names, device=device, requires_grad=rg) for rg in (False, True)],
        private_opcheck_samples=private_opcheck,
        parity_samples=lambda dtype: [Sample(_args(names, B=3, M=M, K=K, N=90, Cin=Cin, dtype=dtype))
                                      for K, Cin, M in PARITY_SHAPES],
        parity_grad_tol=lambda dtype: TOL,
        errors=errors, kernels=("CPU", "Meta", "Autograd"), also_registered=(f"_{name}_backward",))


def _stats_backward_opcheck(device):
    args = _args(STATS_ARGS, device=device)
    mean, _ = torch.ops.pointfusion.fkaconv_stats(*args)
    g = torch.randn_like(mean)
    return [("_fkaconv_stats_backward", (g, g.clone(), mean) + args)]


def _aggregate_backward_opcheck(device):
    args = _args(AGG_ARGS, device=device)
    B, M, S, Cin = args[1].shape[0], args[1].shape[1], args[4].shape[0], args[0].shape[2]
    return [("_fkaconv_aggregate_backward", (torch.randn(B, M, S, Cin, dtype=DT, device=device),) + args)]


class TestFKAConvStatsOp(OpTester):
    spec = _spec("fkaconv_stats", STATS_ARGS, fkaconv_stats_reference, (0, 1, 3, 4, 5), STATS_ERRORS,
                 _stats_backward_opcheck)


class TestFKAConvAggregateOp(OpTester):
    spec = _spec("fkaconv_aggregate", AGG_ARGS, fkaconv_aggregate_reference, (0, 1, 2, 4, 5, 6, 7, 8), AGGREGATE_ERRORS,
                 _aggregate_backward_opcheck)


@pytest.mark.parametrize("Cin", [8, 70])
def test_aggregate_cpu_float32_simd_tiles(Cin):
    # float32 has twice the lanes of float64: its SIMD tiles of the CPU kernels against the float64 oracle (float32
    # rounding of the MLP: measured <= 1e-4 of |value| + 1, values up to ~500)
    t = op_inputs(B=2, M=9, K=16, N=40, Cin=Cin, seed=5, dtype=torch.float32, requires_grad=True)
    args = [t[k] for k in AGG_ARGS]
    ref_args = [a.detach().double().requires_grad_() if a.dtype.is_floating_point else a for a in args]
    F, want = torch.ops.pointfusion.fkaconv_aggregate(*args), fkaconv_aggregate_reference(*ref_args)
    assert_close(F.double(), want, rtol=2e-4, atol=2e-4)
    g = torch.randn(F.shape, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    diff = [0, 1, 2, 4, 5, 6, 7, 8]  # every floating-point argument
    got = torch.autograd.grad(F, [args[i] for i in diff], g.float())
    ref = torch.autograd.grad(want, [ref_args[i] for i in diff], g)
    for i, a, b in zip(diff, got, ref):
        assert_close(a.double(), b, rtol=2e-4, atol=2e-4, msg=lambda m, i=i: f"grad of {AGG_ARGS[i]}: {m}")


def test_fkaconv_double_backward_fails_clearly():
    t = op_inputs(requires_grad=True)
    F = torch.ops.pointfusion.fkaconv_aggregate(*(t[k] for k in AGG_ARGS))
    (gx,) = torch.autograd.grad(F.square().sum(), t["x"], create_graph=True)
    with pytest.raises(RuntimeError, match="double backward is not supported"):
        gx.sum().backward()
