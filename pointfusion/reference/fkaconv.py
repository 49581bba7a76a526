"""Reference of :func:`pointfusion.ops.fkaconv`: the masked, variable-length FKAConv (LightConvPoint v0.2 maths).

With every point and entry valid it equals :class:`pointfusion.reference.LCPFKAConv` on the gathered inputs
(docs/fkaconv.md: the maths and the masking semantics). Letters as in :mod:`pointfusion.reference.lightconvpoint`.

:func:`fkaconv` is one straight-line definition in the order of docs/fkaconv.md (an oracle reads best that way);
its argument checks and the reshaping of the weights are ``_checked_weights``.
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from ._common import lengths_or_full
from .lightconvpoint import lcp_gather

__all__ = ["fkaconv"]

_WEIGHT_KEYS = (
    "fc1", "fc2", "fc3", "bn1_weight", "bn1_bias", "bn2_weight", "bn2_bias",
    "alpha", "beta", "norm_radius", "cv_weight", "cv_bias",
)


def _masked_instance_norm(z, mask, count, weight, bias, eps):
    """InstanceNorm2d over the valid entries of each (sample, channel) M x K plane.

    Args:
        z: [B, S, M, K], finite everywhere (masked entries included).
        mask: [B, 1, M, K] same dtype as z, 1 = valid entry.
        count: [B, 1, 1, 1] number of valid entries, clamped to >= 1.
        weight, bias: [S] affine parameters.
        eps: added to the biased variance.
    """
    mean = (z * mask).sum((2, 3), keepdim=True) / count
    centred = z - mean
    var = (centred * mask).square().sum((2, 3), keepdim=True) / count
    return centred / torch.sqrt(var + eps) * weight[:, None, None] + bias[:, None, None]


def _max_k(h, w):
    """Max over K of ``h * w``, broadcast back over K, as in LightConvPoint.

    No mask is needed: h >= 0 (after ReLU) and w = 0 on invalid entries, so those hold 0, which never
    exceeds the max over the valid entries (>= 0); rows without valid entries give 0. ``torch.max``
    (not ``amax``) routes the gradient to one argmax, like LightConvPoint.
    """
    return torch.max(h * w, dim=3, keepdim=True)[0].expand_as(h)


def _checked_weights(op, x, pos, support, idx, weights):
    """The argument checks of :func:`fkaconv` (ValueError), then its layer weights as matrices.

    Returns:
        (fc1 [S, D], fc2 [S, 2S], fc3 [S, 2S], cv_weight [Cout, Cin, S]); Conv2d shapes are flattened.
    """
    if x.dim() != 3 or pos.dim() != 3 or support.dim() != 3 or idx.dim() != 3:
        raise ValueError(f"{op}: x, pos, support, idx must be 3-D, got {tuple(x.shape)}, "
                         f"{tuple(pos.shape)}, {tuple(support.shape)}, {tuple(idx.shape)}")
    B, Cin, N = x.shape
    D = pos.shape[1]
    M = idx.shape[1]
    if pos.shape != (B, D, N) or support.shape != (B, D, M) or idx.shape[0] != B:
        raise ValueError(f"{op}: expected pos [B, D, N] = [{B}, D, {N}], support [{B}, D, M] and idx "
                         f"[{B}, M, K], got {tuple(pos.shape)}, {tuple(support.shape)}, "
                         f"{tuple(idx.shape)}")
    if idx.dtype != torch.int64:
        raise ValueError(f"{op}: idx must be int64, got {idx.dtype}")
    missing = [k for k in _WEIGHT_KEYS if k not in weights]
    if missing:
        raise ValueError(f"{op}: weights lacks {missing}")

    fc1 = weights["fc1"].flatten(1)
    S = fc1.shape[0]
    fc2 = weights["fc2"].flatten(1)
    fc3 = weights["fc3"].flatten(1)
    cv_weight = weights["cv_weight"]
    if cv_weight.dim() == 4:
        cv_weight = cv_weight.squeeze(2)  # Conv2d layout [Cout, Cin, 1, S]
    if fc1.shape != (S, D) or fc2.shape != (S, 2 * S) or fc3.shape != (S, 2 * S) \
            or cv_weight.dim() != 3 or cv_weight.shape[1:] != (Cin, S):
        raise ValueError(f"{op}: expected fc1 [S, {D}], fc2/fc3 [S, 2S], cv_weight [Cout, {Cin}, S], "
                         f"got {tuple(fc1.shape)}, {tuple(fc2.shape)}, {tuple(fc3.shape)}, "
                         f"{tuple(weights['cv_weight'].shape)}")
    return fc1, fc2, fc3, cv_weight


def fkaconv(x: Tensor, pos: Tensor, support: Tensor, idx: Tensor, weights: dict[str, Optional[Tensor]],
            *, lengths: Optional[Tensor] = None, support_lengths: Optional[Tensor] = None,
            training: bool = False, momentum: float = 0.1, eps: float = 1e-5) -> tuple[Tensor, Tensor]:
    """Masked, variable-length FKAConv (LightConvPoint v0.2 maths), the project's reference.

    One function on purpose (about 110 lines, half of them this docstring): a straight-line definition in the
    order of docs/fkaconv.md reads best for an oracle; the argument checks are ``_checked_weights``.

    A point (input or support) is *valid* when its index is below its cloud's length and all its
    coordinates are finite. A neighbour entry ``idx[b, m, k]`` is *valid* when its support point is
    valid and the index is in [0, N) and names a valid point; -1 means "no neighbour". Invalid entries
    contribute nothing anywhere: not to the max-pools, not to F = X^T A, not to the InstanceNorm
    statistics, not to the running radius. Their values may be anything (NaN included) and receive
    zero gradient. Relative to LightConvPoint, with Kv = number of valid neighbours of a support point:

    * distance weights are renormalised to sum to Kv: ``w = w~ / (S_n + [S_n == 0] + 1e-6) * Kv``;
    * InstanceNorm mean and biased variance are taken over the valid (m, k) entries of each sample and
      channel; one valid entry gives variance 0, so the normalised value is exactly the affine bias;
    * training: ``R <- (1 - momentum) R + momentum * mean(max_k r_mk)``, the mean over all support
      points of the batch that have at least one valid neighbour, the max over those neighbours;
      R is unchanged if there are none. The updated R is used in the same call (as in LightConvPoint);
      eval mode uses the stored R.
    * a support point with no valid neighbour (invalid, past ``support_lengths``, all neighbours
      missing, or in an empty cloud) outputs exactly 0, bias not added.

    With every point and entry valid this equals ``LCPFKAConv`` on the gathered inputs, in training
    and eval, radius update included. Gradients flow to x, pos, support and every weight except
    ``norm_radius``; as in LightConvPoint the distances r (hence the distance weights, except through
    alpha and beta) and the radius carry no gradient.

    Args:
        x: [B, Cin, N] float, input features.
        pos: [B, D, N] float, input coordinates.
        support: [B, D, M] float, support-point coordinates.
        idx: [B, M, K] int64, neighbour indices into the N input points, -1 = missing.
        weights: dict with fc1 [S, D], fc2 [S, 2S], fc3 [S, 2S] (Conv2d-shaped [S, C, 1, 1] accepted),
            bn1_weight, bn1_bias, bn2_weight, bn2_bias [S], alpha, beta, norm_radius (1 element each),
            cv_weight [Cout, Cin, S] ([Cout, Cin, 1, S] accepted), cv_bias [Cout] or None.
            ``lcp_weights`` builds it from an ``LCPFKAConv``. Not modified.
        lengths: optional int [B], valid input points per cloud (default N).
        support_lengths: optional int [B], valid support points per cloud (default M).
        training: whether to update the running radius before using it.
        momentum: running-radius momentum.
        eps: InstanceNorm epsilon.

    Returns:
        (out, new_norm_radius): out [B, Cout, M] float; new_norm_radius, detached, with the shape and
        dtype of ``weights["norm_radius"]`` (equal to it in eval mode).
    """
    op = "fkaconv"
    fc1, fc2, fc3, cv_weight = _checked_weights(op, x, pos, support, idx, weights)
    B, _, N = x.shape
    M, K = idx.shape[1:]
    alpha = weights["alpha"].reshape(())
    beta = weights["beta"].reshape(())
    stored_radius = weights["norm_radius"]
    radius = stored_radius.detach().reshape(())

    dev = pos.device
    lengths = lengths_or_full(lengths, B, N, "lengths", op).to(dev)
    support_lengths = lengths_or_full(support_lengths, B, M, "support_lengths", op).to(dev)
    if N == 0:  # no input point: add one invalid point so that the gathers stay in range
        x = F.pad(x, (0, 1))
        pos = F.pad(pos, (0, 1), value=float("nan"))
        N = 1
    if K == 0:  # no neighbour slot: add one missing neighbour so that the max over K is defined
        idx = F.pad(idx, (0, 1), value=-1)
        K = 1

    # Validity masks. Gathered inputs are replaced by 0 at invalid entries (torch.where right after
    # the gather), so NaN or garbage in padding never reaches an output or a gradient; the values
    # derived at invalid entries stay finite and are excluded by the masks or by w = 0.
    point_ok = torch.isfinite(pos).all(1) & (torch.arange(N, device=dev) < lengths[:, None])  # [B, N]
    support_ok = (torch.isfinite(support).all(1)
                  & (torch.arange(M, device=dev) < support_lengths[:, None]))  # [B, M]
    in_range = (idx >= 0) & (idx < N)
    idx_safe = torch.where(in_range, idx, 0)
    entry_ok = (in_range & support_ok[:, :, None]
                & torch.gather(point_ok, 1, idx_safe.reshape(B, -1)).reshape(B, M, K))  # [B, M, K]
    n_valid = entry_ok.sum(2)  # [B, M]
    row_ok = n_valid > 0  # [B, M]: support points that produce an output
    entry_ok4 = entry_ok[:, None]  # [B, 1, M, K]

    xg = torch.where(entry_ok4, lcp_gather(x, idx_safe), 0.0)  # [B, Cin, M, K]
    q = torch.where(entry_ok4, lcp_gather(pos, idx_safe) - support[..., None], 0.0)  # [B, D, M, K]
    r = torch.sqrt(q.detach().square().sum(1))  # [B, M, K], detached as in LightConvPoint

    if training:
        # r >= 0, so filling invalid entries with 0 leaves the max of rows with a valid entry intact.
        r_max = torch.where(entry_ok, r, 0.0).amax(2)  # [B, M]
        n_rows = row_ok.sum()
        mean_r = torch.where(row_ok, r_max, 0.0).sum() / n_rows.clamp_min(1)
        radius = torch.where(n_rows > 0, radius * (1 - momentum) + mean_r * momentum, radius)

    u = q / radius

    w = torch.where(entry_ok, torch.sigmoid(-alpha * r + beta), 0.0)  # [B, M, K]
    w_sum = w.sum(2, keepdim=True)
    w_sum = w_sum + (w_sum == 0) + 1e-6
    w = (w / w_sum * n_valid[..., None].to(w.dtype)).unsqueeze(1)  # [B, 1, M, K], 0 where invalid

    mask = entry_ok4.to(q.dtype)
    count = mask.sum((2, 3), keepdim=True).clamp_min(1)
    h = F.relu(_masked_instance_norm(torch.einsum("sd,bdmk->bsmk", fc1, u), mask, count,
                                     weights["bn1_weight"], weights["bn1_bias"], eps))
    h = torch.cat([h, _max_k(h, w)], 1)
    h = F.relu(_masked_instance_norm(torch.einsum("sc,bcmk->bsmk", fc2, h), mask, count,
                                     weights["bn2_weight"], weights["bn2_bias"], eps))
    h = torch.cat([h, _max_k(h, w)], 1)
    a = F.relu(torch.einsum("sc,bcmk->bsmk", fc3, h)) * w  # [B, S, M, K], 0 where invalid

    feat = torch.einsum("bcmk,bsmk->bcms", xg, a)  # F = X^T A per support point, [B, Cin, M, S]
    out = torch.einsum("ocs,bcms->bom", cv_weight, feat)  # [B, Cout, M]
    if weights["cv_bias"] is not None:
        out = out + weights["cv_bias"][:, None]
    out = torch.where(row_ok[:, None], out, 0.0)
    return out, radius.reshape(stored_radius.shape).to(stored_radius.dtype)
