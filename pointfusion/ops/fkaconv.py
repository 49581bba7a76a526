"""``pointfusion.ops.fkaconv``: the FKAConv layer (LightConvPoint v0.2 maths, masked variable-length batches).

Decomposition (docs/fkaconv.md). Per support point ("row") m with K neighbour entries and S kernel elements:

1. ATen, cheap per-entry work (3-4 values per entry): validity masks, centred neighbour coordinates
   q = pos[idx] - support, distances r (detached), the running-radius update, u = q / R, the distance weights w.
2. ATen, InstanceNorm 1 statistics: z1 = fc1 u is linear in u, so its masked per-sample mean and biased
   variance are fc1 mean(u) and diag(fc1 Cov(u) fc1^T), from the 3 x 3 moments of u. No custom op needed.
3. ``fkaconv_stats`` (custom op): per row, the mean and the sum of squared deviations (Chan's partials) of the
   layer-2 pre-activations z2 over the valid entries; ATen combines the rows into the per-sample mean and
   variance deterministically. Its backward, ``_fkaconv_stats_backward``, recomputes layers 1-2 per row.
4. ``fkaconv_aggregate`` (custom op): the whole alignment MLP and F[b, m, s, c] = sum_k x[b, idx, c] A[b, m, k, s]
   per row, without writing the gathered features or any MLP intermediate. ``_fkaconv_aggregate_backward``
   recomputes the MLP per row; grad_x is a deterministic gather over each point's incoming entries.
5. ATen: the Cout x (S Cin) mixing GEMM (+ bias), and 0 for support points without a valid neighbour.

Both normalised layers reach the ops as per-sample ``norm = [mean, scale, shift]`` blocks [B, 3, S] (built in
ATen from the statistics and the affine parameters), so autograd through the statistics is plain ATen.

Mixed precision: coordinates, the alignment MLP and F are computed in the dtype of ``pos`` (float32 or
float64; autocast is disabled for that part and the ops are registered to run in float32 under autocast);
features of any floating dtype are upcast. The mixing GEMM follows autocast. Outside autocast the output has
the dtype of ``x``.

Determinism: every kernel, forward and backward, CPU and CUDA, is free of floating-point atomics; the
reductions run in a fixed order (per-chunk partials summed by ATen), so results are reproducible run to run.

:func:`fkaconv` runs the steps in order: ``_entries`` (1), ``_norm1`` (2), ``_norm2`` (3), the aggregate op (4)
and ``_mix`` (5).
"""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .. import _config
from ._common import Checks, call_op, check_ranges, reference_fallback, register_autocast_fp32

__all__ = ["fkaconv"]

_WEIGHT_KEYS = ("fc1", "fc2", "fc3", "bn1_weight", "bn1_bias", "bn2_weight", "bn2_bias", "alpha", "beta",
                "norm_radius", "cv_weight", "cv_bias")


# devices whose value checks always run: reading a CPU tensor back is no device sync (tests empty this to run the
# accelerator path on the CPU)
_ALWAYS_CHECKED = ("cpu",)


_CHECK = Checks("fkaconv")


