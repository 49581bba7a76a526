"""Pure-PyTorch reference of the FKAConv layer and of support-point sampling.

Source transcribed: LightConvPoint v0.2 (tag 8935496 according to docs/fkaconv_spec.md), files
``lightconvpoint/nn/conv_fkaconv.py`` (class ``FKAConv``) and ``lightconvpoint/nn/layer_base.py``
(class ``Conv``, the gather). The stored copy read for this transcription is valeoai/LightConvPoint
commit 7d3b06d9bf147c9385be7b8138d0b0dd1302bd32; commit 8935496 itself was not in the index, the spec
reports the conv file md5-identical from v0.2 to master. Quantized sampling follows
``quantized_pick_knn`` in ``lightconvpoint/src/knn_quantized.cxx``, read from the LightConvPoint copy
vendored in valeoai/POCO commit 5ed80cafc72bc934fb2a349efa0f1fc7a5acdafe.

Letters (house style §4.4): B batch, N input points, M support points, K neighbours, S kernel
elements (16 in every FKAConv network), Cin/Cout channels, D = 3 coordinates. LightConvPoint's own code
writes N for support points and M (``kernel_size``) for kernel elements.

Contents:
    * ``LCPFKAConv``: LightConvPoint's ``FKAConv`` module, same parameter names, shapes and init. It is
      the weight-compatibility oracle and works on already gathered, dense neighbourhoods.
    * ``lcp_gather`` / ``lcp_weights``: the gather of LightConvPoint's ``Conv`` wrapper, and the
      ``fkaconv`` weight dict of an ``LCPFKAConv``.
    * ``fkaconv``: the project's masked, variable-length FKAConv. Identical to ``LCPFKAConv`` when
      nothing is masked.
    * ``sample_support``: quantized / random / farthest-point support sampling over padded clouds.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["LCPFKAConv", "fkaconv", "lcp_gather", "lcp_weights", "sample_support"]


class LCPFKAConv(nn.Module):
    """LightConvPoint v0.2 ``FKAConv`` (``kernel_separation=False``, the only setting FKAConv uses).

    Parameters (names and shapes as in LightConvPoint, so its state dicts load with ``strict=True``):
    ``cv`` Conv2d(Cin, Cout, (1, S), bias=bias); ``norm_radius`` [1], a Parameter with
    ``requires_grad=False``, init 1, running mean with momentum 0.1; ``alpha``, ``beta`` [1], init 1;
    ``fc1`` Conv2d(D, S, 1), ``fc2`` and ``fc3`` Conv2d(2S, S, 1), all without bias; ``bn1``, ``bn2``
    InstanceNorm2d(S, affine=True). Modules are created in LightConvPoint's order, so under the same
    seed the default PyTorch init draws the same values.

    Args:
        in_channels: Cin.
        out_channels: Cout.
        kernel_size: S, the number of kernel elements.
        bias: whether ``cv`` has a bias (LightConvPoint default: False).
        dim: D, the spatial dimension.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 16, bias: bool = False,
                 dim: int = 3):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.kernel_size = kernel_size
        self.bias = bias
        self.dim = dim

        self.cv = nn.Conv2d(in_channels, out_channels, (1, kernel_size), bias=bias)

        self.norm_radius_momentum = 0.1
        self.norm_radius = nn.Parameter(torch.ones(1), requires_grad=False)
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.ones(1))

        self.fc1 = nn.Conv2d(dim, kernel_size, 1, bias=False)
        self.fc2 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.fc3 = nn.Conv2d(2 * kernel_size, kernel_size, 1, bias=False)
        self.bn1 = nn.InstanceNorm2d(kernel_size, affine=True)
        self.bn2 = nn.InstanceNorm2d(kernel_size, affine=True)

    def forward(self, x: Tensor, pos: Tensor, support: Tensor) -> Tensor:
        """Computes the features of the support points.

        In training mode ``norm_radius`` is updated in place before it is used, as in LightConvPoint.

        Args:
            x: [B, Cin, M, K] float, features of the K neighbours of each support point.
            pos: [B, D, M, K] float, coordinates of those neighbours.
            support: [B, D, M] float, coordinates of the support points.

        Returns:
            [B, Cout, M] float. (LightConvPoint also returns ``support`` unchanged; dropped here.)
        """
        pts = pos - support.unsqueeze(3)

        # The distances carry no gradient: the distance weights only train alpha and beta.
        distances = torch.sqrt((pts.detach() ** 2).sum(1))

        if self.training:
            mean_radius = distances.max(2)[0].mean()
            self.norm_radius.data = (
                self.norm_radius.data * (1 - self.norm_radius_momentum)
                + mean_radius * self.norm_radius_momentum
            )

        pts = pts / self.norm_radius

        # Weights from the raw distances (not divided by the radius), rescaled to sum to K.
        distance_weight = torch.sigmoid(-self.alpha * distances + self.beta)
        distance_weight_s = distance_weight.sum(2, keepdim=True)
        distance_weight_s = distance_weight_s + (distance_weight_s == 0) + 1e-6
        distance_weight = (distance_weight / distance_weight_s * distances.shape[2]).unsqueeze(1)

        mat = F.relu(self.bn1(self.fc1(pts)))
        mp1 = torch.max(mat * distance_weight, dim=3, keepdim=True)[0].expand(
            (-1, -1, -1, mat.shape[3])
        )
        mat = torch.cat([mat, mp1], dim=1)
        mat = F.relu(self.bn2(self.fc2(mat)))
        mp2 = torch.max(mat * distance_weight, dim=3, keepdim=True)[0].expand(
            (-1, -1, -1, mat.shape[3])
        )
        mat = torch.cat([mat, mp2], dim=1)
        mat = F.relu(self.fc3(mat)) * distance_weight

        features = torch.matmul(x.transpose(1, 2), mat.permute(0, 2, 3, 1)).transpose(1, 2)
        return self.cv(features).squeeze(3)


