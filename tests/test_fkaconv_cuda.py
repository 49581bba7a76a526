"""FKAConv on CUDA: bitwise determinism under torch.use_deterministic_algorithms. The CPU/CUDA parity of ops.fkaconv
(outputs, radius, every gradient) and of the raw ops at every lane/channel loop shape (values and gradients, hence
the backward ops) runs on the shared op tester: TestFKAConvOp.test_cpu_cuda_parity (tests/test_fkaconv.py) and
TestFKAConvStatsOp / TestFKAConvAggregateOp.test_cpu_cuda_parity (tests/test_fkaconv_ops.py)."""
from __future__ import annotations

import copy

import pytest
import torch

from pointfusion.nn import FKAConv

from conftest import CUDA_SKIP
from fkaconv_cases import trainable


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
