"""Depth-completion metrics: REL, RMSE, MAE, log10, delta1-3, iRMSE, iMAE, per image and aggregated over a set.

Definitions and their sources: docs/losses_and_metrics.md. Over the valid pixels V of an image, prediction ``d``,
ground truth ``g``: ``rel = mean |d-g|/g``, ``mse = mean (d-g)^2``, ``rmse = sqrt(mse)``, ``mae = mean |d-g|``,
``log10 = mean |log10 d - log10 g|``, ``delta_i = fraction of max(d/g, g/d) < 1.25^i`` (``<=`` with
``strict=False``), ``imse``/``irmse``/``imae`` the same on ``1/d - 1/g``.

- **Valid pixels**: ``mask`` (default all) AND ``isfinite(g)`` AND ``g > gt_min`` (AND ``g <= max_depth`` if given).
- **Prediction clamp**: ``d`` is clamped to ``>= min_depth`` (default 1e-3, in the unit of the inputs, i.e. 1 mm for
  metres) before anything is computed, so log10, the ratios and the inverse metrics stay finite for a zero or
  negative prediction; with ``max_depth`` it is also clamped to ``<= max_depth``. Non-finite predictions are not
  cleaned: NaN propagates into the metrics of that image.
- **Units**: those of the inputs (metres -> RMSE in m, iRMSE in 1/m), or with ``units="kitti"`` the KITTI leaderboard
  units: RMSE/MAE in mm and iRMSE/iMAE in 1/km (both x 1000 from m and 1/m; ``mse`` x 1e6 in mm^2, ``imse`` in
  1/km^2). The inputs stay in metres either way.
- **Aggregation** differs between codebases (docs/losses_and_metrics.md), so both are offered and named:
  ``mean_over_images`` averages each per-image metric over the images (sparse-to-dense, KITTI devkit: RMSE is the
  mean of per-image RMSEs; Hu et al.'s RMSE is ``sqrt`` of the mean per-image ``mse``, also returned), and
  ``over_all_pixels`` pools every valid pixel of the set (RMSE = sqrt of the mean squared error over all pixels).
  Images without a valid pixel have NaN per-image metrics and are left out of ``mean_over_images`` (counted in
  ``n_empty``).

Inputs are torch tensors or numpy arrays, [B, 1, H, W] or [H, W] (one image); computation is in float64 on the
tensors' device; results come back on the CPU.
"""
from __future__ import annotations

from typing import Optional, Union

import numpy as np
import torch
from torch import Tensor

__all__ = ["compute_metrics", "MetricAccumulator", "nyu_metrics", "kitti_metrics", "METRIC_NAMES"]

ArrayLike = Union[Tensor, np.ndarray]

METRIC_NAMES = ("rel", "rmse", "mae", "log10", "delta1", "delta2", "delta3", "irmse", "imae", "mse", "imse")
"""Keys of every metrics dict (plus the counts ``n_valid``, ``n_images``, ``n_empty`` where stated)."""

# Per-pixel sums from which every metric follows: metric = sum / n, rmse = sqrt(se2 / n), irmse = sqrt(ise2 / n).
_SUMS = ("rel", "se2", "ae", "log10", "delta1", "delta2", "delta3", "ise2", "iae")
_UNITS = {"m": 1.0, "kitti": 1000.0}  # linear factor of rmse, mae, irmse, imae (squared for mse, imse)


