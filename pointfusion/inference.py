"""Depth for your own image and points: ``pointfusion.predict`` and ``pointfusion.load_model``.

Conventions: ``rgb`` an H x W x 3 uint8 array (as read from a file) or a [3, H, W] float tensor in [0, 1];
``points`` [N, 3] in the camera frame (x right, y down, z forward), any unit (metres usually), N may be 0 and
non-finite or behind-camera points are ignored; ``intrinsics`` [3, 3] in pixels of this image, pixel centres at
integer coordinates (subtract 0.5 from cx, cy given in COLMAP's convention). Any image size works (the model pads
internally and crops back). The depth comes back in the points' unit (metres with no points: the model then
predicts from the image alone).

Large images: the model runs at a working resolution whose longer side is at most ``max_side`` pixels, or at several
(a list of sides), the depths averaged in log. ``"auto"`` is the longer side of the images the checkpoint was
trained on (the scale its convolutions learnt; :data:`DEFAULT_MAX_SIDE` for a model that does not record it). The
default, :data:`DEFAULT_SIDES` (``"auto"`` and 640 px), measured better on the real frames of docs/results.md
than either alone: the trained side sees the points as sparse as in training, the larger run keeps the image's
detail (far and small structures). Back at the input size (:func:`run_model`), the fill
model's correction (log depth minus log fill) is upsampled and applied to the fill computed at full resolution, so
the points' detail is kept; other models' depth is upsampled. Both upsamplings are joint bilateral, guided by the
full-resolution image (:func:`upsample_depth`), which keeps edges on colour edges. The working resolution's
helpers are in :mod:`pointfusion.resolution` (its public names re-exported here).

Shipped checkpoints live in ``pointfusion/weights/<name>/`` (see :data:`SHIPPED`); ``checkpoint=None`` uses
``"pointfusion"`` if shipped, else ``"pointfusion-small"``.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time
import warnings
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import checkpoint as ckpt
from . import ops
from .data.camera import resize_intrinsics
from .resolution import (DEFAULT_MAX_SIDE, DEFAULT_SIDES, check_max_side, upsample_depth, working_side, working_sides,
                         working_size)

__all__ = ["Prediction", "predict", "run_model", "working_side", "working_sides", "depth_confidence", "load_model",
           "checkpoint_path", "SHIPPED", "default_checkpoint", "upsample_depth", "DEFAULT_MAX_SIDE", "DEFAULT_SIDES",
           "InputWarning", "check_intrinsics"]


class InputWarning(UserWarning):
    """Inputs that run but probably not as meant (no usable points, no point inside the image)."""

WEIGHTS_DIR = Path(__file__).parent / "weights"
SHIPPED = ("pointfusion", "pointfusion-small")
"""Names of the checkpoints a release may ship under ``pointfusion/weights/``, in order of preference."""

_NO_DEFAULT = ("no default checkpoint is shipped with this copy of pointfusion (looked for {names} under {dir}). "
               "Train one and pass its path, e.g.\n"
               "  pointfusion train --set model.width=0.25 --set data.image_size=96,128 --set max_minutes=5 "
               "--set output_dir=runs/small\n"
               "then checkpoint='runs/small' (or `make demo`, which trains the small model into runs/demo-small)")


@dataclasses.dataclass
class Prediction:
    """Output of :func:`predict`.

    Attributes:
        depth: float32 [H, W] depth (z, not ray length) in the points' unit, > 0 everywhere.
        confidence: float32 [H, W] in (0, 1], low at depth edges and far from the points
            (:func:`depth_confidence`).
    """

    depth: np.ndarray
    confidence: np.ndarray


def default_checkpoint() -> Path:
    """The shipped checkpoint ``checkpoint=None`` means; FileNotFoundError (with how to train one) if none is."""
    for name in SHIPPED:
        if (WEIGHTS_DIR / name / "model.index.json").is_file():
            return WEIGHTS_DIR / name
    raise FileNotFoundError(_NO_DEFAULT.format(names=list(SHIPPED), dir=WEIGHTS_DIR))


def checkpoint_path(name_or_path: Union[str, Path, None]) -> Path:
    """The checkpoint folder a name (:data:`SHIPPED`), a path (checkpoint or run folder) or None (the default)
    means; FileNotFoundError / CheckpointError when there is none."""
    if name_or_path is None:
        return default_checkpoint()
    if isinstance(name_or_path, str) and name_or_path in SHIPPED:
        d = WEIGHTS_DIR / name_or_path
        if not (d / "model.index.json").is_file():
            raise FileNotFoundError(f"checkpoint {name_or_path!r} is not shipped with this copy of pointfusion "
                                    f"(no {d / 'model.index.json'}); pass the path of a trained checkpoint")
        return d
    return ckpt.resolve_checkpoint(name_or_path)


def load_model(name_or_path: Union[str, Path, None] = None, *, device: Union[str, torch.device, None] = None,
               verify: bool = True) -> nn.Module:
    """Loads a Point-Fusion checkpoint as a ready model (eval mode, float32).

    Args:
        name_or_path: a shipped name (:data:`SHIPPED`), a checkpoint directory, a file in one, or a training
            output folder (its latest checkpoint); None for the shipped default.
        device: where to put the model (default: CUDA when available, else the CPU).
        verify: check the shards' SHA-256 against the index.

    Returns:
        :class:`pointfusion.models.PointFusion` with the architecture recorded in the checkpoint; on the CPU its
        weights are channels-last (the layout oneDNN's convolutions run fastest in; outputs equal to float32
        rounding either way).

    Raises:
        FileNotFoundError: no such checkpoint (or none shipped, for None).
        pointfusion.checkpoint.CheckpointError: corrupt shards, or weights that do not fit the architecture.
    """
    from .models import PointFusion, PointFusionConfig

    import pickle

    d = checkpoint_path(name_or_path)
    try:
        weights, index = ckpt.load_tensors(d, "model", verify=verify)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as e:
        # torch.load(weights_only=True) refuses pickled objects (UnpicklingError) and fails on broken zips
        first = next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
        raise ckpt.CheckpointError(f"checkpoint {d}: its weights do not load ({type(e).__name__}: {first[:200]}); "
                                   "a pointfusion checkpoint holds plain tensors only") from e
    mc = dict(index.get("metadata", {}).get("model_config", {}))
    unknown = PointFusionConfig.unknown_fields(mc)
    if unknown:
        raise ckpt.CheckpointError(f"checkpoint {d}: model_config has fields {unknown} that this version's "
                                   "PointFusionConfig does not know (a newer pointfusion wrote it?)")
    model = PointFusion(PointFusionConfig.from_dict(mc))  # a config from before the fill model: the paper's network
    weights = {k: v.float() if v.is_floating_point() else v for k, v in ckpt.strip_prefixes(weights).items()}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise ckpt.CheckpointError(f"checkpoint {d}: weights do not match the architecture in its model_config: "
                                   f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, unexpected "
                                   f"{unexpected[:5]}{'...' if len(unexpected) > 5 else ''}")
    model.trained_image_size = _trained_image_size(d)
    dev = _device(device)
    model = model.to(dev)
    if dev.type == "cpu":  # oneDNN's convolutions are faster channels-last (models.pointfusion.cat_channels)
        model = model.to(memory_format=torch.channels_last)
    return model.eval()


def _trained_image_size(d: Path) -> Optional[tuple]:
    """(H, W) of the training images from the checkpoint's config.json, None when it does not say."""
    import json

    try:
        h, w = (int(v) for v in json.loads((d / "config.json").read_text())["data"]["image_size"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return (h, w) if h > 0 and w > 0 else None


def _device(device) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


_cache_lock = threading.Lock()
_cache: dict = {}


def _cached_model(checkpoint, device: torch.device) -> nn.Module:
    d = checkpoint_path(checkpoint)
    index = d / "model.index.json"
    key = (str(d.resolve()), index.stat().st_mtime_ns, str(device))
    with _cache_lock:
        if key not in _cache:
            _cache.clear()  # one model at a time: predict() is for interactive use and scripts
            _cache[key] = load_model(d, device=device)
        return _cache[key]


def _as_rgb(rgb) -> Tensor:
    """[3, H, W] float32 in [0, 1] from an H x W x 3 uint8 array/tensor or a [3, H, W] float tensor/array."""
    if rgb is None:
        raise ValueError("pointfusion.predict: rgb must be an H x W x 3 uint8 array or a [3, H, W] float tensor in "
                         "[0, 1], got None")
    t = torch.from_numpy(np.ascontiguousarray(rgb)) if isinstance(rgb, np.ndarray) else rgb
    if not isinstance(t, Tensor):
        raise ValueError(f"pointfusion.predict: rgb must be a numpy array or torch tensor, got {type(rgb).__name__}")
    if t.dtype == torch.uint8:
        if t.dim() != 3 or t.shape[-1] != 3:
            raise ValueError(f"pointfusion.predict: a uint8 rgb must be H x W x 3, got shape {list(t.shape)}")
        t = t.permute(2, 0, 1).float().div(255.0)
    elif t.is_floating_point():
        if t.dim() != 3 or t.shape[0] != 3:
            hint = " (an H x W x 3 float image: pass rgb.permute(2, 0, 1), or uint8)" \
                if t.dim() == 3 and t.shape[-1] == 3 else ""
            raise ValueError(f"pointfusion.predict: a float rgb must be [3, H, W] in [0, 1], got shape "
                             f"{list(t.shape)}{hint}")
        bad = int((~torch.isfinite(t)).sum())
        if bad:
            raise ValueError(f"pointfusion.predict: rgb has {bad} NaN/inf values (of {t.numel()}); the depth "
                             "would be NaN everywhere")
        if t.numel() and float(t.max()) > 1.5:
            raise ValueError(f"pointfusion.predict: a float rgb must be in [0, 1], got values up to "
                             f"{float(t.max()):.1f} (divide by 255, or pass uint8)")
        t = t.float()
    else:
        raise ValueError(f"pointfusion.predict: rgb must be uint8 H x W x 3 or float [3, H, W], got dtype {t.dtype}")
    if min(t.shape[-2:]) < 1:
        raise ValueError(f"pointfusion.predict: rgb is empty (shape {list(t.shape)})")
    return t


def _as_float(x, name: str, shape_ok, expected: str) -> Tensor:
    if x is None:
        raise ValueError(f"pointfusion.predict: {name} must be {expected}, got None")
    if isinstance(x, np.ndarray) or not isinstance(x, Tensor):
        try:
            a = np.asarray(x)
        except Exception as e:  # noqa: BLE001 - ragged lists and the like
            raise ValueError(f"pointfusion.predict: {name} must be {expected} numbers ({e})") from e
        if a.dtype.kind not in "biuf":
            raise ValueError(f"pointfusion.predict: {name} must hold real numbers, got dtype {a.dtype}")
        t = torch.from_numpy(np.ascontiguousarray(a))
    else:
        t = x
        if t.is_complex():
            raise ValueError(f"pointfusion.predict: {name} must hold real numbers, got dtype {t.dtype}")
    if not shape_ok(t.shape):
        raise ValueError(f"pointfusion.predict: {name} must be {expected}, got shape {list(t.shape)}")
    return t.detach().float()


def check_intrinsics(K, image_hw, name: str = "intrinsics") -> str:
    """Empty string when ``K`` [3, 3] is a plausible pinhole matrix for an image of ``image_hw`` (H, W), else
    what is wrong: not finite, fx or fy <= 0, last row not [0, 0, 1], or a focal length for a field of view
    outside 0.05-175 degrees (e.g. fx = 1e12). The principal point may lie anywhere (crops keep it)."""
    K = np.asarray(K, dtype=np.float64)
    H, W = image_hw
    if K.shape != (3, 3):
        return f"{name} must be [3, 3], got shape {list(K.shape)}"
    if not np.isfinite(K).all():
        return f"{name} must be finite, got {K.tolist()}"
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0):
        return f"{name}: fx, fy > 0 required, got fx = {fx:g}, fy = {fy:g}"
    if not (np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0):
        return (f"{name} must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()} "
                "(last row must be [0, 0, 1])")
    for f, size, axis in ((fx, W, "fx"), (fy, H, "fy")):
        fov = math.degrees(2 * math.atan(size / (2 * f)))
        if not 0.05 <= fov <= 175:
            return (f"{name}: {axis} = {f:g} px gives a {fov:.3g} degree field of view over {size} px: not a "
                    "camera (focal lengths are in pixels of this image, typically 0.5-2x its width)")
    return ""


CORRECTION_FADE = 3.0
"""Within this many working-resolution pixels of the nearest point, :func:`run_model` fades the fill model's
upsampled correction linearly to 0 at the point: there the full-resolution fill is (close to) the measurement,
finer than the grid the correction was computed on. Chosen on 12 TUM fr1/rpy frames (docs/results.md, session 5:
uniform points -0.1 / -1.5 / -3.6 / -6.8% RMSE at 32 / 200 / 500 / 2000, SfM-like 0 / -0.1 / 0 / +2.2%)."""

CONFIDENCE_WINDOW = 9
"""Side (pixels) of the window of :func:`depth_confidence`'s local log-depth spread."""
CONFIDENCE_SCALE = 0.03
"""Uncertainty at which :func:`depth_confidence` is 0.5: a point of the image's geometric-mean depth on flat ground
has the floor's, 0.01 (confidence 0.75)."""
CONFIDENCE_FLOOR = 0.01
"""Log-depth spread every pixel is given on top of its own: a flat region is not certain far from the points."""
CONFIDENCE_FAR_POWER = 1
"""Exponent of the distance term of :func:`depth_confidence`."""
CONFIDENCE_DEPTH_POWER = 1
"""Exponent of the depth term of :func:`depth_confidence` (depth over the image's geometric-mean depth): the
error in metres of a pixel grows with its depth. With it the distance term needs no higher power (floor, far
power and depth power chosen together on the synthetic, RealSense, NYU-like and fr2/desk frames, docs/results.md,
session 11)."""


@torch.no_grad()
def depth_confidence(depth: Tensor, distance: Tensor, lengths: Tensor, *, floor: float = CONFIDENCE_FLOOR,
                     far_power: float = CONFIDENCE_FAR_POWER, depth_power: float = CONFIDENCE_DEPTH_POWER) -> Tensor:
    """How far a predicted depth can be trusted, from where the error of depth completion lies: at depth edges,
    far from the points, and deep (an error in metres grows with the depth).

    ``spread`` is the standard deviation of log(depth) in the :data:`CONFIDENCE_WINDOW` window around the pixel
    (large on and beside an edge, whose side the model may have got wrong), ``far`` = 1 + distance to the nearest
    point / the points' mean spacing sqrt(H W / n), ``deep`` = depth / the image's geometric-mean depth; the
    confidence is ``1 / (1 + (spread + floor) * far ** far_power * deep ** depth_power /``
    :data:`CONFIDENCE_SCALE` ``)``. A sample without points has ``far`` = 1 + the image diagonal / sqrt(H W).
    Measured with scripts/confidence_study.py on 8 held-out TUM fr1/rpy frames and the shipped small model
    (docs/results.md, session 11): the more confident half of the pixels has on average 0.31x / 0.20x / 0.12x the
    RMSE of the other half at 32 / 200 / 500 uniform points, 0.42x / 0.28x / 0.29x at SfM-like points (session
    10's ``(spread + 0.003) * far ** 3``: 0.47x / 0.25x / 0.14x and 0.57x / 0.38x / 0.30x).

    Args:
        depth: [B, 1, H, W] positive. distance: [B, 1, H, W] pixels to the nearest point (inf without points).
        lengths: int64 [B] points per sample.
        floor, far_power, depth_power: default :data:`CONFIDENCE_FLOOR`, :data:`CONFIDENCE_FAR_POWER` and
            :data:`CONFIDENCE_DEPTH_POWER` (scripts/confidence_study.py compares others).

    Returns:
        [B, 1, H, W] float32 in (0, 1].
    """
    H, W = depth.shape[-2:]
    # float64 and centred: E[x^2] - E[x]^2 cancels, and float32 would leave ~3e-4 of noise in the spread
    logd = torch.log(depth.double().clamp_min(1e-12))
    logd = logd - logd.mean(dim=(-2, -1), keepdim=True)
    k = CONFIDENCE_WINDOW
    mean = F.avg_pool2d(logd, k, 1, k // 2, count_include_pad=False)
    spread = (F.avg_pool2d(logd * logd, k, 1, k // 2, count_include_pad=False) - mean * mean).clamp_min(0).sqrt()
    spacing = (H * W / lengths.clamp_min(1).float()).sqrt().view(-1, 1, 1, 1).to(depth.device)
    dist = torch.where(torch.isfinite(distance), distance.float(), math.hypot(H, W))
    far = 1 + dist / spacing
    uncertainty = (spread.float() + floor) * far ** far_power
    if depth_power:
        deep = torch.exp(depth_power * logd).clamp(max=1e30).float()  # logd is centred: depth / geometric mean
        uncertainty = uncertainty * deep
    return (1 / (1 + uncertainty / CONFIDENCE_SCALE)).float()


@torch.no_grad()
def run_model(model: nn.Module, rgb: Tensor, points: Tensor, intrinsics: Tensor, *,
              max_side=DEFAULT_SIDES, lengths: Optional[Tensor] = None) -> dict:
    """A Point-Fusion model at its working resolution, the result back at the input's.

    The image is area-downsampled so that its longer side is :func:`working_side` (the intrinsics with it) and
    the model runs there. For the fill model, the correction it made, log(depth) - log(fill) at the working
    resolution, is upsampled and applied to :func:`pointfusion.ops.densify` of the points at the input
    resolution (the model's sectors), faded out within :data:`CORRECTION_FADE` working pixels of each point, so
    the fill's full-resolution detail around every point is kept; for other models, and samples without a point,
    the depth itself is upsampled. Upsampling: :func:`upsample_depth` (joint bilateral, guided by ``rgb``). Images
    no larger than the working side run as they are. With a list of sides the model runs at each (sides at or
    above the input's size once, as it is) and the depth is the geometric mean of the runs' depths (for the fill
    model: the fill times exp of the mean correction). The confidence is :func:`depth_confidence` of the result.

    Args:
        model: :class:`pointfusion.models.PointFusion` (or a module with its forward and outputs).
        rgb: [B, 3, H, W] float in [0, 1]. points: [B, N, 3] camera frame. intrinsics: [B, 3, 3] or [3, 3].
        max_side: ``"auto"`` (the side the checkpoint was trained at, ``model.trained_image_size``, else
            :data:`DEFAULT_MAX_SIDE`), an integer >= 8, None / 0 (full size), or a tuple / list of those (default
            :data:`DEFAULT_SIDES`: ``"auto"`` and 640 px).
        lengths: optional int64 [B], valid points per sample.

    Returns:
        dict with ``depth`` and ``confidence`` (:func:`depth_confidence`) [B, 1, H, W] float32 and, for the fill
        model, ``fill`` [B, 1, H, W] (the fill at the input's size, 0 where a sample has no point); on the CPU when
        upsampled (the bilateral upsampling runs there), else on the model's device.
    """
    B, _, H, W = rgb.shape
    K = intrinsics.expand(B, 3, 3) if intrinsics.dim() == 2 else intrinsics
    kw = {} if lengths is None else {"lengths": lengths}
    config = getattr(model, "config", None)
    is_fill = getattr(config, "prior", "none") == "fill"
    runs = working_sides(model, max_side, (H, W))  # None: at the input's size
    # the fill (and distance to the nearest point) at the input's size, as ops.densify computes it; the upsampled
    # runs and the confidence need it (and the number of points in the image); on the CPU where a run upsamples
    where = torch.device("cpu") if any(runs) else points.device
    pts, Kd = points.detach().float().to(where), K.float().to(where)
    lens = None if lengths is None else lengths.to(where)
    proj = ops.project_points(pts, Kd, (H, W), lengths=lens)
    dense = ops.densify_uv(proj.uv, proj.depth, (H, W), sectors=getattr(config, "fill_sectors", 4), lengths=lens)
    # with several runs the full-size one's correction fades out near the points too, as the others' do (else with
    # dense points it corrects pixels that the fill already gets right)
    rgb_cpu = rgb.float().cpu() if any(runs) else None  # the upsampling's guide, copied once for every run
    depths = [_depth_at(model, side, rgb, rgb_cpu, points, K, kw, dense, is_fill, fade=len(runs) > 1)
              for side in runs]
    if len(depths) == 1:
        depth = depths[0]
    else:  # the geometric mean: the fill model's corrections are averaged in log depth
        depth = torch.stack([torch.log(d.to(where)) for d in depths]).mean(0).exp()
    result = {"depth": depth, "confidence": depth_confidence(depth, dense.distance, (proj.pix >= 0).sum(1))}
    if is_fill:
        result["fill"] = dense.depth
    return result


def _depth_at(model: nn.Module, side: Optional[int], rgb: Tensor, rgb_cpu: Optional[Tensor], points: Tensor,
              K: Tensor, kw: dict, dense, is_fill: bool, fade: bool = False) -> Tensor:
    """One run of :func:`run_model`: the model at working side ``side`` (None: at the input's size, on its device),
    the depth brought back to the input's size on the CPU (``rgb_cpu``: ``rgb`` there, float32, the upsampling's
    guide); the fill model's correction applied to ``dense`` (ops.densify's result at the input's size), faded out
    within :data:`CORRECTION_FADE` of this run's pixels of each point. A run at the input's size gives the model's
    depth as it is, unless ``fade``."""
    B, _, H, W = rgb.shape
    if side is None:
        depth = model(rgb, points, K, **kw)["depth"].float()
        if not (fade and is_fill):
            return depth
        depth_lo, fill_lo, rgb_lo, w = depth.cpu(), dense.depth.float().cpu(), None, W
    else:
        h, w = working_size(H, W, side)
        rgb_lo = F.interpolate(rgb, size=(h, w), mode="area")
        K_lo = resize_intrinsics(K, w / W, h / H)  # area resizing keeps the grid's outer edges
        out = model(rgb_lo, points, K_lo, **kw)
        depth_lo = out["depth"].float().cpu()
        fill_lo = out["fill"].float().cpu() if is_fill else None
        rgb_lo = rgb_lo.float().cpu()
    depth = torch.empty(B, 1, H, W)
    for b in range(B):
        if fill_lo is not None and bool((fill_lo[b] > 0).all()) and bool((dense.depth[b] > 0).all()):
            corr = torch.log(depth_lo[b, 0]) - torch.log(fill_lo[b, 0])
            if rgb_lo is not None:
                corr = upsample_depth(corr, rgb_lo[b], rgb_cpu[b])
            weight = (dense.distance[b, 0] * (w / W) / CORRECTION_FADE).clamp(max=1)  # in working pixels
            depth[b, 0] = dense.depth[b, 0] * torch.exp(weight * corr)
        elif rgb_lo is not None:  # the paper's network, or no point in this sample: the depth itself
            depth[b, 0] = upsample_depth(depth_lo[b, 0], rgb_lo[b], rgb_cpu[b])
        else:
            depth[b, 0] = depth_lo[b, 0]
    return depth


@torch.no_grad()
def predict(rgb, points, intrinsics, *, checkpoint: Union[str, Path, None] = None,
            device: Union[str, torch.device, None] = None, max_side=DEFAULT_SIDES,
            progress: Optional[Callable[[str], None]] = None) -> Prediction:
    """Dense depth for one image from sparse 3D points.

    Args:
        rgb: H x W x 3 uint8 array, or [3, H, W] float tensor in [0, 1] (finite).
        points: [N, 3] camera-frame points (array or tensor), N >= 0; any unit, the depth comes back in it.
            Non-finite points and points behind the camera are ignored (a warning when none is left).
        intrinsics: [3, 3] of this image, pixels, pixel centres at integer coordinates.
        checkpoint: checkpoint path (see :func:`load_model`), a shipped name, or None for the shipped default.
        device: default CUDA when available, else the CPU. The model is cached between calls.
        max_side: the model runs on the image resized so that its longer side is at most this: ``"auto"`` (the
            side the checkpoint was trained at), an integer >= 8, None / 0 (full size), or a tuple / list of those
            (the model runs at each, the depths are averaged in log; default :data:`DEFAULT_SIDES`, ``"auto"`` and
            640 px); the result comes back to H x W as :func:`run_model` says.
        progress: called with a short message at each stage (e.g. ``print``), for long runs.

    Returns:
        :class:`Prediction` with float32 [H, W] ``depth`` and ``confidence`` numpy arrays.

    Raises:
        ValueError: inputs of the wrong shape, dtype or value (the message names the argument).
        FileNotFoundError: no such checkpoint, or none shipped for ``checkpoint=None``.
    """
    img = _as_rgb(rgb)
    pts = _as_float(points, "points", lambda s: len(s) == 2 and s[1] == 3, "[N, 3] (N may be 0)")
    K = _as_float(intrinsics, "intrinsics", lambda s: tuple(s) == (3, 3), "[3, 3]")
    H, W = img.shape[-2:]
    problem = check_intrinsics(K.double().numpy(), (H, W))
    if problem:
        raise ValueError(f"pointfusion.predict: {problem}")
    check_max_side(max_side, "pointfusion.predict")
    usable = torch.isfinite(pts).all(1) & (pts[:, 2] > 0)
    if len(pts) and not bool(usable.any()):
        warnings.warn(f"none of the {len(pts)} points is usable (all non-finite or behind the camera, z <= 0): "
                      "the depth comes from the image alone", InputWarning, stacklevel=2)
    elif not len(pts):
        warnings.warn("0 points: the depth comes from the image alone, in the scale the model learnt (metres "
                      "for the shipped checkpoints)", InputWarning, stacklevel=2)
    else:
        p = pts[usable].double()
        Kd = K.double()
        u = Kd[0, 0] * p[:, 0] / p[:, 2] + Kd[0, 1] * p[:, 1] / p[:, 2] + Kd[0, 2]
        v = Kd[1, 1] * p[:, 1] / p[:, 2] + Kd[1, 2]
        inside = (u > -0.5) & (u < W - 0.5) & (v > -0.5) & (v < H - 0.5)
        if not bool(inside.any()):
            warnings.warn(f"none of the {int(usable.sum())} usable points projects into the {W}x{H} image: check "
                          "the intrinsics and that the points are in the camera frame (x right, y down, z "
                          "forward)", InputWarning, stacklevel=2)
    dev = _device(device)
    model = _cached_model(checkpoint, dev)
    note = progress or (lambda msg: None)
    at = [f"{w}x{h}" for h, w in ((H, W) if side is None else working_size(H, W, side)
                                  for side in working_sides(model, max_side, (H, W)))]
    shown = ",".join("full" if not v else str(v) for v in (max_side if isinstance(max_side, (tuple, list))
                                                           else (max_side,)))
    note(f"model at {' and '.join(at)} (input {W}x{H}, max side {shown}), {int(usable.sum())} points")
    t0 = time.perf_counter()
    out = run_model(model, img[None].to(dev), pts[None].to(dev), K[None].to(dev), max_side=max_side)
    depth, conf = out["depth"][0, 0].float().cpu(), out["confidence"][0, 0].float().cpu()
    note(f"model and upsampling {time.perf_counter() - t0:.1f} s")
    return Prediction(depth=depth.numpy(), confidence=conf.numpy())
