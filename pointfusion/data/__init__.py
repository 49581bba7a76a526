"""``pointfusion.data``: file formats, synthetic scenes, sparse point patterns and augmentation.

Conventions (docs/data.md#conventions): camera-frame points are [N, 3] (batched: padded [B, N, 3] + ``lengths`` [B]),
x right, y down, z forward, metres; pixel centres are at integer coordinates, so a point projects to
``u = fx X/Z + cx``, ``v = fy Y/Z + cy`` and lands in pixel ``(floor(u + 0.5), floor(v + 0.5))``. Depth maps are
z (not ray length) in metres with 0 = invalid. Intrinsics are [3, 3] in pixels of the image they belong to.

File readers return numpy arrays as stored; datasets and the synthetic generator return torch tensors
(``rgb`` [3, H, W] float in [0, 1], ``depth`` [1, H, W], ``intrinsics`` [3, 3]). A corrupt or inconsistent file
raises :class:`DataFormatError` (a ``ValueError``) naming the file and the problem. pillow and h5py are optional
(``pip install pointfusion[io]``).
"""
from __future__ import annotations

from ._common import DataFormatError, mix_seed
from .augment import Augmentation, color_jitter, hflip, rotate, window_drop
from .camera import (backproject, crop_intrinsics, decompose_projection, depth_grid_intrinsics, depth_to_points,
                     make_intrinsics, pixel_index, points_to_depth, project, resample_to_camera, resize_intrinsics)
from .camera import scale_intrinsics  # noqa: F401 - deprecated alias of resize_intrinsics, kept for one release
from .collate import collate, pad_points
from .colmap import (CAMERA_MODELS, ColmapCamera, ColmapImage, ColmapModel, ColmapPoints3D, ColmapView,
                     colmap_image_points, colmap_intrinsics, qvec_to_rotmat, read_colmap_model, rotmat_to_qvec,
                     write_colmap_model)
from .formats import (DEPTH_CONVENTIONS, KITTI_DEPTH_SCALE, NYU_INTRINSICS, NYUv2H5, RGBDFolder, depth_convention,
                      read_depth, read_intrinsics, read_kitti_depth, read_nyu_h5, read_rgb, rgbd_sample,
                      write_depth_png, write_kitti_depth, write_nyu_h5, write_rgb)
from .kitti import (KITTI_CROP, KittiDepthCompletion, kitti_bottom_crop, kitti_camera,
                    read_kitti_calib, read_velodyne_bin, velodyne_to_camera)
from .ply import PlyPointCloud, read_ply, write_ply
from .scannet import ScanNetFolder, is_scannet_folder
from .points import LIDAR_PRESETS, PATTERNS, draw_points, lidar_points, sample_points, sfm_points, uniform_points
from .synthetic import SPLIT_SEED_BASE, SyntheticDataset, SyntheticScenes
from .tum import TUM_INTRINSICS, TUMRGBD, associate, is_tum_folder, read_associations, read_tum_list

__all__ = [
    "DataFormatError", "mix_seed",
    # camera / points
    "project", "backproject", "pixel_index", "depth_to_points", "points_to_depth", "crop_intrinsics",
    "resize_intrinsics", "make_intrinsics", "depth_grid_intrinsics", "resample_to_camera",
    "uniform_points", "sfm_points", "lidar_points", "sample_points", "draw_points", "PATTERNS", "LIDAR_PRESETS",
    "pad_points", "collate",
    # synthetic
    "SyntheticScenes", "SyntheticDataset", "SPLIT_SEED_BASE",
    # augmentation
    "Augmentation", "hflip", "rotate", "window_drop", "color_jitter",
    # formats
    "read_depth", "write_depth_png", "read_kitti_depth", "write_kitti_depth", "KITTI_DEPTH_SCALE", "read_rgb",
    "write_rgb", "read_nyu_h5", "write_nyu_h5", "NYU_INTRINSICS", "read_intrinsics", "RGBDFolder", "NYUv2H5",
    "read_kitti_calib", "decompose_projection", "kitti_camera", "read_velodyne_bin", "velodyne_to_camera",
    "kitti_bottom_crop", "KITTI_CROP", "KittiDepthCompletion",
    "read_colmap_model", "write_colmap_model", "colmap_image_points", "colmap_intrinsics", "qvec_to_rotmat",
    "rotmat_to_qvec", "CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapPoints3D", "ColmapModel", "ColmapView",
    "read_ply", "write_ply", "PlyPointCloud",
    "DEPTH_CONVENTIONS", "depth_convention", "rgbd_sample", "TUMRGBD", "TUM_INTRINSICS", "associate",
    "is_tum_folder", "read_associations", "read_tum_list", "ScanNetFolder", "is_scannet_folder",
]