def _check_args(x, pos, support, idx, weights, lengths, support_lengths):
    """Shape, dtype and device checks of :func:`fkaconv` (RuntimeError), before any computation."""
    if x.dim() != 3:
        _CHECK.fail(f"x must be [B, Cin, N], got {list(x.shape)}")
    B, Cin, N = x.shape
    if pos.dim() != 3 or tuple(pos.shape) != (B, 3, N):
        _CHECK.fail(f"pos must be [B, 3, N] = [{B}, 3, {N}], got {list(pos.shape)}")
    if support.dim() != 3 or support.shape[0] != B or support.shape[1] != 3:
        _CHECK.fail(f"support must be [B, 3, M] with B = {B}, got {list(support.shape)}")
    M = support.shape[2]
    if idx.dim() != 3 or idx.shape[0] != B or idx.shape[1] != M:
        _CHECK.fail(f"idx must be [B, M, K] = [{B}, {M}, K], got {list(idx.shape)}")
    if idx.dtype != torch.int64:
        _CHECK.fail(f"idx must be int64, got {idx.dtype}")
    if pos.dtype not in (torch.float32, torch.float64):
        _CHECK.fail(f"pos must be float32 or float64, got {pos.dtype}")
    if support.dtype != pos.dtype:
        _CHECK.fail(f"support must have the dtype of pos ({pos.dtype}), got {support.dtype}")
    if not x.dtype.is_floating_point:
        _CHECK.fail(f"x must be a floating-point tensor, got {x.dtype}")
    for name, t in (("x", x), ("support", support), ("idx", idx)):
        if t.device != pos.device:
            _CHECK.fail(f"{name} must be on the device of pos ({pos.device}), got {t.device}")
    _CHECK.lengths("lengths", lengths, B, pos.device)
    _CHECK.lengths("support_lengths", support_lengths, B, pos.device)

    missing = [k for k in _WEIGHT_KEYS if k not in weights]
    if missing:
        _CHECK.fail(f"weights lacks {missing}")
    fc1 = weights["fc1"]
    if fc1.dim() not in (2, 4) or fc1.shape[1] != 3 or fc1.numel() != fc1.shape[0] * 3 or fc1.shape[0] < 1:
        _CHECK.fail(f"weights['fc1'] must be [S, 3] (or Conv2d [S, 3, 1, 1]), got {list(fc1.shape)}")
    S = fc1.shape[0]
    for key in ("fc2", "fc3"):
        t = weights[key]
        if t.dim() not in (2, 4) or tuple(t.shape[:2]) != (S, 2 * S) or t.numel() != 2 * S * S:
            _CHECK.fail(f"weights['{key}'] must be [S, 2S] = [{S}, {2 * S}] (or Conv2d [S, 2S, 1, 1]), got "
                        f"{list(t.shape)}")
    for key in ("bn1_weight", "bn1_bias", "bn2_weight", "bn2_bias"):
        if tuple(weights[key].shape) != (S,):
            _CHECK.fail(f"weights['{key}'] must be [S] = [{S}], got {list(weights[key].shape)}")
    for key in ("alpha", "beta", "norm_radius"):
        if weights[key].numel() != 1:
            _CHECK.fail(f"weights['{key}'] must have one element, got {list(weights[key].shape)}")
    cv = weights["cv_weight"]
    if not (cv.dim() == 3 and tuple(cv.shape[1:]) == (Cin, S)) and \
            not (cv.dim() == 4 and tuple(cv.shape[1:]) == (Cin, 1, S)):
        _CHECK.fail(f"weights['cv_weight'] must be [Cout, Cin, S] = [Cout, {Cin}, {S}] "
                    f"(or Conv2d [Cout, Cin, 1, S]), got {list(cv.shape)}")
    bias = weights["cv_bias"]
    if bias is not None and tuple(bias.shape) != (cv.shape[0],):
        _CHECK.fail(f"weights['cv_bias'] must be [Cout] = [{cv.shape[0]}] or None, got {list(bias.shape)}")
    for key in _WEIGHT_KEYS:
        t = weights[key]
        if t is not None and t.device != pos.device:
            _CHECK.fail(f"weights['{key}'] must be on the device of pos ({pos.device}), got {t.device}")


def _check_values(idx: Tensor, N: int, lengths, support_lengths, M: int) -> None:
    """Value checks (ValueError). They synchronise with the device: always run on the CPU, on CUDA only when
    value checks are on; never inside torch.compile. Unchecked out-of-range values are treated as missing."""
    if torch.compiler.is_compiling():
        return
    if idx.device.type not in _ALWAYS_CHECKED and not _config.value_checks_enabled():
        return
    check_ranges("fkaconv", [("lengths", lengths, 0, N, f"[0, N] = [0, {N}]"),
                             ("support_lengths", support_lengths, 0, M, f"[0, M] = [0, {M}]"),
                             ("idx", idx, -1, N - 1, f"[-1, N) = [-1, {N})")])  # the first bad one raises


