"""Shared helpers of the FKAConv tests (tests/test_fkaconv*.py, tests/test_reference_fkaconv.py): a LightConvPoint
layer with every parameter off its init value, inputs of the raw fkaconv ops, the arguments of ops.fkaconv, and
the float64 tolerances. The input clouds themselves are tests/samples.py's sample_inputs_fkaconv."""
from __future__ import annotations

import torch

from pointfusion import reference

from samples import sample_inputs_fkaconv

DT = torch.float64
TOL = dict(rtol=1e-9, atol=1e-11)
RADIUS0, ALPHA, BETA = 0.3, 3.0, 0.5  # make_lcp's running radius and distance-weight parameters
OPS = ("fkaconv_stats", "_fkaconv_stats_backward", "fkaconv_aggregate", "_fkaconv_aggregate_backward")
STATS_ARGS = ("u", "w", "idx", "fc1", "norm1", "fc2")
AGG_ARGS = ("x", "u", "w", "idx", "fc1", "norm1", "fc2", "norm2", "fc3")


def make_lcp(cin, cout, bias=False, *, S=16, seed=0, dtype=DT):
    """An LCPFKAConv with every parameter moved off its init value, so each one matters."""
    torch.manual_seed(seed)
    layer = reference.LCPFKAConv(cin, cout, S, bias=bias).to(dtype)
    with torch.no_grad():
        for bn in (layer.bn1, layer.bn2):
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.normal_(0.0, 0.5)
        layer.alpha.fill_(ALPHA)
        layer.beta.fill_(BETA)
        layer.norm_radius.fill_(RADIUS0)
        if bias:
            layer.cv.bias.normal_()
    return layer


def leaves(*tensors):
    return [t.detach().clone().requires_grad_() for t in tensors]


def trainable(module):
    return [p for p in module.parameters() if p.requires_grad]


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


def fkaconv_args():
    """The arguments of ops.fkaconv on the dense sample, float32: x, pos, support, idx, weights."""
    _, x, pos, support, idx, _, _ = sample_inputs_fkaconv(dtype=torch.float32)[0]
    weights = reference.lcp_weights(make_lcp(4, 5, dtype=torch.float32))
    return dict(x=x, pos=pos, support=support, idx=idx, weights=weights)
