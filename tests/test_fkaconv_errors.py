"""Errors and registration of FKAConv on the shared op tester (tests/op_tester.py): the compiled kernels of every
fkaconv op, every error message of ops.fkaconv (a composite entry: Python over the two ops, checked eagerly and on
fake tensors), of the raw ops fkaconv_stats and fkaconv_aggregate and their fake kernels, and the CPU kernels' size
limit; then nn.FKAConv's arguments and the CUDA device and validation checks."""
from __future__ import annotations

import pytest
import torch
from torch.testing import assert_close

import pointfusion
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from conftest import CUDA_SKIP
from fkaconv_cases import AGG_ARGS, STATS_ARGS, fkaconv_args, op_inputs
from op_tester import ErrorCase, OpErrorTester, OpSpec

FKACONV_ARGS = ("x", "pos", "support", "idx", "weights", "lengths", "support_lengths")


# ---- ops.fkaconv ------------------------------------------------------------------------------------------------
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


class TestFKAConvErrors(OpErrorTester):  # registered kernels and every error message (tests/op_tester.py)
    spec = OpSpec(name="fkaconv", composite=True, kernels=("CPU", "Meta", "Autograd"), errors=FKACONV_ERRORS,
                  also_registered=("fkaconv_stats", "fkaconv_aggregate"),
                  error_call=lambda x, pos, support, idx, w, L, SL: fkaconv(x, pos, support, idx, w, lengths=L,
                                                                            support_lengths=SL))


# ---- the raw ops ------------------------------------------------------------------------------------------------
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


class TestFKAConvStatsOp(OpErrorTester):
    spec = OpSpec(name="fkaconv_stats", kernels=("CPU", "Meta", "Autograd"), errors=STATS_ERRORS,
                  also_registered=("_fkaconv_stats_backward",))


class TestFKAConvAggregateOp(OpErrorTester):
    spec = OpSpec(name="fkaconv_aggregate", kernels=("CPU", "Meta", "Autograd"), errors=AGGREGATE_ERRORS,
                  also_registered=("_fkaconv_aggregate_backward",))


# ---- nn.FKAConv, CUDA ---------------------------------------------------------------------------------------------
def test_module_errors():
    with pytest.raises(ValueError, match="in_channels must be a positive int, got 0"):
        FKAConv(0, 4)
    with pytest.raises(ValueError, match="neighbors must be a positive int"):
        FKAConv(4, 4, neighbors=2.5)
    conv = FKAConv(4, 5)
    with pytest.raises(RuntimeError, match=r"pointfusion::fkaconv: weights\['cv_weight'\] must be"):
        conv(torch.randn(2, 3, 40), torch.rand(2, 3, 40))  # 3 channels into a 4-channel layer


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