def fkaconv(x: Tensor, pos: Tensor, support: Tensor, idx: Tensor, weights: dict[str, Optional[Tensor]], *,
            lengths: Optional[Tensor] = None, support_lengths: Optional[Tensor] = None, training: bool = False,
            momentum: float = 0.1, eps: float = 1e-5) -> tuple[Tensor, Tensor]:
    """FKAConv of padded, variable-length clouds with the fused kernels: the functional form of
    :class:`pointfusion.nn.FKAConv`, with the contract of :func:`pointfusion.reference.fkaconv` (which the opt-in
    reference fallback, ``pointfusion.set_use_reference(True)``, runs instead).

    A point (input or support) is valid when its index is below its cloud's length and its coordinates are
    finite. A neighbour entry ``idx[b, m, k]`` is valid when it names a valid point and its support point is
    valid. Invalid entries are excluded from the max-pools, F = X^T A, both InstanceNorm statistics and the
    running radius, and receive no gradient. Relative to LightConvPoint (identical when everything is valid):
    distance weights are renormalised to sum to the number of valid neighbours Kv; one valid entry in a sample
    gives the affine bias (zero variance); a support point without valid neighbour outputs exactly 0.

    Args:
        x: [B, Cin, N] features, any floating dtype (computed in the dtype of ``pos``).
        pos: [B, 3, N] float32/float64 input coordinates.
        support: [B, 3, M], dtype of ``pos``: support-point coordinates.
        idx: [B, M, K] int64 neighbour indices into the N points, -1 = none. Values must lie in [-1, N)
            (checked on the CPU, and on CUDA while value checks are on; otherwise out-of-range = missing).
        weights: dict with fc1 [S, 3], fc2 and fc3 [S, 2S] (Conv2d shapes accepted), bn1_weight, bn1_bias,
            bn2_weight, bn2_bias [S], alpha, beta, norm_radius (one element each), cv_weight [Cout, Cin, S]
            ([Cout, Cin, 1, S] accepted), cv_bias [Cout] or None (see ``pointfusion.reference.lcp_weights``).
        lengths: optional int64 [B], valid input points per cloud (default N).
        support_lengths: optional int64 [B], valid support points per cloud (default M).
        training: update the running radius (before using it) as LightConvPoint does in training mode.
        momentum: running-radius momentum.
        eps: InstanceNorm epsilon (both norms).

    Returns:
        (out, new_norm_radius): out [B, Cout, M]; new_norm_radius detached, with the shape and dtype of
        ``weights["norm_radius"]`` (unchanged in eval mode). Gradients reach x, pos, support and every weight
        except norm_radius (distances and radius are detached, as in LightConvPoint).

    Raises:
        RuntimeError: bad shapes, dtypes or devices. ValueError: lengths or idx values out of range.
    """
    if (ref := reference_fallback("fkaconv")) is not None:
        return ref(x, pos, support, idx, weights, lengths=lengths, support_lengths=support_lengths,
                   training=training, momentum=momentum, eps=eps)
    _check_args(x, pos, support, idx, weights, lengths, support_lengths)
    N, M, K = x.shape[2], idx.shape[1], idx.shape[2]
    _check_values(idx, N, lengths, support_lengths, M)
    cdt, dev = pos.dtype, pos.device
    out_dtype = x.dtype
    if N == 0:  # no input point: one invalid point keeps the gathers in range
        x = torch.nn.functional.pad(x, (0, 1))
        pos = torch.nn.functional.pad(pos, (0, 1), value=float("nan"))
    if K == 0:  # no neighbour slot: one missing neighbour keeps the max over K defined
        idx = torch.nn.functional.pad(idx, (0, 1), value=-1)

    with torch.autocast(dev.type, enabled=False):
        wd = {k: _as_dtype(weights[k], cdt) for k in _WEIGHT_KEYS}
        fc1 = wd["fc1"].reshape(-1, 3)
        S = fc1.shape[0]
        fc2 = wd["fc2"].reshape(S, 2 * S)
        fc3 = wd["fc3"].reshape(S, 2 * S)
        radius = wd["norm_radius"].detach().reshape(())
        u, w, idx_c, entry_ok, nv, row_ok, radius = _entries(pos, support, idx, lengths, support_lengths,
                                                             wd["alpha"], wd["beta"], radius, training, momentum)
        count = nv.sum(1).clamp_min(1)  # [B], valid entries per sample
        norm1 = _norm1(u, entry_ok, count, fc1, wd["bn1_weight"], wd["bn1_bias"], eps)
        norm2 = _norm2(u, w, idx_c, fc1, norm1, fc2, nv, count, wd["bn2_weight"], wd["bn2_bias"], eps)

        # 4. alignment MLP + aggregation, x points-major (one copy for the layout and the dtype together).
        x_t = x.transpose(1, 2).to(cdt, memory_format=torch.contiguous_format)  # [B, N, Cin]
        feat = call_op(torch.ops.pointfusion.fkaconv_aggregate.default, x_t, u, w, idx_c, fc1, norm1, fc2, norm2,
                       fc3)

    out = _mix(feat, wd["cv_weight"], wd["cv_bias"], row_ok)
    if out.dtype != out_dtype and not torch.is_autocast_enabled(dev.type):
        out = out.to(out_dtype)
    stored_radius = weights["norm_radius"]
    new_radius = radius.detach().reshape(stored_radius.shape)
    return out, _as_dtype(new_radius, stored_radius.dtype)


