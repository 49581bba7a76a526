"""Errors and registration of FKAConv: the compiled kernels of every fkaconv op, every error message of
ops.fkaconv, of the raw ops (and their fake kernels) and of nn.FKAConv, the CPU kernels' size limit, and the
CUDA device and validation checks."""
from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from conftest import CUDA_SKIP
from fkaconv_cases import AGG_ARGS, OPS, STATS_ARGS, fkaconv_args, op_inputs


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


def _with(**kw):
    def make():
        a = fkaconv_args()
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


@CUDA_SKIP
@pytest.mark.cuda
def test_fkaconv_cuda_errors_and_validation():
    a = {k: (v.cuda() if isinstance(v, torch.Tensor) else v) for k, v in fkaconv_args().items()}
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
