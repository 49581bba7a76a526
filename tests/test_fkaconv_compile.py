"""torch.compile of FKAConv: a FKAConv + BatchNorm block with fullgraph=True (aot_eager, static and dynamic shapes,
forward, backward and the running-radius buffer update) and the ops through Inductor. ops.fkaconv itself compiles
on the shared op tester (tests/test_fkaconv.py, TestFKAConvOp.test_compile_fullgraph: equal to eager exactly)."""
from __future__ import annotations

import copy

import pytest
import torch
from torch.testing import assert_close

from pointfusion.nn import FKAConv

from fkaconv_cases import AGG_ARGS, op_inputs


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