def _entries(pos, support, idx, lengths, support_lengths, alpha, beta, radius, training: bool, momentum: float):
    """Step 1: validity, centred coordinates, distances, running radius, distance weights.

    Validity travels with the coordinates: the gather table is pos with one NaN column (index N) appended and
    padded points set to NaN, missing / out-of-range indices are sent to column N, so an entry names a valid point
    exactly when its gathered coordinates are finite (valid points are finite by definition).

    Returns:
        (u [B, M, K, 3] (q / radius, 0 at invalid entries), w [B, M, K] (0 at invalid entries), idx_c [B, M, K]
        (-1 at invalid entries), entry_ok [B, M, K] bool, nv [B, M] valid entries per row in the dtype of pos,
        row_ok [B, M] (rows with a valid entry), radius (updated in training)).
    """
    B, _, N = pos.shape
    M, K = idx.shape[1], idx.shape[2]
    dev = pos.device
    table = torch.nn.functional.pad(pos, (0, 1), value=float("nan"))  # [B, 3, N + 1]
    if lengths is not None:
        table = torch.where(torch.arange(N + 1, device=dev) < lengths[:, None, None], table, float("nan"))
    if support is pos and support_lengths is lengths:  # the module's default: support = pos
        support_ok = _all_finite(table[:, :, :M], 1)  # [B, M]
    else:
        support_ok = _all_finite(support, 1)
        if support_lengths is not None:
            support_ok = support_ok & (torch.arange(M, device=dev) < support_lengths[:, None])
    idx_e = idx.clamp(-1, N).remainder(N + 1)  # [B, M, K] in [0, N]; -1 and out of range -> N
    nbr = torch.gather(table.transpose(1, 2), 1, idx_e.reshape(B, M * K, 1).expand(B, M * K, 3))
    nbr = nbr.reshape(B, M, K, 3)
    entry_ok = _all_finite(nbr, 3) & support_ok[:, :, None]  # [B, M, K]
    idx_c = torch.where(entry_ok, idx_e, -1)
    n_valid = entry_ok.sum(2)  # [B, M]
    row_ok = n_valid > 0
    nv = n_valid.to(pos.dtype)

    q = torch.where(entry_ok[..., None], nbr - support.transpose(1, 2)[:, :, None, :], 0.0)  # 0 where invalid
    r = torch.linalg.vector_norm(q.detach(), dim=3)  # [B, M, K]; detached as in LightConvPoint; 0 where invalid
    if training:
        r_max = r.amax(2)  # r >= 0 and 0 at invalid entries: rows with a valid entry keep their max, others 0
        n_rows = row_ok.sum()
        mean_r = r_max.sum() / n_rows.clamp_min(1)
        radius = torch.where(n_rows > 0, radius * (1 - momentum) + mean_r * momentum, radius)
    u = q / radius  # [B, M, K, 3], 0 at invalid entries

    # sigmoid(-alpha r + beta) written as beta - alpha r (bitwise the same), renormalised to sum to n_valid;
    # where every weight of a row is 0 any positive denominator gives 0, so (S_n == 0) needs no term
    w = torch.where(entry_ok, torch.sigmoid(beta.reshape(()) - alpha.reshape(()) * r), 0.0)
    w = w / (w.sum(2, keepdim=True) + 1e-6) * nv[..., None]  # [B, M, K], 0 where invalid
    return u, w, idx_c, entry_ok, nv, row_ok, radius