def _as_batch(fn: str, name: str, x: ArrayLike) -> Tensor:
    """[B, 1, H, W] tensor from a tensor or array given as [B, 1, H, W] or [H, W]."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    elif not isinstance(x, Tensor):
        raise ValueError(f"pointfusion.metrics.{fn}: {name} must be a torch tensor or numpy array, "
                         f"got {type(x).__name__}")
    if x.dim() == 2:
        x = x[None, None]
    elif x.dim() != 4 or x.shape[1] != 1:
        raise ValueError(f"pointfusion.metrics.{fn}: {name} must be [B, 1, H, W] or [H, W], got {list(x.shape)}")
    return x


def _check_inputs(fn: str, pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike]
                  ) -> tuple[Tensor, Tensor, Tensor]:
    p, g = _as_batch(fn, "pred", pred), _as_batch(fn, "gt", gt)
    if p.shape != g.shape:
        raise ValueError(f"pointfusion.metrics.{fn}: pred and gt must have the same shape, "
                         f"got {list(p.shape)} and {list(g.shape)}")
    if not g.is_floating_point():
        # The classic trap: a uint16 PNG read as is (KITTI stores metres x 256, NYU/RealSense PNGs millimetres).
        raise ValueError(f"pointfusion.metrics.{fn}: gt must be floating-point depth (metres), got {g.dtype}; "
                         "convert raw PNG values first (KITTI: png / 256.0, millimetre PNGs: png / 1000.0)")
    if not p.is_floating_point():
        raise ValueError(f"pointfusion.metrics.{fn}: pred must be floating-point depth, got {p.dtype}")
    if mask is None:
        m = torch.ones(g.shape, dtype=torch.bool, device=g.device)
    else:
        m = _as_batch(fn, "mask", mask)
        if m.shape != g.shape:
            raise ValueError(f"pointfusion.metrics.{fn}: mask must have the shape of gt {list(g.shape)}, "
                             f"got {list(m.shape)}")
        if m.dtype != torch.bool:
            raise ValueError(f"pointfusion.metrics.{fn}: mask must be bool, got {m.dtype}")
    return p.to(device=g.device, dtype=torch.float64), g.to(torch.float64), m.to(g.device)


def _check_settings(fn: str, min_depth: float, max_depth: Optional[float], gt_min: float, units: str) -> None:
    if not min_depth > 0:
        raise ValueError(f"pointfusion.metrics.{fn}: min_depth must be > 0 (the prediction clamp), got {min_depth!r}")
    if max_depth is not None and not max_depth > max(min_depth, gt_min):
        raise ValueError(f"pointfusion.metrics.{fn}: max_depth must be None or > max(min_depth, gt_min) = "
                         f"{max(min_depth, gt_min)}, got {max_depth!r}")
    if not gt_min >= 0:
        raise ValueError(f"pointfusion.metrics.{fn}: gt_min must be >= 0, got {gt_min!r}")
    if units not in _UNITS:
        raise ValueError(f"pointfusion.metrics.{fn}: units must be one of {sorted(_UNITS)}, got {units!r}")


def _pixel_sums(fn: str, pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike], *, min_depth: float,
                max_depth: Optional[float], gt_min: float, strict: bool) -> tuple[dict[str, Tensor], Tensor]:
    """Per-image sums over the valid pixels: ({name: [B] float64}, n_valid [B] int64), on the CPU."""
    p, g, m = _check_inputs(fn, pred, gt, mask)
    B = g.shape[0]
    p, g, m = p.reshape(B, -1), g.reshape(B, -1), m.reshape(B, -1)
    v = m & torch.isfinite(g) & (g > gt_min)
    if max_depth is not None:
        v &= g <= max_depth
    d = p.clamp(min=min_depth, max=max_depth)
    g = torch.where(v, g, torch.ones_like(g))  # keeps every invalid term finite; they are zeroed below anyway
    e = d - g
    ratio = torch.maximum(d / g, g / d)
    inv_e = 1.0 / d - 1.0 / g
    terms = {"rel": e.abs() / g, "se2": e ** 2, "ae": e.abs(), "log10": (torch.log10(d) - torch.log10(g)).abs(),
             "ise2": inv_e ** 2, "iae": inv_e.abs()}
    for i in (1, 2, 3):
        thr = 1.25 ** i
        terms[f"delta{i}"] = ((ratio < thr) if strict else (ratio <= thr)).to(torch.float64)
    zero = torch.zeros((), dtype=torch.float64, device=g.device)
    sums = {k: torch.where(v, terms[k], zero).sum(1).cpu() for k in _SUMS}
    return sums, v.sum(1).cpu()


def _metrics_from_sums(sums: dict[str, Tensor], n: Tensor, units: str) -> dict[str, Tensor]:
    """Metrics from (possibly pooled) sums; NaN where n == 0."""
    n = n.to(torch.float64)
    n = torch.where(n > 0, n, torch.full_like(n, float("nan")))
    s = _UNITS[units]
    out = {k: sums[k] / n for k in ("rel", "log10", "delta1", "delta2", "delta3")}
    out["mse"] = sums["se2"] / n * s * s
    out["rmse"] = torch.sqrt(out["mse"])
    out["mae"] = sums["ae"] / n * s
    out["imse"] = sums["ise2"] / n * s * s
    out["irmse"] = torch.sqrt(out["imse"])
    out["imae"] = sums["iae"] / n * s
    return {k: out[k] for k in METRIC_NAMES}


def compute_metrics(pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike] = None, *, min_depth: float = 1e-3,
                    max_depth: Optional[float] = None, gt_min: float = 0.0, strict: bool = True,
                    units: str = "m") -> dict[str, Tensor]:
    """Metrics of every image of a batch (no aggregation over images).

    Args:
        pred: [B, 1, H, W] or [H, W] float predicted depth (torch or numpy), in metres (or any one unit with
            ``units="m"``).
        gt: same shape, float ground-truth depth in the same unit; holes are 0, NaN or masked out.
        mask: same shape, bool, extra valid-pixel mask (e.g. an evaluation crop), or None.
        min_depth: predictions are clamped to ``>= min_depth`` (> 0).
        max_depth: None for no cap; else GT above it is invalid and predictions are clamped to ``<= max_depth``.
        gt_min: a GT pixel is valid when ``g > gt_min`` (0: sparse-to-dense and the KITTI devkit; 0.1 m: Ma's
            self-supervised-depth-completion).
        strict: delta uses ``<`` (sparse-to-dense, default) or ``<=`` (Hu et al.) when False.
        units: ``"m"`` (input units) or ``"kitti"`` (RMSE/MAE in mm, iRMSE/iMAE in 1/km from metre inputs).

    Returns:
        ``{name: float64 CPU tensor [B]}`` for every name in :data:`METRIC_NAMES` (NaN for an image without valid
        pixels) plus ``n_valid`` (int64 [B], the valid pixels of each image).
    """
    _check_settings("compute_metrics", min_depth, max_depth, gt_min, units)
    sums, n = _pixel_sums("compute_metrics", pred, gt, mask, min_depth=min_depth, max_depth=max_depth,
                          gt_min=gt_min, strict=strict)
    out = _metrics_from_sums(sums, n, units)
    out["n_valid"] = n
    return out


class MetricAccumulator:
    """Accumulates metrics over a dataset and reports both aggregations.

    Call :meth:`update` once per batch, then :meth:`mean_over_images` (each per-image metric averaged over the
    images that have valid pixels; the sparse-to-dense / KITTI-devkit convention), :meth:`over_all_pixels`
    (every valid pixel of the set pooled), or :meth:`compute` for both. For Hu et al.'s RMSE take
    ``sqrt(mean_over_images()["mse"])``. The two aggregations differ whenever images have different numbers of
    valid pixels or different error levels (RMSE is not linear).

    Args:
        min_depth, max_depth, gt_min, strict, units: as :func:`compute_metrics`.

    Use :meth:`nyu` / :meth:`kitti` for the protocol presets of :func:`nyu_metrics` / :func:`kitti_metrics`.
    """

    def __init__(self, *, min_depth: float = 1e-3, max_depth: Optional[float] = None, gt_min: float = 0.0,
                 strict: bool = True, units: str = "m"):
        _check_settings("MetricAccumulator", min_depth, max_depth, gt_min, units)
        self.min_depth, self.max_depth, self.gt_min = float(min_depth), max_depth, float(gt_min)
        self.strict, self.units = bool(strict), units
        self.reset()

    @classmethod
    def nyu(cls) -> "MetricAccumulator":
        """The NYU sparse-to-dense protocol of :func:`nyu_metrics` (metres, valid = g > 0, strict delta)."""
        return cls(min_depth=1e-3, max_depth=None, gt_min=0.0, strict=True, units="m")

    @classmethod
    def kitti(cls, *, gt_min: float = 0.0) -> "MetricAccumulator":
        """The KITTI devkit protocol of :func:`kitti_metrics` (mm and 1/km; ``gt_min=0.1`` for Ma's variant)."""
        return cls(min_depth=1e-3, max_depth=None, gt_min=gt_min, strict=True, units="kitti")

    def reset(self) -> None:
        """Forgets every image seen so far."""
        self._image_sums = {k: 0.0 for k in METRIC_NAMES}  # sums of per-image metrics over non-empty images
        self._n_images = 0
        self._n_empty = 0
        self._pixel_sums = {k: torch.zeros((), dtype=torch.float64) for k in _SUMS}
        self._n_valid = 0

    def update(self, pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike] = None) -> dict[str, Tensor]:
        """Adds a batch.

        Args:
            pred, gt, mask: as :func:`compute_metrics` ([B, 1, H, W] or [H, W], metres).

        Returns:
            The per-image metrics of this batch, as :func:`compute_metrics`.
        """
        return self._update("MetricAccumulator.update", pred, gt, mask)

    def _update(self, fn: str, pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike]) -> dict[str, Tensor]:
        """:meth:`update`, with errors naming the public function ``fn`` that was called."""
        sums, n = _pixel_sums(fn, pred, gt, mask, min_depth=self.min_depth, max_depth=self.max_depth,
                              gt_min=self.gt_min, strict=self.strict)
        per_image = _metrics_from_sums(sums, n, self.units)
        nonempty = n > 0
        for k in METRIC_NAMES:
            self._image_sums[k] += float(per_image[k][nonempty].sum())
        self._n_images += int(nonempty.sum())
        self._n_empty += int((~nonempty).sum())
        for k in _SUMS:
            self._pixel_sums[k] = self._pixel_sums[k] + sums[k].sum()
        self._n_valid += int(n.sum())
        per_image["n_valid"] = n
        return per_image

    def mean_over_images(self) -> dict[str, float]:
        """Each metric computed per image, then averaged over the images with valid pixels.

        Returns:
            ``{name: float}`` for :data:`METRIC_NAMES` (NaN before any non-empty image), plus ``n_images`` (images
            averaged) and ``n_empty`` (images skipped for having no valid pixel).
        """
        n = self._n_images
        out = {k: (v / n if n else float("nan")) for k, v in self._image_sums.items()}
        out.update(n_images=n, n_empty=self._n_empty)
        return out

    def over_all_pixels(self) -> dict[str, float]:
        """Each metric computed once over all valid pixels of all images seen.

        Returns:
            ``{name: float}`` for :data:`METRIC_NAMES` (NaN before any valid pixel), plus ``n_valid`` (pixels).
        """
        m = _metrics_from_sums({k: v.reshape(1) for k, v in self._pixel_sums.items()},
                               torch.tensor([self._n_valid]), self.units)
        out = {k: float(v[0]) for k, v in m.items()}
        out["n_valid"] = self._n_valid
        return out

    def compute(self) -> dict[str, dict[str, float]]:
        """Both aggregations: ``{"mean_over_images": ..., "over_all_pixels": ...}``."""
        return {"mean_over_images": self.mean_over_images(), "over_all_pixels": self.over_all_pixels()}

    def __repr__(self) -> str:
        return (f"MetricAccumulator(min_depth={self.min_depth}, max_depth={self.max_depth}, gt_min={self.gt_min}, "
                f"strict={self.strict}, units={self.units!r}, n_images={self._n_images}, n_empty={self._n_empty})")


