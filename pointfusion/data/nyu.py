"""NYU-v2 in the "sparse-to-dense" h5 layout: one-frame files (:func:`read_nyu_h5`, :func:`write_nyu_h5`) and
the :class:`NYUv2H5` dataset with the usual 228x304 evaluation crop. h5py is optional:
``pip install pointfusion[io]``. Re-exported by :mod:`pointfusion.data.formats`.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Dict, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from ._common import DataFormatError, PathLike, as_numpy, atomic_write, require
from .camera import crop_intrinsics, resize_intrinsics
from .rgbd import _to_sample

__all__ = ["NYU_INTRINSICS", "read_nyu_h5", "write_nyu_h5", "NYUv2H5"]

# NYU-v2 RGB camera, 640x480 (toolbox camera_params.m), as used by sparse-to-dense and NLSPN. The toolbox's
# MATLAB code indexes pixels from 1, so the principal point may be one pixel off in the integer-centre convention;
# the field uses these values unchanged and so do we.
NYU_INTRINSICS = np.array([[5.1885790117450188e+02, 0.0, 3.2558244941119034e+02],
                           [0.0, 5.1946961112127485e+02, 2.5373616633400465e+02],
                           [0.0, 0.0, 1.0]])


def read_nyu_h5(path: PathLike) -> Tuple[np.ndarray, np.ndarray]:
    """Read one frame of the NYU-v2 "sparse-to-dense" h5 layout.

    The file holds ``'rgb'`` uint8 [3, H, W] (channel-first) and ``'depth'`` float32 [H, W] metres, registered to
    the RGB image and already hole-filled (480x640 in the official tarball).

    Returns:
        ``(rgb, depth)``: uint8 [H, W, 3] and float32 [H, W] metres (non-finite or negative values -> 0).
    """
    h5py = require("h5py", "read_nyu_h5")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_nyu_h5: no such file: {path}")
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in ("rgb", "depth") if k not in f]
            if missing:
                raise DataFormatError(path, f"missing dataset(s) {missing}; found keys {sorted(f.keys())} "
                                            "(expected the sparse-to-dense layout 'rgb' [3, H, W], 'depth' [H, W])")
            rgb, depth = np.array(f["rgb"]), np.array(f["depth"])
    except DataFormatError:
        raise
    except Exception as e:  # noqa: BLE001 - h5py raises OSError/KeyError/... for broken files
        raise DataFormatError(path, f"not a readable HDF5 file ({type(e).__name__}: {e})") from e
    if rgb.ndim != 3 or rgb.shape[0] != 3:
        raise DataFormatError(path, f"'rgb' must be [3, H, W], got shape {rgb.shape}")
    if depth.shape != rgb.shape[1:]:
        raise DataFormatError(path, f"'depth' shape {depth.shape} does not match 'rgb' [3, H, W] {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise DataFormatError(path, f"'rgb' must be uint8, got {rgb.dtype}")
    d = depth.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return np.ascontiguousarray(rgb.transpose(1, 2, 0)), d


def write_nyu_h5(path: PathLike, rgb, depth) -> None:
    """Write one frame in the NYU-v2 "sparse-to-dense" h5 layout, atomically (converts your own RGB-D data).

    Args:
        path: output ``.h5``.
        rgb: uint8 [H, W, 3] or [3, H, W].
        depth: float [H, W] metres (0 = invalid).
    """
    h5py = require("h5py", "write_nyu_h5")
    rgb = as_numpy(rgb, "rgb", "write_nyu_h5")
    depth = as_numpy(depth, "depth", "write_nyu_h5").astype(np.float32)
    if rgb.ndim == 3 and rgb.shape[-1] == 3 and rgb.shape[0] != 3:
        rgb = rgb.transpose(2, 0, 1)
    if rgb.ndim != 3 or rgb.shape[0] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"write_nyu_h5: rgb must be uint8 [H, W, 3] or [3, H, W], got {rgb.dtype} {rgb.shape}")
    if depth.shape != rgb.shape[1:]:
        raise ValueError(f"write_nyu_h5: depth must be [H, W] = {list(rgb.shape[1:])}, got {list(depth.shape)}")
    bio = io.BytesIO()
    with h5py.File(bio, "w") as f:
        f.create_dataset("rgb", data=np.ascontiguousarray(rgb))
        f.create_dataset("depth", data=depth)
    with atomic_write(path) as out:
        out.write(bio.getvalue())


class NYUv2H5(torch.utils.data.Dataset):
    """NYU-v2 frames in the "sparse-to-dense" h5 layout (``train/<scene>/*.h5``, ``val/official/*.h5``).

    With ``crop=True`` (the usual evaluation protocol) each 480x640 frame is halved to 240x320 (RGB and depth
    averaged over 2x2 blocks, depth over its valid pixels only) and centre-cropped to 228x304; the intrinsics follow
    exactly (:func:`resize_intrinsics` then :func:`crop_intrinsics`; NLSPN's ``cx/2 - 8`` differs by 0.25 px).

    Items are dicts as :class:`RGBDFolder`'s (``rgb``, ``depth``, ``intrinsics``, ``name``). The depth is the
    hole-filled map of the h5 files.

    Args:
        root: a folder searched recursively for ``*.h5``, or a single file.
        crop: apply the 240x320 resize + 228x304 centre crop.
        intrinsics: [3, 3] of the full-resolution frames (default :data:`NYU_INTRINSICS`).
    """

    def __init__(self, root: PathLike, *, crop: bool = True, intrinsics=None):
        root = Path(root)
        self.files = [root] if root.is_file() else sorted(root.rglob("*.h5"))
        if not self.files:
            raise FileNotFoundError(f"NYUv2H5: no .h5 files under {root}")
        self.root, self.crop = root, crop
        self.K = NYU_INTRINSICS if intrinsics is None else as_numpy(intrinsics, "intrinsics", "NYUv2H5")

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> Dict[str, object]:
        rgb, depth = read_nyu_h5(self.files[i])
        name = str(self.files[i].relative_to(self.root)) if self.root.is_dir() else self.files[i].name
        sample = _to_sample(rgb, depth, self.K, name)
        if not self.crop:
            return sample
        H, W = rgb.shape[:2]
        if H % 2 or W % 2 or H < 456 or W < 608:
            raise DataFormatError(self.files[i], f"crop=True needs an even size of at least 608x456 (W x H), "
                                                 f"got {W}x{H}")
        img = F.avg_pool2d(sample["rgb"][None], 2)[0]
        d = sample["depth"][None]
        num = F.avg_pool2d(d, 2) * 4
        cnt = F.avg_pool2d((d > 0).float(), 2) * 4
        d2 = torch.where(cnt > 0, num / cnt.clamp_min(1), torch.zeros_like(num))[0]
        h, w = H // 2, W // 2
        top, left = (h - 228) // 2, (w - 304) // 2
        K = crop_intrinsics(resize_intrinsics(self.K, 0.5), top, left)
        return {"rgb": img[:, top:top + 228, left:left + 304].contiguous(),
                "depth": d2[:, top:top + 228, left:left + 304].contiguous(),
                "intrinsics": torch.from_numpy(np.asarray(K, dtype=np.float32)), "name": name}