def _norm1(u, entry_ok, count, fc1, weight, bias, eps: float) -> Tensor:
    """Step 2: the InstanceNorm 1 block [B, 3, S] = (mean, scale, shift) from the moments of u (z1 = fc1 u is
    linear); u is 0 at invalid entries, count [B] the valid entries per sample (>= 1)."""
    B, M, K, _ = u.shape
    mean_u = u.sum((1, 2)) / count[:, None]  # [B, 3]
    centred = ((u - mean_u[:, None, None]) * entry_ok[..., None]).reshape(B, M * K, 3)
    cov = torch.bmm(centred.transpose(1, 2), centred) / count[:, None, None]  # [B, 3, 3]
    mean1 = mean_u @ fc1.t()  # [B, S]
    var1 = ((cov @ fc1.t()) * fc1.t()).sum(1).clamp_min(0)  # diag(fc1 cov fc1^T), [B, S]
    return torch.stack([mean1, weight / torch.sqrt(var1 + eps), bias.expand(B, fc1.shape[0])], 1)


def _norm2(u, w, idx_c, fc1, norm1, fc2, nv, count, weight, bias, eps: float) -> Tensor:
    """Step 3: the InstanceNorm 2 block [B, 3, S] from the per-row partials of ``fkaconv_stats`` (Chan's parallel
    combination); nv [B, M] valid entries per row, count [B] per sample."""
    row_mean, row_m2 = call_op(torch.ops.pointfusion.fkaconv_stats.default, u, w, idx_c, fc1, norm1, fc2)
    n_row = nv[..., None]  # [B, M, 1]
    n_tot = count[:, None]  # [B, 1]
    mean2 = (n_row * row_mean).sum(1) / n_tot  # [B, S]
    var2 = (row_m2.sum(1) + (n_row * (row_mean - mean2[:, None]).square()).sum(1)) / n_tot
    return torch.stack([mean2, weight / torch.sqrt(var2 + eps), bias.expand(u.shape[0], fc1.shape[0])], 1)


def _mix(feat: Tensor, cv_weight: Tensor, cv_bias: Optional[Tensor], row_ok: Tensor) -> Tensor:
    """Step 5: the mixing GEMM out[b] = W' F[b]^T with W' [Cout, S * Cin] (follows autocast), the bias, and 0 for
    the support points without a valid neighbour. feat [B, M, S, Cin], row_ok [B, M]; returns [B, Cout, M]."""
    B, M, S, Cin = feat.shape
    cout = cv_weight.shape[0]
    w_mix = cv_weight.reshape(cout, Cin, S).transpose(1, 2).reshape(cout, S * Cin)
    out = torch.matmul(w_mix, feat.reshape(B, M, S * Cin).transpose(1, 2))  # [B, Cout, M]
    if cv_bias is not None:
        out = out + _as_dtype(cv_bias, out.dtype)[:, None]
    return torch.where(row_ok[:, None], out, 0.0)


def _all_finite(t: Tensor, dim: int) -> Tensor:
    """``torch.isfinite(t).all(dim)`` in two kernels instead of five (isfinite is abs, ==, != and a product):
    t * 0 is 0 exactly for finite t and NaN for inf and NaN."""
    return (t.detach() * 0 == 0).all(dim)


def _as_dtype(t: Optional[Tensor], dtype: torch.dtype) -> Optional[Tensor]:
    """``t.to(dtype)`` without the dispatch when it is a no-op (None stays None)."""
    return t if t is None or t.dtype == dtype else t.to(dtype)


