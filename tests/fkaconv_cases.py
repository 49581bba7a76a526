"""Shared helpers of the FKAConv tests (tests/test_fkaconv*.py, tests/test_reference_fkaconv.py): a LightConvPoint
layer with every parameter off its init value, inputs of the raw fkaconv ops, the arguments of ops.fkaconv, the
float64 tolerances, ops.fkaconv with its weights as positional arguments (for the op tester, tests/op_tester.py),
and the oracle of the raw ops. The input clouds themselves are tests/samples.py's sample_inputs_fkaconv."""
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


# ---- ops.fkaconv for the op tester: every weight a positional argument -------------------------------------------
W_KEYS = ("fc1", "fc2", "fc3", "bn1_weight", "bn1_bias", "bn2_weight", "bn2_bias", "alpha", "beta", "norm_radius",
          "cv_weight", "cv_bias")
# positions of the differentiable arguments of with_flat_weights(fn): x, pos, support and every weight but the radius
FLAT_GRAD_ARGS = (0, 1, 2) + tuple(4 + i for i, k in enumerate(W_KEYS) if k != "norm_radius")


def flat_weights(weights, device="cpu") -> tuple:
    """The weights dict as a tuple in W_KEYS order, detached (cv_bias may be None)."""
    return tuple(None if weights[k] is None else weights[k].detach().to(device) for k in W_KEYS)


def with_flat_weights(fn):
    """``fn(x, pos, support, idx, weights, **kw)`` as ``f(x, pos, support, idx, *flat_weights(weights), **kw)``: the
    op tester differentiates and moves positional tensors, so each weight is one."""
    def call(x, pos, support, idx, *weights, **kwargs):
        return fn(x, pos, support, idx, dict(zip(W_KEYS, weights)), **kwargs)
    return call


# ---- the oracle of the raw ops -----------------------------------------------------------------------------------
# Written from the definition in csrc/include/pointfusion/fkaconv_common.h, per entry of a row [B, M, K]: an entry is
# valid when idx >= 0 and takes part with u = 0, w = 0 otherwise; max-pools over K route their gradient to the lowest
# argmax (torch.max), as the kernels do. Gradients by autograd.
def _norm(z, norm):
    """(z - mean) * scale + shift with norm [B, 3, S] = (mean, scale, shift) per sample; z [B, M, K, S]."""
    return (z - norm[:, None, None, 0]) * norm[:, None, None, 1] + norm[:, None, None, 2]


def _pool_layer(h, w, fc):
    """fc [h; max_k (h w)], the second half the same for every entry of a row."""
    S = h.shape[-1]
    return h @ fc[:, :S].t() + torch.max(h * w[..., None], dim=2, keepdim=True)[0] @ fc[:, S:].t()


def _layers_1_2(u, w, idx, fc1, norm1, fc2):
    ok = idx >= 0
    w = torch.where(ok, w, 0.0)
    h1 = torch.relu(_norm(torch.where(ok[..., None], u, 0.0) @ fc1.t(), norm1))
    return ok, w, _pool_layer(h1, w, fc2)


def fkaconv_stats_reference(u, w, idx, fc1, norm1, fc2):
    """(mean, m2) [B, M, S] of z2 over each row's valid entries (0 for a row without any)."""
    ok, _, z2 = _layers_1_2(u, w, idx, fc1, norm1, fc2)
    okf = ok[..., None].to(z2.dtype)
    mean = (z2 * okf).sum(2) / okf.sum(2).clamp_min(1)
    return mean, ((z2 - mean[:, :, None]).square() * okf).sum(2)


def fkaconv_aggregate_reference(x, u, w, idx, fc1, norm1, fc2, norm2, fc3):
    """F [B, M, S, Cin] = sum over the valid entries k of A[k, s] x[idx_k, c], A = relu(fc3 [h2; max h2 w]) w."""
    ok, w, z2 = _layers_1_2(u, w, idx, fc1, norm1, fc2)
    a = torch.relu(_pool_layer(torch.relu(_norm(z2, norm2)), w, fc3)) * w[..., None]
    B, M, K = idx.shape
    xg = torch.gather(x, 1, idx.clamp_min(0).reshape(B, M * K, 1).expand(B, M * K, x.shape[2])).reshape(B, M, K, -1)
    return torch.einsum("bmks,bmkc->bmsc", a, torch.where(ok[..., None], xg, 0.0))