def lcp_gather(t: Tensor, idx: Tensor) -> Tensor:
    """Gathers per-neighbour values like LightConvPoint's ``Conv.batched_index_select``.

    Args:
        t: [B, C, N] tensor.
        idx: [B, M, K] int64, every entry in [0, N).

    Returns:
        [B, C, M, K] tensor, ``out[b, :, m, k] = t[b, :, idx[b, m, k]]``.
    """
    B, C, _ = t.shape
    flat = idx.reshape(B, 1, -1).expand(B, C, -1)
    return torch.gather(t, 2, flat).reshape(B, C, *idx.shape[1:])


def lcp_weights(module: nn.Module) -> dict[str, Optional[Tensor]]:
    """Returns the ``fkaconv`` weight dict of an ``LCPFKAConv`` (or of a LightConvPoint ``FKAConv``).

    The entries are views of the module's parameters, so gradients through ``fkaconv`` reach
    ``module``'s ``.grad`` fields.

    Args:
        module: an ``LCPFKAConv``.

    Returns:
        dict with fc1 [S, D], fc2 [S, 2S], fc3 [S, 2S], bn1_weight, bn1_bias, bn2_weight, bn2_bias [S],
        alpha, beta, norm_radius [1], cv_weight [Cout, Cin, S] and cv_bias [Cout] or None.
    """
    return {
        "fc1": module.fc1.weight.flatten(1),
        "fc2": module.fc2.weight.flatten(1),
        "fc3": module.fc3.weight.flatten(1),
        "bn1_weight": module.bn1.weight,
        "bn1_bias": module.bn1.bias,
        "bn2_weight": module.bn2.weight,
        "bn2_bias": module.bn2.bias,
        "alpha": module.alpha,
        "beta": module.beta,
        "norm_radius": module.norm_radius,
        "cv_weight": module.cv.weight.squeeze(2),
        "cv_bias": module.cv.bias,
    }


