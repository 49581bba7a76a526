"""Frames from colour + depth files: :func:`rgbd_sample` (a frame dict, the colour image resampled onto a depth
map of another resolution) and the generic :class:`RGBDFolder` dataset. Re-exported by
:mod:`pointfusion.data.formats`.

Datasets return torch tensors in the library's layout: ``rgb`` [3, H, W] float32 in [0, 1], ``depth`` [1, H, W]
float32 metres (0 = invalid), ``intrinsics`` [3, 3] float32 (pixel centres at integer coordinates,
docs/data.md#conventions).
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from ._common import DataFormatError, PathLike
from .camera import depth_grid_intrinsics, resample_to_camera
from .images import IMAGE_EXTENSIONS, read_depth, read_rgb
from .intrinsics_files import _intrinsics_value, read_intrinsics

__all__ = ["rgbd_sample", "RGBDFolder", "read_pair_sample"]


def _to_sample(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, name: str) -> Dict[str, object]:
    return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0),
            "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None],
            "intrinsics": torch.from_numpy(np.asarray(K, dtype=np.float32)), "name": name}


def rgbd_sample(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, name: str, *, depth_K=None,
                source: PathLike = "") -> Dict[str, object]:
    """A frame dict from a colour image and its depth map, which may have another resolution (ARKit, ScanNet):
    then the colour image is resampled onto the depth map's grid (:func:`resample_to_camera`; the ground truth
    stays as measured) and the frame's intrinsics are the depth map's: ``depth_K``, or ``K`` scaled to the
    depth size when only the size differs (:func:`depth_grid_intrinsics`)."""
    if depth.shape == rgb.shape[:2] and depth_K is None:
        return _to_sample(rgb, depth, K, name)
    if depth_K is None:
        (H, W), (h, w) = rgb.shape[:2], depth.shape
        if abs(W / H - w / h) > 0.02 * (W / H):
            raise DataFormatError(source, f"depth is {w}x{h} but its colour image is {W}x{H} (W x H), another "
                                          "aspect ratio: give the depth camera's intrinsics (--depth-intrinsics)")
        depth_K = depth_grid_intrinsics(K, (H, W), (h, w))
    img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
    return {"rgb": resample_to_camera(img, K, depth_K, depth.shape).clamp_(0, 1),
            "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None],
            "intrinsics": torch.from_numpy(np.asarray(depth_K, dtype=np.float32)), "name": name}


_AFFIX = re.compile(r"([-_.]?(color|colour|rgb|image|depth))$|^((color|colour|rgb|image|depth)[-_.]?)",
                    re.IGNORECASE)


def _key(p: Path) -> str:
    """Pairing key: the file stem without a colour/depth affix (``000001-color`` and ``000001-depth`` pair)."""
    return _AFFIX.sub("", p.stem) or p.stem


def _list_images(folder: Path, pattern: Optional[str]) -> List[Path]:
    files = folder.glob(pattern) if pattern else folder.iterdir()
    return sorted(p for p in files if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS + (".npy",))


class RGBDFolder(torch.utils.data.Dataset):
    """A folder of RGB images + depth images + one intrinsics file (RealSense, TUM, Redwood, your own captures).

    Layouts found automatically under ``root`` (or give ``rgb_pattern``/``depth_pattern`` globs relative to it):

    - sub-folders ``rgb/`` (or ``color/``, ``image/``, ``images/``) and ``depth/``, files paired by stem;
    - one flat folder with ``NNN-color.png`` + ``NNN-depth.png`` (``_color``/``_depth``, ``rgb``/``depth``
      prefixes or suffixes are all recognised; ``NNN.png`` + ``NNN_depth.png`` too), paired by the stem without
      the affix.

    Intrinsics: ``intrinsics`` argument (a [3, 3] array or a file path), else the first of ``intrinsics.json``,
    ``intrinsics.txt``, ``camera.json``, ``camera_params.json``, ``K.txt`` in ``root`` (see
    :func:`read_intrinsics`). The depth scale (stored units per metre: 1000 for mm, 5000 for TUM) is the
    ``depth_scale`` argument or a ``"depth_scale"`` key of the JSON file.

    Each item is a dict: ``rgb`` [3, H, W] float32 in [0, 1], ``depth`` [1, H, W] float32 metres (0 = invalid),
    ``intrinsics`` [3, 3] float32, ``name`` (the pairing key).

    Args:
        root: the folder.
        depth_scale: stored depth units per metre.
        intrinsics: [3, 3] array/tensor or a path to an intrinsics file.
        rgb_pattern: glob for the colour images, relative to ``root`` (e.g. ``"color/*.jpg"``).
        depth_pattern: glob for the depth images (e.g. ``"depth/*.png"``).
        max_depth, invalid: invalid-value rule of :func:`read_depth` (0 is always invalid).
        depth_intrinsics: [3, 3] or a file: the depth camera's, when its depth maps have another resolution or
            field of view than the colour images (by default, a depth map of another size but the same aspect
            ratio gets the colour intrinsics scaled to its size). Frames then come at the depth resolution (the
            colour image resampled onto it; see :func:`rgbd_sample`).
    """

    _RGB_DIRS = ("rgb", "color", "colour", "image", "images")
    _K_FILES = ("intrinsics.json", "intrinsics.txt", "camera.json", "camera_params.json", "K.txt")

    def __init__(self, root: PathLike, *, depth_scale: Optional[float] = None, intrinsics=None,
                 rgb_pattern: Optional[str] = None, depth_pattern: Optional[str] = None,
                 max_depth: Optional[float] = None, invalid: Sequence[int] = (65535,), depth_intrinsics=None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"RGBDFolder: root is not a folder: {self.root}")
        self.max_depth, self.invalid = max_depth, tuple(invalid)
        self.depth_K = None if depth_intrinsics is None else _intrinsics_value(depth_intrinsics, "RGBDFolder")
        rgb_files, depth_files = self._discover(rgb_pattern, depth_pattern)
        depth_by_key = {}
        for p in depth_files:
            depth_by_key.setdefault(_key(p), p)
        rgb_by_key = {_key(p): p for p in rgb_files}
        unpaired = sorted(set(rgb_by_key) ^ set(depth_by_key))
        if unpaired:
            raise DataFormatError(self.root, f"{len(unpaired)} colour/depth files without a partner, e.g. "
                                             f"{unpaired[:3]} ({len(rgb_by_key)} colour, {len(depth_by_key)} depth)")
        if not rgb_by_key:
            raise DataFormatError(self.root, "no colour/depth image pairs found")
        self.keys = sorted(rgb_by_key, key=lambda k: (len(k), k))
        self.pairs = [(rgb_by_key[k], depth_by_key[k]) for k in self.keys]
        self.K, file_scale = self._intrinsics(intrinsics)
        scale = depth_scale if depth_scale is not None else file_scale
        if scale is None:
            raise ValueError(f"RGBDFolder: {self.root}: give depth_scale (stored units per metre: 1000 for mm, "
                             "5000 for TUM) or a 'depth_scale' key in the intrinsics JSON")
        if not scale >= 1:
            raise ValueError(f"RGBDFolder: depth_scale must be stored units per metre (>= 1, e.g. 1000 for mm); "
                             f"got {scale}, which looks like metres per unit (RealSense's convention): use 1/{scale}")
        self.depth_scale = float(scale)

    def _discover(self, rgb_pattern, depth_pattern) -> Tuple[List[Path], List[Path]]:
        if rgb_pattern or depth_pattern:
            if not (rgb_pattern and depth_pattern):
                raise ValueError("RGBDFolder: give both rgb_pattern and depth_pattern, or neither")
            return _list_images(self.root, rgb_pattern), _list_images(self.root, depth_pattern)
        depth_dir = self.root / "depth"
        if depth_dir.is_dir():
            for name in self._RGB_DIRS:
                if (self.root / name).is_dir():
                    return _list_images(self.root / name, None), _list_images(depth_dir, None)
            raise DataFormatError(self.root, f"has depth/ but no colour folder (one of {self._RGB_DIRS})")
        files = _list_images(self.root, None)
        depth = [p for p in files if re.search(r"depth", p.stem, re.IGNORECASE)]
        others = [p for p in files if p not in depth]
        named = [p for p in others if re.search(r"colou?r|rgb|image", p.stem, re.IGNORECASE)]
        return named or others, depth  # "1.png" + "1_depth.png" pairs too

    def _intrinsics(self, intrinsics) -> Tuple[np.ndarray, Optional[float]]:
        if intrinsics is not None and not isinstance(intrinsics, (str, Path)):
            return _intrinsics_value(intrinsics, "RGBDFolder"), None
        path = Path(intrinsics) if intrinsics is not None else next(
            (self.root / n for n in self._K_FILES if (self.root / n).is_file()), None)
        if path is None:
            raise FileNotFoundError(f"RGBDFolder: {self.root}: no intrinsics given and none of {self._K_FILES} "
                                    "found there")
        scale = None
        if path.suffix.lower() == ".json":
            try:
                scale = json.loads(path.read_text()).get("depth_scale")
            except (json.JSONDecodeError, AttributeError):
                pass  # read_intrinsics reports the problem
        return read_intrinsics(path), scale

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> Dict[str, object]:
        return read_pair_sample(self, i, self.keys[i])


def read_pair_sample(folder, i: int, name: str) -> Dict[str, object]:
    """Sample ``i`` of a folder dataset of (colour, depth) file pairs (RGBDFolder, TUMRGBD, ScanNetFolder): reads
    ``folder.pairs[i]`` with the folder's depth convention (``depth_scale``, ``max_depth``, ``invalid``) and
    intrinsics (``K``, ``depth_K``)."""
    rgb_path, depth_path = folder.pairs[i]
    depth = read_depth(depth_path, folder.depth_scale, max_depth=folder.max_depth, invalid=folder.invalid)
    return rgbd_sample(read_rgb(rgb_path), depth, np.asarray(folder.K), name, depth_K=folder.depth_K,
                       source=depth_path)
