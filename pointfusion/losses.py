"""Training losses of Point-Fusion: the Hu et al. (WACV 2019) depth, gradient and normal terms, masked to valid GT.

Definitions and sources (Hu et al., arXiv:1803.08673; Point-Fusion, arXiv:2012.10296): docs/losses_and_metrics.md.
Hu et al.'s code takes plain means over all pixels of the batch. Real ground truth has
holes (NYU raw, KITTI's semi-dense maps), so here every term is a **masked mean over the valid pixels of the whole
batch** (an image with more valid pixels weighs more, exactly as in Hu's plain mean):

- depth term: ``mean_V ln(|d - g| + alpha)`` over the valid pixels V;
- gradient term: ``mean_E ln(|Gx(d) - Gx(g)| + alpha) + mean_E ln(|Gy(d) - Gy(g)| + alpha)``;
- normal term: ``mean_E |1 - cos(n_d, n_g)|`` with ``n = (-Gx, -Gy, 1)`` (not normalised; cosine with eps = 0);

with Gx, Gy Hu's fixed 3 x 3 Sobel (cross-correlation, zero padding 1, not normalised) and E the valid mask
**eroded** so that no Sobel window touches an invalid pixel. At the image border, the part of the window that lies
outside the image is zero padding, identical for ``d`` and ``g`` (``Gx(d) - Gx(g) = Gx(d - g)`` sees only in-image
pixels), so it counts as valid: a border pixel is in E when all of its in-image neighbours are valid. With a full
mask E is then every pixel and the losses equal Hu's unmasked formulas exactly, border included. (Treating the
outside as invalid instead would silently drop a one-pixel frame from the gradient and normal terms.)

Conventions: ``pred``, ``gt`` [B, 1, H, W] depth (any unit, metres in the paper); ``mask`` [B, 1, H, W] bool or
None, meaning ``gt > 0`` and finite; a given mask is also ANDed with ``isfinite(gt)`` (a NaN never enters). An empty
mask gives a loss of exactly 0 with a zero gradient, never NaN. Everything is computed in float32 (float64 for
float64 inputs) with autocast off, so the losses work unchanged under bf16/fp16 autocast; the result is a 0-dim
tensor of that dtype.

Multi-scale: :func:`multiscale_loss` sums ``gamma_s * hu_loss`` over the per-scale predictions, each compared at its
own resolution with the ground truth brought there by :func:`downsample_depth` (masked average pooling).
"""
from __future__ import annotations

import contextlib
from typing import Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["depth_loss", "gradient_loss", "normal_loss", "hu_loss", "log_l1_loss", "scaled_l2_loss",
           "multiscale_loss", "downsample_depth", "MultiScaleHuLoss", "DEFAULT_GAMMAS"]

DEFAULT_GAMMAS = (1.0, 0.75, 0.5, 0.25, 0.125)
"""Per-scale weights of the paper, finest scale first."""

# Hu et al.'s Sobel kernels, applied as cross-correlation (F.conv2d), not normalised: a ramp d = a*x gives Gx = -8a.
_SOBEL = ((( 1.0, 0.0, -1.0), (2.0, 0.0, -2.0), ( 1.0,  0.0,  -1.0)),
          (( 1.0, 2.0,  1.0), (0.0, 0.0,  0.0), (-1.0, -2.0, -1.0)))


def _no_autocast(device: torch.device):
    """Context that turns autocast off on ``device`` (the losses run in float32 whatever the surrounding autocast)."""
    if torch.amp.is_autocast_available(device.type):
        return torch.autocast(device_type=device.type, enabled=False)
    return contextlib.nullcontext()


