"""ScanNet-style folders, as ScanNet's SensReader exports a ``.sens`` scan::

    color/<i>.jpg                  1296x968 colour
    depth/<i>.png                  640x480 uint16 mm, 0 = no measurement
    intrinsic/intrinsic_color.txt  4x4 (K in the top-left 3x3), the colour camera
    intrinsic/intrinsic_depth.txt  4x4, the depth camera
    pose/<i>.txt                   4x4 camera to world (not used here)

Colour and depth share a centre and orientation but not a resolution (nor exactly a field of view), so frames
come at the depth map's resolution with the depth camera's intrinsics, the colour image resampled onto that grid
(:func:`pointfusion.data.formats.rgbd_sample`). Also any folder with ``color/`` (or ``rgb/``), ``depth/`` and
``intrinsic/`` in that form.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence

import torch

from ._common import DataFormatError, PathLike
from .formats import IMAGE_EXTENSIONS, read_intrinsics, read_pair_sample

__all__ = ["ScanNetFolder", "is_scannet_folder"]


def _colour_dir(root: Path) -> Optional[Path]:
    return next((root / n for n in ("color", "rgb", "colour") if (root / n).is_dir()), None)


def is_scannet_folder(root: PathLike) -> bool:
    """True when ``root`` has ``depth/``, a colour folder and ``intrinsic/intrinsic_color.txt``."""
    root = Path(root)
    return (root / "depth").is_dir() and _colour_dir(root) is not None \
        and (root / "intrinsic" / "intrinsic_color.txt").is_file()


class ScanNetFolder(torch.utils.data.Dataset):
    """An exported ScanNet scan (see the module docstring); items as :class:`RGBDFolder`'s.

    Args:
        root: the scan folder.
        depth_scale: stored units per metre (default 1000, mm).
        max_depth, invalid: the invalid-value rule of :func:`read_depth`.
    """

    def __init__(self, root: PathLike, *, depth_scale: Optional[float] = None, max_depth: Optional[float] = None,
                 invalid: Sequence[int] = (65535,)):
        self.root = Path(root)
        if not is_scannet_folder(self.root):
            raise DataFormatError(self.root, "not a ScanNet folder (needs color/, depth/ and "
                                             "intrinsic/intrinsic_color.txt)")
        colour = _colour_dir(self.root)
        rgb = {p.stem: p for p in colour.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS}
        depth = {p.stem: p for p in (self.root / "depth").iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS}
        keys = sorted(set(rgb) & set(depth), key=lambda k: (len(k), k))
        if not keys:
            raise DataFormatError(self.root, f"no colour/depth pairs with the same name ({len(rgb)} colour, "
                                             f"{len(depth)} depth images)")
        self.keys = keys
        self.pairs = [(rgb[k], depth[k]) for k in keys]
        self.K = read_intrinsics(self.root / "intrinsic" / "intrinsic_color.txt")
        kd = self.root / "intrinsic" / "intrinsic_depth.txt"
        self.depth_K = read_intrinsics(kd) if kd.is_file() else None
        self.depth_scale = 1000.0 if depth_scale is None else float(depth_scale)
        if not self.depth_scale >= 1:
            raise ValueError(f"ScanNetFolder: depth_scale must be stored units per metre (1000 for mm), got "
                             f"{depth_scale}")
        self.max_depth, self.invalid = max_depth, tuple(invalid)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> Dict[str, object]:
        return read_pair_sample(self, i, self.keys[i])