def nyu_metrics(pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike] = None) -> dict[str, float]:
    """NYU-Depth-v2 metrics, sparse-to-dense protocol (Ma & Karaman, arXiv:1709.07492; docs/losses_and_metrics.md).

    Follows ``sparse-to-dense.pytorch`` ``metrics.py`` with its validation batch size of 1: valid = ``g > 0`` (no
    depth cap), metres, per-image metrics then the plain mean over images, delta with strict ``<``. One documented
    difference: predictions are clamped to >= 1e-3 m (sparse-to-dense does not clamp; it would give inf/NaN for
    a prediction <= 0). The 228 x 304 evaluation crop (resize 240 x 320, centre crop) is the data pipeline's job,
    as is the random sparse sampling; pass ``mask`` to restrict to a crop of a larger map.

    Args:
        pred: [B, 1, H, W] or [H, W] float predicted depth in metres (torch or numpy).
        gt: same shape, float ground-truth depth in metres, 0 = no depth.
        mask: same shape, bool, optional extra valid mask.

    Returns:
        ``{name: float}`` for :data:`METRIC_NAMES` (m, 1/m), mean over the images of this batch with valid pixels,
        plus ``n_images``/``n_empty``. For a whole test set use :meth:`MetricAccumulator.nyu` and
        ``mean_over_images()`` (averaging per-batch results is only equal to that for equal batch sizes).
    """
    acc = MetricAccumulator.nyu()
    acc._update("nyu_metrics", pred, gt, mask)
    return acc.mean_over_images()