_WEIGHT_KEYS = (
    "fc1", "fc2", "fc3", "bn1_weight", "bn1_bias", "bn2_weight", "bn2_bias",
    "alpha", "beta", "norm_radius", "cv_weight", "cv_bias",
)


def _lengths_or_full(lengths, B, size, name, op):
    """Returns ``lengths`` as int64 [B] on the CPU (``size`` everywhere if None), checked in [0, size]."""
    if lengths is None:
        return torch.full((B,), size, dtype=torch.int64)
    if lengths.shape != (B,) or lengths.dtype.is_floating_point or lengths.dtype == torch.bool:
        raise ValueError(f"{op}: {name} must be an integer tensor of shape [{B}], got "
                         f"{tuple(lengths.shape)} {lengths.dtype}")
    lengths = lengths.detach().to("cpu", torch.int64)
    if bool(((lengths < 0) | (lengths > size)).any()):
        raise ValueError(f"{op}: {name} must lie in [0, {size}], got {lengths.tolist()}")
    return lengths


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


def fkaconv(x: Tensor, pos: Tensor, support: Tensor, idx: Tensor, weights: dict[str, Optional[Tensor]],
            *, lengths: Optional[Tensor] = None, support_lengths: Optional[Tensor] = None,
            training: bool = False, momentum: float = 0.1, eps: float = 1e-5) -> tuple[Tensor, Tensor]:
    """Masked, variable-length FKAConv (LightConvPoint v0.2 maths), the project's reference.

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
    if x.dim() != 3 or pos.dim() != 3 or support.dim() != 3 or idx.dim() != 3:
        raise ValueError(f"{op}: x, pos, support, idx must be 3-D, got {tuple(x.shape)}, "
                         f"{tuple(pos.shape)}, {tuple(support.shape)}, {tuple(idx.shape)}")
    B, Cin, N = x.shape
    D = pos.shape[1]
    M, K = idx.shape[1:]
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
    alpha = weights["alpha"].reshape(())
    beta = weights["beta"].reshape(())
    stored_radius = weights["norm_radius"]
    radius = stored_radius.detach().reshape(())

    dev = pos.device
    lengths = _lengths_or_full(lengths, B, N, "lengths", op).to(dev)
    support_lengths = _lengths_or_full(support_lengths, B, M, "support_lengths", op).to(dev)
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


def _quantized_order(p, count, n):
    """First ``count`` picks of LightConvPoint's voxel scheme on points already in scan order.

    Args:
        p: [V, 3] finite points, in the random scan order; ``count <= V``.
        count: number of picks.
        n: requested number of support points (sets the initial voxel size).

    Returns:
        int64 [count], positions into ``p``, distinct.
    """
    voxel = float(torch.linalg.vector_norm(p.amax(0) - p.amin(0))) / math.sqrt(n)
    remaining = list(range(p.shape[0]))
    chosen = []
    while len(chosen) < count:
        # C++ int() truncates toward zero, so the cells touching 0 are twice as wide. Keys stay
        # floats (no int32 overflow for tiny voxels); a zero voxel (all points coincide, or underflow
        # after many halvings) is the limit where every distinct position is its own voxel.
        pr = p[remaining]
        keys = (torch.trunc(pr / voxel) if voxel > 0 else pr).tolist()
        seen = set()
        kept = []
        for pos_i, key in zip(remaining, keys):
            key = tuple(key)
            if key in seen:
                kept.append(pos_i)
                continue
            seen.add(key)
            chosen.append(pos_i)
            if len(chosen) == count:
                break
        # Every round picks at least the first remaining point (the key set is fresh each round),
        # so the loop ends after at most `count` rounds.
        remaining = kept
        voxel /= 2
    return torch.tensor(chosen, dtype=torch.int64)


def _fps_order(p, count):
    """Farthest point sampling from ``p[0]``; ties go to the earliest position.

    Args:
        p: [V, 3] finite points; ``1 <= count <= V``.

    Returns:
        int64 [count], distinct positions into ``p``.
    """
    chosen = torch.empty(count, dtype=torch.int64)
    dist = torch.full((p.shape[0],), float("inf"), dtype=p.dtype)
    last = 0
    for i in range(count):
        chosen[i] = last
        dist = torch.minimum(dist, (p - p[last]).square().sum(1))
        dist[last] = -1.0  # below every real distance: never picked again
        last = int(dist.argmax())
    return chosen


def sample_support(points: Tensor, n: int, *, lengths: Optional[Tensor] = None, method: str = "quantized",
                   seed: Optional[int] = None) -> Tensor:
    """Chooses n support points per cloud among its valid points.

    A point is valid when its index is below ``lengths[b]`` and its coordinates are finite; only valid
    points are ever selected. Each cloud's valid points are first put in a random order drawn from a
    ``torch.Generator`` seeded with ``seed`` (one generator for the whole batch, used sample after
    sample), then:

    * ``"quantized"`` (LightConvPoint ``quantized_pick_knn``): voxel size v = (bounding-box diagonal of
      the valid points) / sqrt(n); scan the points in random order and select each point whose voxel
      key ``trunc(p / v)`` (truncation toward zero, like the C++ int cast, no offset by the box
      minimum) has not been seen yet in this round, stopping at n; if short, halve v and rescan the
      points not yet selected with a fresh key set. The output lists the points in selection order.
    * ``"random"``: the first n points of the random order (uniform, without replacement).
    * ``"fps"``: farthest point sampling (Euclidean) starting from the first point of the random order.

    Deviation from LightConvPoint: a cloud with fewer than n valid points returns all of them (in the
    method's order) followed by -1, where LightConvPoint repeats its selections cyclically (q mod
    #selected) to fill n. With at least n valid points both return n distinct points: in
    LightConvPoint the halving always ends with n picks, since each round selects at least one point.
    Keys are computed in the dtype of ``points``; the C++ computes them in float32 over all N points
    (padding included) and draws its order with ``std::random_shuffle``, so selections are not
    bit-identical to LightConvPoint's.

    Args:
        points: [B, N, 3] float, padded point layout (not channel-first).
        n: number of support points per cloud, >= 0.
        lengths: optional int [B], valid points per cloud (default N).
        method: "quantized", "random" or "fps".
        seed: int for a reproducible result; None draws from PyTorch's global generator.

    Returns:
        [B, n] int64 on ``points.device``, indices into each cloud, -1 = none.
    """
    op = "sample_support"
    if points.dim() != 3 or points.shape[2] != 3:
        raise ValueError(f"{op}: points must be [B, N, 3], got {tuple(points.shape)}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"{op}: n must be an int >= 0, got {n!r}")
    if method not in ("quantized", "random", "fps"):
        raise ValueError(f"{op}: method must be 'quantized', 'random' or 'fps', got {method!r}")
    B, N, _ = points.shape
    lengths = _lengths_or_full(lengths, B, N, "lengths", op)
    pts = points.detach().cpu()
    generator = None if seed is None else torch.Generator().manual_seed(seed)

    valid = torch.isfinite(pts).all(2) & (torch.arange(N) < lengths[:, None])  # [B, N]
    out = torch.full((B, n), -1, dtype=torch.int64)
    for b in range(B):
        ids = valid[b].nonzero().squeeze(1)
        ids = ids[torch.randperm(ids.numel(), generator=generator)]
        count = min(n, ids.numel())
        if count == 0:
            continue
        if method == "random":
            picked = ids[:count]
        elif method == "fps":
            picked = ids[_fps_order(pts[b, ids], count)]
        else:
            picked = ids[_quantized_order(pts[b, ids], count, n)]
        out[b, :count] = picked
    return out.to(points.device)