def _valid_gt(fn: str, gt: Tensor, mask: Optional[Tensor], compute: torch.dtype) -> tuple[Tensor, Tensor]:
    """The valid mask (``mask`` or ``gt > 0``, ANDed with ``isfinite(gt)``) and ``gt`` in ``compute`` with invalid
    pixels set to 0, so that no NaN/inf reaches a gradient. Both [B, 1, H, W]."""
    g = gt.to(compute)
    valid = torch.isfinite(g)
    if mask is None:
        valid = valid & (g > 0)
    else:
        if not isinstance(mask, Tensor) or mask.shape != gt.shape:
            raise ValueError(f"pointfusion.losses.{fn}: mask must be a tensor of shape {list(gt.shape)}, "
                             f"got {list(mask.shape) if isinstance(mask, Tensor) else type(mask).__name__}")
        if mask.dtype != torch.bool:
            raise ValueError(f"pointfusion.losses.{fn}: mask must be a bool tensor, got {mask.dtype}")
        valid = valid & mask.to(valid.device)
    return torch.where(valid, g, torch.zeros_like(g)), valid


def _check_depth_map(fn: str, name: str, x) -> None:
    if not isinstance(x, Tensor) or x.dim() != 4 or x.shape[1] != 1:
        raise ValueError(f"pointfusion.losses.{fn}: {name} must be a [B, 1, H, W] tensor, "
                         f"got {list(x.shape) if isinstance(x, Tensor) else type(x).__name__}")
    if not x.is_floating_point():
        raise ValueError(f"pointfusion.losses.{fn}: {name} must be floating point, got {x.dtype}")


def _prepare(fn: str, pred: Tensor, gt: Tensor, mask: Optional[Tensor]) -> tuple[Tensor, Tensor, Tensor]:
    """Checks shapes, casts to the compute dtype and builds the valid mask.

    Returns:
        (d, g, m): pred and gt in float32 (float64 if either is float64), gt with invalid pixels set to 0, and the
        bool valid mask; all [B, 1, H, W].
    """
    _check_depth_map(fn, "pred", pred)
    _check_depth_map(fn, "gt", gt)
    if gt.shape != pred.shape:
        raise ValueError(f"pointfusion.losses.{fn}: gt must have the shape of pred {list(pred.shape)}, "
                         f"got {list(gt.shape)}")
    compute = torch.float64 if torch.float64 in (pred.dtype, gt.dtype) else torch.float32
    g, m = _valid_gt(fn, gt, mask, compute)
    return pred.to(compute), g, m


def _masked_mean(x: Tensor, m: Tensor) -> Tensor:
    """Mean of ``x`` over the True pixels of ``m`` (whole batch); 0 with a zero gradient when ``m`` is empty."""
    total = torch.where(m, x, torch.zeros_like(x)).sum()
    return total / m.sum().clamp_min(1).to(x.dtype)


def _sobel(x: Tensor) -> tuple[Tensor, Tensor]:
    """Hu's Sobel responses (Gx, Gy) of x [B, 1, H, W], each [B, 1, H, W] (zero padding 1)."""
    w = torch.tensor(_SOBEL, dtype=x.dtype, device=x.device).unsqueeze(1)  # [2, 1, 3, 3]
    g = F.conv2d(x, w, padding=1)
    return g[:, :1], g[:, 1:]


def _erode(m: Tensor) -> Tensor:
    """Pixels whose whole in-image 3 x 3 window is valid, [B, 1, H, W] bool.

    A min-pool as ``-max_pool(-m)``: max_pool2d pads with -inf, so pixels outside the image never invalidate a
    border pixel (they are the Sobel's zero padding, the same for pred and GT; see the module docstring).
    """
    return (-F.max_pool2d(-m.to(torch.float32), kernel_size=3, stride=1, padding=1)) > 0.5


def _log_term(a: Tensor, b: Tensor, m: Tensor, alpha: float) -> Tensor:
    return _masked_mean(torch.log(torch.abs(a - b) + alpha), m)


def _gradient_term(sd: tuple[Tensor, Tensor], sg: tuple[Tensor, Tensor], e: Tensor, alpha: float) -> Tensor:
    return _log_term(sd[0], sg[0], e, alpha) + _log_term(sd[1], sg[1], e, alpha)


