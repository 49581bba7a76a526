"""FKAConv on CUDA: CPU/CUDA parity of ops.fkaconv (outputs, radius, every gradient), of the raw ops at every
lane/channel loop shape, and bitwise determinism under torch.use_deterministic_algorithms."""
from __future__ import annotations

import copy

import pytest
import torch
from torch.testing import assert_close

from pointfusion import reference
from pointfusion.nn import FKAConv
from pointfusion.ops import fkaconv

from conftest import CUDA_SKIP
from fkaconv_cases import AGG_ARGS, DT, STATS_ARGS, TOL, make_lcp, op_inputs, trainable
from samples import sample_inputs_fkaconv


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
