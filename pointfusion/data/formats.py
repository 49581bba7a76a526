"""Image-like file formats: depth PNGs (KITTI /256, mm, TUM /5000), RGB images, NYU-v2 h5, intrinsics files,
and two datasets over them: a generic RGB-D folder and the NYU-v2 "sparse-to-dense" h5 tree.

File readers return numpy arrays as stored (RGB uint8 [H, W, 3]; depth float32 [H, W] in metres, 0 = invalid;
intrinsics float64 [3, 3]). Datasets return torch tensors in the library's layout: ``rgb`` [3, H, W] float32 in
[0, 1], ``depth`` [1, H, W] float32 metres (0 = invalid), ``intrinsics`` [3, 3] float32 (pixel centres at integer
coordinates, docs/data.md#conventions).

pillow (images) and h5py (NYU) are optional: ``pip install pointfusion[io]``.

The code lives in one module per kind of file, all re-exported here (import from here or from
:mod:`pointfusion.data`): :mod:`.images` (depth and colour images, sensor depth conventions),
:mod:`.intrinsics_files` (intrinsics files), :mod:`.rgbd` (frames from colour + depth files, :class:`RGBDFolder`)
and :mod:`.nyu` (NYU-v2 h5 files and :class:`NYUv2H5`).
"""
from __future__ import annotations

from .images import (DEPTH_CONVENTIONS, IMAGE_EXTENSIONS, KITTI_DEPTH_SCALE, depth_convention, read_depth,
                     read_kitti_depth, read_rgb, write_depth_png, write_kitti_depth, write_rgb)
from .intrinsics_files import _intrinsics_value, read_intrinsics  # noqa: F401 - _intrinsics_value: tum.py
from .nyu import NYU_INTRINSICS, NYUv2H5, read_nyu_h5, write_nyu_h5
from .rgbd import RGBDFolder, read_pair_sample, rgbd_sample  # noqa: F401 - read_pair_sample: tum.py, scannet.py

__all__ = [
    "KITTI_DEPTH_SCALE", "read_depth", "write_depth_png", "read_kitti_depth", "write_kitti_depth", "read_rgb",
    "write_rgb", "read_nyu_h5", "write_nyu_h5", "read_intrinsics", "RGBDFolder", "NYUv2H5", "NYU_INTRINSICS",
    "IMAGE_EXTENSIONS", "DEPTH_CONVENTIONS", "depth_convention", "rgbd_sample",
]
