"""Depth for your own image and points: ``pointfusion.predict`` and ``pointfusion.load_model``.

Conventions: ``rgb`` an H x W x 3 uint8 array (as read from a file) or a [3, H, W] float tensor in [0, 1];
``points`` [N, 3] in the camera frame (x right, y down, z forward), any unit (metres usually), N may be 0 and
non-finite or behind-camera points are ignored; ``intrinsics`` [3, 3] in pixels of this image, pixel centres at
integer coordinates (subtract 0.5 from cx, cy given in COLMAP's convention). Any image size works (the model pads
internally and crops back). The depth comes back in the points' unit (metres with no points: the model then
predicts from the image alone).

Shipped checkpoints live in ``pointfusion/weights/<name>/`` (see :data:`SHIPPED`); ``checkpoint=None`` uses
``"pointfusion"`` if shipped, else ``"pointfusion-small"``.
"""
from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
from torch import Tensor, nn

from . import checkpoint as ckpt

__all__ = ["Prediction", "predict", "load_model", "SHIPPED", "default_checkpoint"]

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
        confidence: float32 [H, W] in (0, 1), the finest Fusion-Net's confidence (ones for a model without the
            confidence branch).
    """

    depth: np.ndarray
    confidence: np.ndarray


def default_checkpoint() -> Path:
    """The shipped checkpoint ``checkpoint=None`` means; FileNotFoundError (with how to train one) if none is."""
    for name in SHIPPED:
        if (WEIGHTS_DIR / name / "model.index.json").is_file():
            return WEIGHTS_DIR / name
    raise FileNotFoundError(_NO_DEFAULT.format(names=list(SHIPPED), dir=WEIGHTS_DIR))


def _resolve(name_or_path: Union[str, Path, None]) -> Path:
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
        :class:`pointfusion.models.PointFusion` with the architecture recorded in the checkpoint.

    Raises:
        FileNotFoundError: no such checkpoint (or none shipped, for None).
        pointfusion.checkpoint.CheckpointError: corrupt shards, or weights that do not fit the architecture.
    """
    from .models import PointFusion, PointFusionConfig

    d = _resolve(name_or_path)
    weights, index = ckpt.load_tensors(d, "model", verify=verify)
    mc = dict(index.get("metadata", {}).get("model_config", {}))
    names = {f.name for f in dataclasses.fields(PointFusionConfig)}
    unknown = sorted(set(mc) - names)
    if unknown:
        raise ckpt.CheckpointError(f"checkpoint {d}: model_config has fields {unknown} that this version's "
                                   "PointFusionConfig does not know (a newer pointfusion wrote it?)")
    model = PointFusion(PointFusionConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in mc.items()}))
    weights = {k: v.float() if v.is_floating_point() else v for k, v in ckpt.strip_prefixes(weights).items()}
    missing, unexpected = model.load_state_dict(weights, strict=False)
    if missing or unexpected:
        raise ckpt.CheckpointError(f"checkpoint {d}: weights do not match the architecture in its model_config: "
                                   f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, unexpected "
                                   f"{unexpected[:5]}{'...' if len(unexpected) > 5 else ''}")
    return model.to(_device(device)).eval()


def _device(device) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


_cache_lock = threading.Lock()
_cache: dict = {}


def _cached_model(checkpoint, device: torch.device) -> nn.Module:
    d = _resolve(checkpoint)
    index = d / "model.index.json"
    key = (str(d.resolve()), index.stat().st_mtime_ns, str(device))
    with _cache_lock:
        if key not in _cache:
            _cache.clear()  # one model at a time: predict() is for interactive use and scripts
            _cache[key] = load_model(d, device=device)
        return _cache[key]


def _as_rgb(rgb) -> Tensor:
    """[3, H, W] float32 in [0, 1] from an H x W x 3 uint8 array/tensor or a [3, H, W] float tensor/array."""
    t = torch.from_numpy(np.ascontiguousarray(rgb)) if isinstance(rgb, np.ndarray) else rgb
    if not isinstance(t, Tensor):
        raise ValueError(f"pointfusion.predict: rgb must be a numpy array or torch tensor, got {type(rgb).__name__}")
    if t.dtype == torch.uint8:
        if t.dim() != 3 or t.shape[-1] != 3:
            raise ValueError(f"pointfusion.predict: a uint8 rgb must be H x W x 3, got shape {list(t.shape)}")
        return t.permute(2, 0, 1).float().div(255.0)
    if t.is_floating_point():
        if t.dim() != 3 or t.shape[0] != 3:
            hint = " (an H x W x 3 float image: pass rgb.permute(2, 0, 1), or uint8)" \
                if t.dim() == 3 and t.shape[-1] == 3 else ""
            raise ValueError(f"pointfusion.predict: a float rgb must be [3, H, W] in [0, 1], got shape "
                             f"{list(t.shape)}{hint}")
        if t.numel() and float(t.max()) > 1.5:
            raise ValueError(f"pointfusion.predict: a float rgb must be in [0, 1], got values up to "
                             f"{float(t.max()):.1f} (divide by 255, or pass uint8)")
        return t.float()
    raise ValueError(f"pointfusion.predict: rgb must be uint8 H x W x 3 or float [3, H, W], got dtype {t.dtype}")


def _as_float(x, name: str, shape_ok, expected: str) -> Tensor:
    t = torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else torch.as_tensor(x)
    if not shape_ok(t.shape):
        raise ValueError(f"pointfusion.predict: {name} must be {expected}, got shape {list(t.shape)}")
    return t.float()


@torch.no_grad()
def predict(rgb, points, intrinsics, *, checkpoint: Union[str, Path, None] = None,
            device: Union[str, torch.device, None] = None) -> Prediction:
    """Dense depth for one image from sparse 3D points.

    Args:
        rgb: H x W x 3 uint8 array, or [3, H, W] float tensor in [0, 1].
        points: [N, 3] camera-frame points (array or tensor), N >= 0; any unit, the depth comes back in it.
        intrinsics: [3, 3] of this image, pixels, pixel centres at integer coordinates.
        checkpoint: checkpoint path (see :func:`load_model`), a shipped name, or None for the shipped default.
        device: default CUDA when available, else the CPU. The model is cached between calls.

    Returns:
        :class:`Prediction` with float32 [H, W] ``depth`` and ``confidence`` numpy arrays.

    Raises:
        ValueError: inputs of the wrong shape or dtype (the message names the argument).
        FileNotFoundError: no such checkpoint, or none shipped for ``checkpoint=None``.
    """
    img = _as_rgb(rgb)
    pts = _as_float(points, "points", lambda s: len(s) == 2 and s[1] == 3, "[N, 3] (N may be 0)")
    K = _as_float(intrinsics, "intrinsics", lambda s: tuple(s) == (3, 3), "[3, 3]")
    if not (torch.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"pointfusion.predict: intrinsics must be finite with fx, fy > 0, got {K.tolist()}")
    dev = _device(device)
    model = _cached_model(checkpoint, dev)
    out = model(img[None].to(dev), pts[None].to(dev), K[None].to(dev))
    return Prediction(depth=out["depth"][0, 0].float().cpu().numpy(),
                      confidence=out["confidence"][0, 0].float().cpu().numpy())

