"""Sparse input points from a file, in the six forms ``pointfusion predict --points`` takes.

- a COLMAP model folder (``cameras.bin|txt`` in it or in ``sparse/0``): the points seen by one image;
- a KITTI velodyne scan ``.bin`` (needs the calibration file): the scan in the colour camera's frame;
- a ``.ply`` point cloud: camera-frame points;
- a ``.npy`` holding [N, 3] camera-frame points;
- a ``.npy`` holding an [H, W] depth map in metres;
- a sparse depth image ``.png``/``.pgm``/``.tif(f)`` (millimetres, or metres x 256 for KITTI, or a given scale).

A depth map is back-projected with the image's intrinsics, or, at another resolution (ARKit's 256x192 beside
1920x1440), with the depth camera's own or the image's scaled to its grid.

The messages name the command-line options of ``pointfusion predict`` (``--points``, ``--calib``,
``--intrinsics``...), as that command is what reports them; :class:`PointFileError` tells a wrong argument from
unusable data.
"""
from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Callable, Iterator, Optional, Tuple

import numpy as np
import torch

from ._common import DataFormatError, PathLike
from .camera import depth_grid_intrinsics, depth_to_points
from .colmap import colmap_image_points, read_colmap_model
from .formats import read_depth
from .kitti import kitti_camera, read_kitti_calib, read_velodyne_bin, velodyne_to_camera
from .ply import read_ply

__all__ = ["PointFileError", "load_point_file", "is_colmap_dir"]

_DEPTH_IMAGE_SUFFIXES = (".png", ".pgm", ".tif", ".tiff")


class PointFileError(ValueError):
    """A points input that cannot be used; ``usage`` is True for a wrong or missing argument, False for a file
    that is there but unusable (corrupt, inconsistent)."""

    def __init__(self, message: str, *, usage: bool):
        super().__init__(message)
        self.usage = usage


@contextlib.contextmanager
def _about(flag: str, value: PathLike) -> Iterator[None]:
    """Re-raise a file's DataFormatError as a PointFileError naming the argument and its value."""
    try:
        yield
    except DataFormatError as e:
        inner = "" if Path(e.path) == Path(str(value)) else f"{e.path}: "
        raise PointFileError(f"{flag} {value}: {inner}{e.problem}", usage=False) from e


def is_colmap_dir(p: Path) -> bool:
    """Whether ``p`` is a folder holding a COLMAP model (``cameras.bin`` or ``cameras.txt``)."""
    return p.is_dir() and any((p / f"cameras{ext}").is_file() for ext in (".bin", ".txt"))


def _colmap_points(root: Path, image_hw: Tuple[int, int], image_name: str) -> Tuple[np.ndarray, np.ndarray]:
    """The camera-frame points [N, 3] of image ``image_name`` in the COLMAP model at ``root``, and its K."""
    H, W = image_hw
    with _about("--points", root):
        model = read_colmap_model(root)
    try:
        view = colmap_image_points(model, image_name)
    except KeyError as e:
        raise PointFileError(f"--points {root}: {e.args[0]} (choose one with --colmap-image)", usage=True) from e
    if tuple(view.size) != (H, W):
        raise PointFileError(f"--points {root}: COLMAP's camera of {image_name} is {view.size[1]}x{view.size[0]} "
                             f"but --image is {W}x{H} (W x H); pass the image COLMAP reconstructed (undistorted), "
                             "or matching --intrinsics", usage=True)
    return view.points, view.intrinsics


def _velodyne_points(points: str, calib: Optional[str]) -> Tuple[np.ndarray, np.ndarray]:
    """The scan ``points`` in the rectified colour camera's frame (points in front only) and that camera's K."""
    if not calib:
        raise PointFileError(f"--points {Path(points)}: a KITTI velodyne scan needs --calib (the KITTI calibration "
                             "file with P2, R0_rect, Tr_velo_to_cam)", usage=True)
    calib_path = Path(calib)
    if not calib_path.exists():
        raise PointFileError(f"--calib {calib}: no such file or directory", usage=True)
    if calib_path.is_dir():
        raise PointFileError(f"--calib {calib}: is a folder, not a file", usage=True)
    with _about("--calib", calib):
        cal = read_kitti_calib(calib_path)
        K_calib = kitti_camera(cal, 2)[0]
    with _about("--points", points):
        scan = read_velodyne_bin(Path(points))
    with _about("--calib", calib):
        pts = velodyne_to_camera(scan, cal)
    return pts[pts[:, 2] > 0], K_calib


def _npy(path: Path, image_hw: Tuple[int, int]) -> Tuple[np.ndarray, bool]:
    """A .npy file's array and whether it is points: [N, 3] points (float32, a copy) or a depth map (as stored)."""
    H, W = image_hw
    try:
        a = np.load(path, allow_pickle=False, mmap_mode="r")
    except Exception as e:  # noqa: BLE001 - numpy raises several types for a broken file
        raise PointFileError(f"--points {path}: not a readable .npy file ({type(e).__name__}: {e})",
                             usage=False) from e
    if a.dtype.kind not in "biuf":
        raise PointFileError(f"--points {path}: must hold real numbers, got dtype {a.dtype}"
                             + (" (complex: which part is the point?)" if a.dtype.kind == "c" else ""), usage=False)
    if a.ndim == 2 and a.shape[1] == 3 and a.shape != (H, W):
        return np.array(a, dtype=np.float32), True  # a copy: the mmap is read-only
    if a.ndim == 2 and a.shape[1] in (4, 6, 7) and a.shape != (H, W):
        raise PointFileError(f"--points {path}: shape [{a.shape[0]}, {a.shape[1]}] is neither [N, 3] camera-frame "
                             f"points nor an [H, W] = [{H}, {W}] depth map; for points with extra columns "
                             "(reflectance, colour, w) save a[:, :3]", usage=False)
    return a, False