def _normal_term(sd: tuple[Tensor, Tensor], sg: tuple[Tensor, Tensor], e: Tensor) -> Tensor:
    # n = (-Gx, -Gy, 1): the signs cancel in the dot product; |n| >= 1, so eps = 0 never divides by zero.
    dot = sd[0] * sg[0] + sd[1] * sg[1] + 1.0
    norms = torch.sqrt((sd[0] ** 2 + sd[1] ** 2 + 1.0) * (sg[0] ** 2 + sg[1] ** 2 + 1.0))
    return _masked_mean(torch.abs(1.0 - dot / norms), e)


def _check_alpha(fn: str, alpha: float) -> None:
    if not alpha > 0:
        raise ValueError(f"pointfusion.losses.{fn}: alpha must be > 0 (ln(|e| + alpha) at e = 0), got {alpha!r}")


def depth_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None, *, alpha: float = 0.5) -> Tensor:
    """Hu's depth term ``mean ln(|d - g| + alpha)`` over the valid pixels of the batch.

    Args:
        pred: [B, 1, H, W] float predicted depth.
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels, or None for ``gt > 0``; ANDed with ``isfinite(gt)``.
        alpha: offset inside the log (> 0); 0.5 as Hu et al.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; >= ln(alpha); 0 when no pixel is valid.
    """
    _check_alpha("depth_loss", alpha)
    d, g, m = _prepare("depth_loss", pred, gt, mask)
    with _no_autocast(d.device):
        return _log_term(d, g, m, alpha)


def gradient_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None, *, alpha: float = 0.5) -> Tensor:
    """Hu's gradient term ``mean ln(|Gx(d) - Gx(g)| + alpha) + mean ln(|Gy(d) - Gy(g)| + alpha)``.

    The means run over the valid mask eroded by the 3 x 3 Sobel window (pixels outside the image do not count as
    invalid, see the module docstring), so no Sobel response mixes valid and invalid GT.

    Args:
        pred: [B, 1, H, W] float predicted depth.
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels (before erosion), or None for ``gt > 0``; ANDed with ``isfinite(gt)``.
        alpha: offset inside the log (> 0); 0.5 as Hu et al.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; >= 2 ln(alpha); 0 when the eroded mask is empty.
    """
    _check_alpha("gradient_loss", alpha)
    d, g, m = _prepare("gradient_loss", pred, gt, mask)
    with _no_autocast(d.device):
        return _gradient_term(_sobel(d), _sobel(g), _erode(m), alpha)


def normal_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None) -> Tensor:
    """Hu's normal term ``mean |1 - cos(n_d, n_g)|`` with ``n = (-Gx, -Gy, 1)`` per pixel.

    The mean runs over the eroded valid mask, as in :func:`gradient_loss`.

    Args:
        pred: [B, 1, H, W] float predicted depth.
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels (before erosion), or None for ``gt > 0``; ANDed with ``isfinite(gt)``.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor in [0, 2]; 0 when the eroded mask is empty.
    """
    d, g, m = _prepare("normal_loss", pred, gt, mask)
    with _no_autocast(d.device):
        return _normal_term(_sobel(d), _sobel(g), _erode(m))


def hu_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None, *, alpha: float = 0.5, lam: float = 1.0,
            mu: float = 1.0) -> Tensor:
    """Single-scale Hu et al. loss ``depth + lam * gradient + mu * normal`` (Sobel computed once).

    With ``mask`` all True (or None on positive GT) this is exactly Hu's training loss at ``alpha = 0.5``,
    ``lam = mu = 1``.

    Args:
        pred: [B, 1, H, W] float predicted depth.
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels, or None for ``gt > 0``; ANDed with ``isfinite(gt)``. The gradient
            and normal terms use it eroded by the Sobel window.
        alpha: log offset of the depth and gradient terms (> 0); Hu uses 0.5 for both.
        lam: weight of the gradient term.
        mu: weight of the normal term.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; negative near convergence (each log term >= ln alpha);
        0 when no pixel is valid.
    """
    _check_alpha("hu_loss", alpha)
    d, g, m = _prepare("hu_loss", pred, gt, mask)
    with _no_autocast(d.device):
        sd, sg, e = _sobel(d), _sobel(g), _erode(m)
        return _log_term(d, g, m, alpha) + lam * _gradient_term(sd, sg, e, alpha) + mu * _normal_term(sd, sg, e)


