"""The raw fkaconv ops (fkaconv_stats, fkaconv_aggregate and their backward ops): gradcheck, end-to-end gradcheck
of ops.fkaconv, torch.library.opcheck, and the double-backward error."""
from __future__ import annotations

import pytest
import torch

from pointfusion import reference
from pointfusion.ops import fkaconv

from fkaconv_cases import AGG_ARGS, DT, STATS_ARGS, leaves, make_lcp, op_inputs
from samples import sample_inputs_fkaconv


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
