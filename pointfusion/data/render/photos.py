"""Photo textures for the synthetic scenes: the photos installed packages ship, a folder, or given images."""
from __future__ import annotations

from pathlib import Path
from typing import List

import torch
import torch.nn.functional as F
from torch import Tensor

from ..formats import read_rgb

__all__ = ["load_photos", "PHOTO_SIZE"]

PHOTO_SIZE = 256  # photos are square-cropped and resized to this side


def _shipped_photos() -> list:
    """Photos that installed packages ship (none is required): matplotlib's sample data, skimage.data."""
    found = []
    try:
        import matplotlib

        folder = Path(matplotlib.get_data_path()) / "sample_data"
        found += [folder / n for n in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png") if (folder / n).is_file()]
    except ImportError:
        pass
    try:
        import skimage.data as sd

        for name in ("astronaut", "coffee", "chelsea", "rocket", "brick", "grass", "gravel", "camera", "text"):
            try:
                found.append(getattr(sd, name)())
            except Exception:  # noqa: BLE001 - an image that would need a download, or a removed one: skip it
                continue
    except ImportError:
        pass
    return found


def load_photos(spec) -> List[Tensor]:
    """Photos as float32 [3, S, S] tensors in [0, 1] (sRGB), square-cropped and resized to S = PHOTO_SIZE.

    ``spec``: False or None (none), ``"auto"`` (the photos installed packages ship), a folder of images, or a
    list of images (paths, uint8 [H, W, 3] arrays, float [3, H, W] tensors).
    """
    if spec is False or spec is None:
        return []
    if isinstance(spec, str) and spec == "auto":
        items = _shipped_photos()
    elif isinstance(spec, (str, Path)):
        folder = Path(spec)
        if not folder.is_dir():
            raise FileNotFoundError(f"SyntheticScenes: photo_textures folder not found: {folder}")
        items = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif"))
        if not items:
            raise ValueError(f"SyntheticScenes: photo_textures folder {folder} holds no images")
    else:
        items = list(spec)
    out = []
    for item in items:
        if isinstance(item, (str, Path)):
            item = read_rgb(item)
        t = torch.as_tensor(item)
        if t.dim() == 2:
            t = t[..., None].expand(-1, -1, 3)
        if t.dim() == 3 and t.shape[-1] in (3, 4) and t.shape[0] not in (3, 4):
            t = t[..., :3].permute(2, 0, 1)
        if t.dim() != 3 or t.shape[0] != 3:
            raise ValueError(f"SyntheticScenes: a photo texture must be [H, W, 3] or [3, H, W], got {list(t.shape)}")
        t = t.float() / 255.0 if not t.is_floating_point() else t.float()
        side = min(t.shape[1:])
        top, left = (t.shape[1] - side) // 2, (t.shape[2] - side) // 2
        sq = t[:, top:top + side, left:left + side][None]
        out.append(F.interpolate(sq, size=(PHOTO_SIZE, PHOTO_SIZE), mode="bilinear", antialias=True,
                                 align_corners=False)[0].clamp(0, 1))
    return out