def _depth_map_points(path: Path, depth: np.ndarray, image_hw: Tuple[int, int], K: np.ndarray,
                      depth_intrinsics: Callable[[], Optional[np.ndarray]]) -> np.ndarray:
    """Camera-frame points (float32 [N, 3]) of a sparse depth map; one of another size than the image is
    back-projected with ``depth_intrinsics()`` if given, or with K scaled to its size (same aspect ratio only)."""
    H, W = image_hw
    h, w = depth.shape
    Kd = depth_intrinsics()
    if Kd is None:
        if (h, w) == (H, W):
            Kd = K
        elif abs(W / H - w / h) <= 0.02 * (W / H):
            Kd = depth_grid_intrinsics(K, (H, W), (h, w))
        else:
            raise PointFileError(f"--points {path}: sparse depth is {w}x{h} but --image is {W}x{H} (W x H), another "
                                 "aspect ratio: give the depth camera's --depth-intrinsics", usage=True)
    pts = depth_to_points(torch.from_numpy(depth), torch.from_numpy(np.asarray(Kd)).float())
    return pts.numpy().astype(np.float32)


def load_point_file(points: str, image_hw: Tuple[int, int], K: Optional[np.ndarray], *, image_name: str,
                    calib: Optional[str], kitti: bool, depth_rule: Callable[[], dict],
                    depth_intrinsics: Callable[[], Optional[np.ndarray]]) -> Tuple[np.ndarray, np.ndarray, str]:
    """Read a points input (an existing file or folder) for an image of size ``image_hw`` = (H, W).

    Arguments a format does not use are never looked at, which is why the depth options come as functions: they
    are called (and may raise their own errors) only for the formats that need them.

    Args:
        points: the path as given (messages quote it).
        image_hw: the image's (H, W), which a COLMAP camera or a depth map must match.
        K: the image's intrinsics [3, 3] float64, or None (only a COLMAP model or a KITTI scan carries its own).
        image_name: the COLMAP image whose points to take.
        calib: the KITTI calibration file of a velodyne scan, or None.
        kitti: depth PNGs store metres x 256 (KITTI) rather than millimetres, unless ``depth_rule`` gives a scale.
        depth_rule: returns ``{"depth_scale", "max_depth", "invalid"}`` for :func:`.formats.read_depth`
            (``depth_scale`` None = the default above); called for every format but COLMAP and KITTI scans.
        depth_intrinsics: returns the depth camera's [3, 3] intrinsics or None; called for depth maps only.

    Returns:
        ``(points [N, 3] float32 camera frame, K [3, 3], where K came from)``.

    Raises:
        PointFileError: a wrong or missing argument (``usage``) or an unusable file.
    """
    path = Path(points)
    H, W = image_hw
    suffix = path.suffix.lower()
    if is_colmap_dir(path) or (path.is_dir() and is_colmap_dir(path / "sparse" / "0")):
        root = path if is_colmap_dir(path) else path / "sparse" / "0"
        pts, K_colmap = _colmap_points(root, image_hw, image_name)
        return pts, (K if K is not None else K_colmap), \
            ("--intrinsics" if K is not None else f"the COLMAP camera in {root}")
    if path.is_dir():
        raise PointFileError(f"--points {path}: a folder but not a COLMAP model (no cameras.bin or cameras.txt in "
                             "it or in sparse/0)", usage=True)
    if suffix == ".bin":
        pts, K_calib = _velodyne_points(points, calib)
        return pts, (K if K is not None else K_calib), ("--intrinsics" if K is not None else f"P2 of --calib {calib}")
    if K is None:
        raise PointFileError(f"--points {path}: give --intrinsics (fx,fy,cx,cy, 9 numbers or a file); only a COLMAP "
                             "model or a KITTI scan with --calib carries its own", usage=True)
    rule = depth_rule()
    if suffix == ".ply":
        with _about("--points", points):
            return read_ply(path).points, K, "--intrinsics"
    if suffix == ".npy":
        pts, is_points = _npy(path, (H, W))
        if is_points:
            return pts, K, "--intrinsics"
        scale = 1.0  # an [H, W] depth map in metres
    elif suffix in _DEPTH_IMAGE_SUFFIXES:
        scale = rule["depth_scale"] if rule["depth_scale"] is not None else (256.0 if kitti else 1000.0)
    else:
        raise PointFileError(f"--points {path}: unknown format {suffix!r} (use .ply, .npy [N,3] points or an [H,W] "
                             "depth map in metres, a sparse depth .png, a KITTI .bin, or a COLMAP model folder)",
                             usage=True)
    with _about("--points", points):
        depth = read_depth(path, scale, max_depth=rule["max_depth"], invalid=rule["invalid"])
    return _depth_map_points(path, depth, (H, W), K, depth_intrinsics), K, "--intrinsics"