def downsample_depth(depth: Tensor, mask: Optional[Tensor] = None, *, size: tuple[int, int],
                     align: str = "area") -> tuple[Tensor, Tensor]:
    """Brings a depth map with holes to a coarser grid without mixing valid and invalid pixels.

    Masked average pooling: each coarse pixel is the mean of the *valid* fine pixels of its window and is valid
    when at least one is. The windows are those of ``adaptive_avg_pool2d`` (``floor(i*H/h)`` to ``ceil((i+1)*H/h)``),
    so any ``size`` up to the input size works, also non-integer ratios (e.g. 57 -> 29 rows); at an integer ratio
    they are the plain non-overlapping blocks. Averaging (rather than picking the nearest valid pixel) matches what
    the coarse prediction can represent; the price is that a window straddling a depth edge averages across it.

    ``align="stride"`` instead centres coarse pixel i on fine pixel ``r * i`` (``r = ceil(H / h)``, an integer
    ratio with ``h = ceil(H / r)``): the convention of stride-2 convolutions, whose output pixel i sits on input
    pixel 2i, and so of the model's coarse scales (docs/architecture.md). The window is the ``r + 1`` (``r`` for
    odd ``r``) pixels centred there; ``"area"`` blocks would sit ``(r - 1) / 2`` fine pixels off that grid.

    Args:
        depth: [B, 1, H, W] float depth.
        mask: [B, 1, H, W] bool valid pixels, or None for ``depth > 0``; ANDed with ``isfinite(depth)``.
        size: (h, w) target size, 1 <= h <= H, 1 <= w <= W.
        align: ``"area"`` (adaptive-pooling blocks) or ``"stride"`` (windows centred on every r-th fine pixel).

    Returns:
        (depth_s, mask_s): [B, 1, h, w] depth (float32, float64 for float64 input; 0 where invalid) and bool mask.
    """
    fn = "downsample_depth"
    _check_depth_map(fn, "depth", depth)
    h, w = (int(s) for s in size)
    H, W = depth.shape[-2:]
    if not (1 <= h <= H and 1 <= w <= W):
        raise ValueError(f"pointfusion.losses.{fn}: size must lie in [1, {H}] x [1, {W}] (the input size), "
                         f"got {tuple(size)}")
    if align not in ("area", "stride"):
        raise ValueError(f"pointfusion.losses.{fn}: align must be 'area' or 'stride', got {align!r}")
    ratios = (-(-H // h), -(-W // w))
    if align == "stride" and (-(-H // ratios[0]), -(-W // ratios[1])) != (h, w):
        raise ValueError(f"pointfusion.losses.{fn}: align='stride' needs size = ceil(input / r) for an integer "
                         f"ratio r per axis; got {tuple(size)} for input {H} x {W}")
    g, m = _valid_gt(fn, depth, mask, torch.float64 if depth.dtype == torch.float64 else torch.float32)
    if (h, w) == (H, W):
        return g, m
    with _no_autocast(g.device):
        mf = m.to(g.dtype)
        if align == "stride":
            k = tuple(r + 1 - r % 2 for r in ratios)
            pool = lambda x: F.avg_pool2d(x, k, ratios, (k[0] // 2, k[1] // 2))  # noqa: E731
        else:
            pool = lambda x: F.adaptive_avg_pool2d(x, (h, w))  # noqa: E731
        # Ratio of window means = ratio of window sums: the mean over the valid pixels only.
        count = pool(mf)
        total = pool(g * mf)
        ms = count > 0
        return torch.where(ms, total / count.clamp_min(torch.finfo(g.dtype).tiny), torch.zeros_like(total)), ms


def log_l1_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None) -> Tensor:
    """Masked mean of ``|ln pred - ln gt|`` over the valid pixels: a relative error that grows without bound.

    Hu's log term ``ln(|d - g| + alpha)`` flattens for large errors, so a few pixels far off (a corner predicted
    at 40x the scene depth) barely count; this term makes every such pixel cost its full log ratio.

    Args:
        pred: [B, 1, H, W] float predicted depth (> 0; clamped to 1e-6 inside the log).
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels, or None for ``gt > 0``; ANDed with ``isfinite(gt)``.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; 0 when no pixel is valid.
    """
    d, g, m = _prepare("log_l1_loss", pred, gt, mask)
    with _no_autocast(d.device):
        err = (torch.log(d.clamp_min(1e-6)) - torch.log(g.clamp_min(1e-6))).abs()
        err = torch.where(m, err, torch.zeros_like(err))
        return err.sum() / m.sum().clamp_min(1).to(err.dtype)


def scaled_l2_loss(pred: Tensor, gt: Tensor, mask: Optional[Tensor] = None) -> Tensor:
    """Mean over the batch of each sample's ``mean ((d - g) / m)^2`` over its valid pixels, ``m`` its mean GT depth.

    RMSE in metres, what depth completion is judged by, weighs a far pixel's error by its size: 3 m off at 9 m costs
    9x what 1 m off at 3 m costs. Hu's terms and the log-L1 term grow sub-linearly or relatively, so a model trained
    on them alone gives up far regions cheaply (a few far points among near ones get pulled in). Dividing by the
    sample's mean depth keeps the term scale-free across scenes.

    Args:
        pred: [B, 1, H, W] float predicted depth.
        gt: [B, 1, H, W] float ground-truth depth, same unit as ``pred``.
        mask: [B, 1, H, W] bool valid pixels, or None for ``gt > 0``; ANDed with ``isfinite(gt)``.

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; samples without a valid pixel count 0.
    """
    d, g, m = _prepare("scaled_l2_loss", pred, gt, mask)
    with _no_autocast(d.device):
        n = m.sum((1, 2, 3)).to(d.dtype)                                      # [B] valid pixels
        zero = torch.zeros_like(d)
        scale = torch.where(m, g, zero).sum((1, 2, 3)) / n.clamp_min(1)       # [B] mean GT depth
        err = torch.where(m, (d - g) / scale.clamp_min(1e-6).view(-1, 1, 1, 1), zero)
        per_sample = err.pow(2).sum((1, 2, 3)) / n.clamp_min(1)
        return per_sample.mean()


def multiscale_loss(preds: Sequence[Tensor], gt: Tensor, mask: Optional[Tensor] = None, *,
                    gammas: Sequence[float] = DEFAULT_GAMMAS, alpha: float = 0.5, lam: float = 1.0,
                    mu: float = 1.0, l1: float = 0.0, l2: float = 0.0, align: str = "area") -> Tensor:
    """Point-Fusion's multi-scale loss ``sum_s gammas[s] * (hu_loss + l1 * log_l1_loss + l2 * scaled_l2_loss)(preds[s],
    gt_s, mask_s)``.

    Each prediction is compared at its own resolution; ``gt_s`` and ``mask_s`` come from :func:`downsample_depth`
    (masked average pooling of the full-resolution GT), so the gradient and normal terms at scale s use ``mask_s``
    eroded at that scale.

    Args:
        preds: per-scale predictions **finest first**, each [B, 1, H_s, W_s] float with H_s <= H, W_s <= W.
        gt: [B, 1, H, W] float ground-truth depth at the finest (input) resolution.
        mask: [B, 1, H, W] bool valid pixels, or None for ``gt > 0``; ANDed with ``isfinite(gt)``.
        gammas: one weight per scale, finest first; ``len(gammas)`` must equal ``len(preds)`` (the paper's five
            scales by default; pass your own for the 2-6 Fusion-Net ablations).
        alpha, lam, mu: as :func:`hu_loss`.
        l1: weight of :func:`log_l1_loss` beside the Hu loss at every scale (0: the paper's loss).
        l2: weight of :func:`scaled_l2_loss` at every scale (0: the paper's loss).
        align: how ``gt_s`` sits on the fine grid, as :func:`downsample_depth`; ``"stride"`` for the Point-Fusion
            model's outputs (its coarse pixel i sits on fine pixel 2^s i).

    Returns:
        0-dim float32 (float64 for float64 inputs) tensor; 0 when no pixel is valid.
    """
    fn = "multiscale_loss"
    if isinstance(preds, Tensor) or len(preds) == 0:
        raise ValueError(f"pointfusion.losses.{fn}: preds must be a non-empty list of [B, 1, H_s, W_s] tensors, "
                         f"got {type(preds).__name__}{'' if isinstance(preds, Tensor) else ' of length 0'}")
    if len(gammas) != len(preds):
        raise ValueError(f"pointfusion.losses.{fn}: gammas must have one weight per prediction "
                         f"(len(preds) = {len(preds)}), got {len(gammas)}: {tuple(gammas)}")
    _check_alpha(fn, alpha)
    _check_depth_map(fn, "gt", gt)
    total = None
    for s, (pred, gamma) in enumerate(zip(preds, gammas)):
        if not isinstance(pred, Tensor) or pred.dim() != 4 or pred.shape[:2] != gt.shape[:2]:
            raise ValueError(f"pointfusion.losses.{fn}: preds[{s}] must be [B, 1, H_s, W_s] with B = {gt.shape[0]}, "
                             f"got {list(pred.shape) if isinstance(pred, Tensor) else type(pred).__name__}")
        h, w = pred.shape[-2:]
        if h > gt.shape[-2] or w > gt.shape[-1]:
            raise ValueError(f"pointfusion.losses.{fn}: preds[{s}] is {h} x {w}, larger than gt "
                             f"{gt.shape[-2]} x {gt.shape[-1]} (preds are finest first, at most the GT size)")
        gs, ms = downsample_depth(gt, mask, size=(h, w), align=align)
        term = hu_loss(pred, gs, ms, alpha=alpha, lam=lam, mu=mu)
        if l1:
            term = term + l1 * log_l1_loss(pred, gs, ms)
        if l2:
            term = term + l2 * scaled_l2_loss(pred, gs, ms)
        term = gamma * term
        total = term if total is None else total + term
    return total


class MultiScaleHuLoss(torch.nn.Module):
    """:func:`multiscale_loss` as a module (no parameters).

    Args:
        gammas: per-scale weights, finest first (the paper's 1.0, 0.75, 0.5, 0.25, 0.125 by default).
        alpha: log offset of the depth and gradient terms (0.5 as Hu et al.).
        lam: weight of the gradient term.
        mu: weight of the normal term.

    Shapes: ``forward(preds, gt, mask=None)`` takes ``preds`` a list of [B, 1, H_s, W_s] finest first (e.g. the
    model's ``multiscale`` output), ``gt`` [B, 1, H, W], ``mask`` [B, 1, H, W] bool or None, and returns a
    0-dim float32 tensor.
    """

    def __init__(self, gammas: Sequence[float] = DEFAULT_GAMMAS, *, alpha: float = 0.5, lam: float = 1.0,
                 mu: float = 1.0):
        super().__init__()
        if len(gammas) == 0:
            raise ValueError("pointfusion.losses.MultiScaleHuLoss: gammas must hold at least one weight, got ()")
        _check_alpha("MultiScaleHuLoss", alpha)
        self.gammas = tuple(float(g) for g in gammas)
        self.alpha, self.lam, self.mu = float(alpha), float(lam), float(mu)

    def forward(self, preds: Sequence[Tensor], gt: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        return multiscale_loss(preds, gt, mask, gammas=self.gammas, alpha=self.alpha, lam=self.lam, mu=self.mu)

    def extra_repr(self) -> str:
        return f"gammas={self.gammas}, alpha={self.alpha}, lam={self.lam}, mu={self.mu}"