def kitti_metrics(pred: ArrayLike, gt: ArrayLike, mask: Optional[ArrayLike] = None, *,
                  gt_min: float = 0.0) -> dict[str, float]:
    """KITTI depth-completion metrics, devkit protocol (Uhrig et al., arXiv:1708.06500; docs/losses_and_metrics.md).

    Follows the official devkit ``evaluate_depth.cpp``: valid = GT > 0 (PNG value > 0), errors per image, then the
    plain mean over images; reported in the leaderboard units, RMSE/MAE in **mm** and iRMSE/iMAE in **1/km**
    (metres x 1000 and 1/m x 1000, as Ma's ``metrics.py`` converts). ``gt_min=0.1`` gives Ma's stricter
    validity (``self-supervised-depth-completion``: g > 0.1 m). Differences from the devkit: the prediction must be
    dense; instead of the devkit's ``interpolateBackground`` fill of missing predictions, values below 1e-3 m are
    clamped to 1e-3 m; SILog, log-MAE/RMSE and sq-rel are not computed.

    Args:
        pred: [B, 1, H, W] or [H, W] float predicted depth in **metres** (torch or numpy).
        gt: same shape, float GT depth in metres (a KITTI PNG divided by 256.0), 0 = no depth.
        mask: same shape, bool, optional extra valid mask.
        gt_min: GT validity threshold in metres (0 devkit, 0.1 Ma).

    Returns:
        ``{name: float}`` for :data:`METRIC_NAMES` (rmse/mae mm, irmse/imae 1/km, mse mm^2, imse 1/km^2; rel,
        log10, delta unitless), mean over the images of this batch with valid pixels, plus
        ``n_images``/``n_empty``. For a whole split use :meth:`MetricAccumulator.kitti`.
    """
    acc = MetricAccumulator.kitti(gt_min=gt_min)
    acc._update("kitti_metrics", pred, gt, mask)
    return acc.mean_over_images()