# ---- fake kernels: the same checks as csrc/fkaconv.cpp, then the output shapes -------------------------------------
def _check_same(check: Checks, name: str, t: Tensor, u: Tensor) -> None:
    check(t.dtype == u.dtype, f"{name} must have the dtype of u ({u.dtype}), got {t.dtype}")
    check(t.device == u.device, f"{name} must be on the device of u ({u.device}), got {t.device}")


def _check_inputs(check: Checks, x, u, w, idx, fc1, norm1, fc2, norm2, fc3) -> None:
    check(u.dim() == 4 and u.shape[3] == 3, f"u must be [B, M, K, 3], got {list(u.shape)}")
    check(u.dtype in (torch.float32, torch.float64), f"u must be float32 or float64, got {u.dtype}")
    B, M, K = u.shape[0], u.shape[1], u.shape[2]
    check(w.dim() == 3 and tuple(w.shape) == (B, M, K), f"w must be [B, M, K] = [{B}, {M}, {K}], got {list(w.shape)}")
    check(idx.dim() == 3 and tuple(idx.shape) == (B, M, K),
          f"idx must be [B, M, K] = [{B}, {M}, {K}], got {list(idx.shape)}")
    check(idx.dtype == torch.int64, f"idx must be int64, got {idx.dtype}")
    check(fc1.dim() == 2 and fc1.shape[1] == 3 and fc1.shape[0] >= 1,
          f"fc1 must be [S, 3] with S >= 1, got {list(fc1.shape)}")
    S = fc1.shape[0]
    check(norm1.dim() == 3 and tuple(norm1.shape) == (B, 3, S),
          f"norm1 must be [B, 3, S] = [{B}, 3, {S}], got {list(norm1.shape)}")
    check(fc2.dim() == 2 and tuple(fc2.shape) == (S, 2 * S),
          f"fc2 must be [S, 2S] = [{S}, {2 * S}], got {list(fc2.shape)}")
    if norm2 is not None:
        check(norm2.dim() == 3 and tuple(norm2.shape) == (B, 3, S),
              f"norm2 must be [B, 3, S] = [{B}, 3, {S}], got {list(norm2.shape)}")
    if fc3 is not None:
        check(fc3.dim() == 2 and tuple(fc3.shape) == (S, 2 * S),
              f"fc3 must be [S, 2S] = [{S}, {2 * S}], got {list(fc3.shape)}")
    if x is not None:
        check(x.dim() == 3 and x.shape[0] == B, f"x must be [B, N, Cin] with B = {B}, got {list(x.shape)}")
        _check_same(check, "x", x, u)
    _check_same(check, "w", w, u)
    check(idx.device == u.device, f"idx must be on the device of u ({u.device}), got {idx.device}")
    for name, t in (("fc1", fc1), ("norm1", norm1), ("fc2", fc2), ("norm2", norm2), ("fc3", fc3)):
        if t is not None:
            _check_same(check, name, t, u)
    if u.device.type == "cpu":
        check(S <= 64, f"the CPU kernels support S <= 64 kernel elements, got S = {S}")
    elif u.device.type == "cuda":
        check(S == 16, f"the CUDA kernels support S = 16 kernel elements, got S = {S}")
        check(B <= 65535, f"the CUDA kernels support B <= 65535, got B = {B}")


def _check_like(check: Checks, name: str, t: Tensor, sizes: tuple, u: Tensor) -> None:
    check(tuple(t.shape) == tuple(sizes), f"{name} must be {list(sizes)}, got {list(t.shape)}")
    _check_same(check, name, t, u)


@torch.library.register_fake("pointfusion::fkaconv_stats")
def _stats_fake(u, w, idx, fc1, norm1, fc2):
    _check_inputs(Checks("fkaconv_stats"), None, u, w, idx, fc1, norm1, fc2, None, None)
    shape = (u.shape[0], u.shape[1], fc1.shape[0])
    return u.new_empty(shape), u.new_empty(shape)


@torch.library.register_fake("pointfusion::_fkaconv_stats_backward")
def _stats_backward_fake(grad_mean, grad_m2, mean, u, w, idx, fc1, norm1, fc2):
    check = Checks("_fkaconv_stats_backward")
    _check_inputs(check, None, u, w, idx, fc1, norm1, fc2, None, None)
    shape = (u.shape[0], u.shape[1], fc1.shape[0])
    for name, t in (("grad_mean", grad_mean), ("grad_m2", grad_m2), ("mean", mean)):
        _check_like(check, name, t, shape, u)
    return (torch.empty_like(u, memory_format=torch.contiguous_format),
            torch.empty_like(w, memory_format=torch.contiguous_format),
            fc1.new_empty(fc1.shape), norm1.new_empty(norm1.shape), fc2.new_empty(fc2.shape))


@torch.library.register_fake("pointfusion::fkaconv_aggregate")
def _aggregate_fake(x, u, w, idx, fc1, norm1, fc2, norm2, fc3):
    _check_inputs(Checks("fkaconv_aggregate"), x, u, w, idx, fc1, norm1, fc2, norm2, fc3)
    return u.new_empty((u.shape[0], u.shape[1], fc1.shape[0], x.shape[2]))


@torch.library.register_fake("pointfusion::_fkaconv_aggregate_backward")
def _aggregate_backward_fake(grad_F, x, u, w, idx, fc1, norm1, fc2, norm2, fc3):
    check = Checks("_fkaconv_aggregate_backward")
    _check_inputs(check, x, u, w, idx, fc1, norm1, fc2, norm2, fc3)
    _check_like(check, "grad_F", grad_F, (u.shape[0], u.shape[1], fc1.shape[0], x.shape[2]), u)
    return tuple(torch.empty_like(t, memory_format=torch.contiguous_format)
                 for t in (x, u, w, fc1, norm1, fc2, norm2, fc3))


# ---- autograd: each backward is a custom op that recomputes the MLP (nothing per entry is saved) ---------------
def _stats_setup_context(ctx, inputs, output):
    u, w, idx, fc1, norm1, fc2 = inputs
    ctx.save_for_backward(u, w, idx, fc1, norm1, fc2, output[0])


def _stats_backward(ctx, grad_mean, grad_m2):
    u, w, idx, fc1, norm1, fc2, mean = ctx.saved_tensors
    grad_mean = torch.zeros_like(mean) if grad_mean is None else grad_mean
    grad_m2 = torch.zeros_like(mean) if grad_m2 is None else grad_m2
    gu, gw, gfc1, gnorm1, gfc2 = call_op(torch.ops.pointfusion._fkaconv_stats_backward.default,
        grad_mean, grad_m2, mean, u, w, idx, fc1, norm1, fc2)
    need = ctx.needs_input_grad
    return (gu if need[0] else None, gw if need[1] else None, None, gfc1 if need[3] else None,
            gnorm1 if need[4] else None, gfc2 if need[5] else None)


def _aggregate_setup_context(ctx, inputs, output):
    ctx.save_for_backward(*inputs)


def _aggregate_backward(ctx, grad_F):
    x, u, w, idx, fc1, norm1, fc2, norm2, fc3 = ctx.saved_tensors
    grads = call_op(torch.ops.pointfusion._fkaconv_aggregate_backward.default, grad_F, x, u, w, idx, fc1, norm1, fc2,
                                                                      norm2, fc3)
    grads = list(grads[:3]) + [None] + list(grads[3:])  # idx has no gradient
    return tuple(g if need else None for g, need in zip(grads, ctx.needs_input_grad))


def _no_double_backward(op: str):
    def backward(ctx, *grads):
        Checks(op).fail("double backward is not supported")

    return backward


torch.library.register_autograd("pointfusion::fkaconv_stats", _stats_backward, setup_context=_stats_setup_context)
torch.library.register_autograd("pointfusion::fkaconv_aggregate", _aggregate_backward,
                                setup_context=_aggregate_setup_context)
for _op in ("_fkaconv_stats_backward", "_fkaconv_aggregate_backward"):
    torch.library.register_autograd(f"pointfusion::{_op}", _no_double_backward(_op[1:]),
                                    setup_context=lambda ctx, inputs, output: None)
register_autocast_fp32("fkaconv_stats")
register_autocast_fp32("fkaconv_aggregate")
