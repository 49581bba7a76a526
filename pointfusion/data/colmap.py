"""COLMAP sparse models (``cameras``, ``images``, ``points3D``; text and binary) to per-image camera-frame points.

Conventions (COLMAP ``doc/format.rst``): poses are world -> camera, ``x_cam = R(q) x_world + t`` with a Hamilton
quaternion ``q = (qw, qx, qy, qz)``; camera axes x right, y down, z forward (the project's, docs/data.md#conventions).
COLMAP puts the centre of the top-left pixel at (0.5, 0.5), the project at (0, 0); :func:`colmap_intrinsics` and
:func:`colmap_image_points` convert (``cx_ours = cx_colmap - 0.5``, observations ``x_ours = x_colmap - 0.5``), so
that a point observed in COLMAP pixel ``(floor(x), floor(y))`` projects to that same pixel with the project's
rounding ``floor(u + 0.5)``.

Camera models: ``SIMPLE_PINHOLE`` and ``PINHOLE`` are used as they are. A distortion model (``SIMPLE_RADIAL``,
``RADIAL``, ``OPENCV``, ``FULL_OPENCV``, ``FOV``) is accepted only when all its distortion coefficients are exactly
zero; otherwise, and for every fisheye model, :func:`colmap_image_points` refuses with a message naming the model:
run ``colmap image_undistorter``, which writes undistorted images and a ``PINHOLE`` model, and use that. (The 3D
points themselves need no undistortion, but the *images* do: a pinhole projection of the points would not land on
the distorted image's content.)

The code: :mod:`.colmap_types` (camera models, dataclasses, quaternions), :mod:`.colmap_binary` and
:mod:`.colmap_text` (the two file formats, read and written); this module assembles and validates a model and
extracts per-image points. Everything public is importable from here and from :mod:`pointfusion.data`.
"""
from __future__ import annotations

import numbers
import struct
from pathlib import Path
from typing import List, Optional, Union

import numpy as np

from ._common import DataFormatError, PathLike
from .colmap_binary import _read_cameras_bin, _read_images_bin, _read_points3D_bin, _write_bin
from .colmap_text import _read_cameras_txt, _read_images_txt, _read_points3D_txt, _write_txt
from .colmap_types import (_ZERO_DISTORTION_OK, CAMERA_MODELS, ColmapCamera, ColmapImage, ColmapModel,
                           ColmapPoints3D, ColmapView, qvec_to_rotmat, rotmat_to_qvec)

__all__ = ["CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapPoints3D", "ColmapModel", "ColmapView",
           "read_colmap_model", "write_colmap_model", "colmap_intrinsics", "colmap_image_points", "qvec_to_rotmat",
           "rotmat_to_qvec"]


# ---- model ------------------------------------------------------------------------------------------------
_FILES = ("cameras", "images", "points3D")


def _guarded(reader, path: Path):
    """``reader(path)``, with the numeric errors a corrupt file can still cause (an id beyond int64, a value numpy
    cannot hold) reported as :class:`DataFormatError` naming the file."""
    try:
        return reader(path)
    except DataFormatError:
        raise
    except (OverflowError, ValueError, struct.error, IndexError) as e:
        raise DataFormatError(path, f"corrupt file ({type(e).__name__}: {e})") from e


def read_colmap_model(path: PathLike, *, validate: bool = True) -> ColmapModel:
    """Read a COLMAP sparse model folder (``cameras``, ``images``, ``points3D`` as ``.bin`` or ``.txt``).

    If both complete sets exist, the binary one is used (as COLMAP does). Other files (``rigs``, ``frames``,
    ``project.ini``) are ignored.

    Args:
        path: the model folder (e.g. ``sparse/0``).
        validate: check cross-references (every image's camera exists, every observed point3D id exists, every
            track's image exists); an inconsistency raises :class:`DataFormatError` naming the file.

    Returns:
        :class:`ColmapModel`.

    Raises:
        FileNotFoundError: neither a complete binary nor a complete text set is there.
        DataFormatError: a truncated or corrupt file, a header count that does not match the content, an
            unknown camera model, a wrong number of camera parameters, or (``validate``) a dangling reference.
    """
    root = Path(path)
    for ext, readers in ((".bin", (_read_cameras_bin, _read_images_bin, _read_points3D_bin)),
                         (".txt", (_read_cameras_txt, _read_images_txt, _read_points3D_txt))):
        files = [root / (f + ext) for f in _FILES]
        if all(f.is_file() for f in files):
            cams, ims, pts = (_guarded(rd, f) for rd, f in zip(readers, files))
            model = ColmapModel(cams, ims, pts)
            if validate:
                _validate(model, files)
            return model
    present = sorted(p.name for p in root.iterdir()) if root.is_dir() else []
    raise FileNotFoundError(f"read_colmap_model: {root} holds no complete COLMAP model (cameras, images, points3D "
                            f"as .bin or .txt); found {present}")


def _validate(model: ColmapModel, files: List[Path]) -> None:
    cam_file, im_file, pt_file = files
    for im in model.images.values():
        if im.camera_id not in model.cameras:
            raise DataFormatError(im_file, f"image {im.id} ({im.name}) refers to camera {im.camera_id}, which "
                                           f"{cam_file.name} does not have (cameras: {sorted(model.cameras)[:10]})")
        obs = im.point3D_ids[im.point3D_ids >= 0]
        missing = obs[~np.isin(obs, model.points3D.ids)].tolist()
        if missing:
            raise DataFormatError(im_file, f"image {im.id} ({im.name}) observes point(s) {missing[:5]} that "
                                           f"{pt_file.name} does not have")
    for pid, track in zip(model.points3D.ids.tolist(), model.points3D.tracks):
        for image_id, idx in track.tolist():
            im = model.images.get(image_id)
            if im is None:
                raise DataFormatError(pt_file, f"point {pid}'s track refers to image {image_id}, which "
                                               f"{im_file.name} does not have")
            if not 0 <= idx < len(im.point3D_ids):
                raise DataFormatError(pt_file, f"point {pid}'s track refers to 2D point {idx} of image {image_id}, "
                                               f"which has {len(im.point3D_ids)}")


def write_colmap_model(path: PathLike, model: ColmapModel, *, binary: bool = False) -> None:
    """Write a model as COLMAP's text (default) or binary files, each atomically. ``path`` must exist."""
    root = Path(path)
    if binary:
        _write_bin(root, model)
    else:
        _write_txt(root, model)



# ---- per-image points ---------------------------------------------------------------------------------------
def colmap_intrinsics(camera: ColmapCamera) -> np.ndarray:
    """Pinhole ``K`` float64 [3, 3] of a camera, in the project's pixel convention (``c - 0.5``).

    Raises:
        ValueError: the model has non-zero distortion or is a fisheye model (see the module docstring).
    """
    p = np.asarray(camera.params, dtype=np.float64)
    model = camera.model
    first = _ZERO_DISTORTION_OK.get(model)
    if model in ("SIMPLE_PINHOLE",) or (first == 3 and not np.any(p[3:])):
        f, cx, cy = p[:3]
        fx = fy = f
    elif model == "PINHOLE" or (first == 4 and not np.any(p[4:])):
        fx, fy, cx, cy = p[:4]
    else:
        why = "a fisheye model" if "FISHEYE" in model else f"distortion coefficients {p[first or 0:].tolist()}"
        raise ValueError(f"colmap_intrinsics: camera {camera.id} uses model {model} ({why}); pointfusion needs a "
                         "pinhole camera. Undistort first: colmap image_undistorter --image_path IMAGES "
                         "--input_path SPARSE --output_path OUT (writes undistorted images and a PINHOLE model)")
    return np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])


def colmap_image_points(model: ColmapModel, image: Union[int, str, ColmapImage], *,
                        max_error: Optional[float] = None, min_track_length: int = 0) -> ColmapView:
    """The 3D points observed by one image, in its camera frame, with its converted intrinsics.

    Args:
        model: from :func:`read_colmap_model`.
        image: image id, image name, or a :class:`ColmapImage` of ``model``.
        max_error: keep points whose reprojection error (pixels) is at most this (COLMAP-style filtering).
        min_track_length: keep points seen by at least this many images.

    Returns:
        :class:`ColmapView`: points float32 [N, 3] (x right, y down, z forward), their observed pixel
        coordinates in the project's convention, the [3, 3] intrinsics (``c - 0.5``) and the image size. Each
        point appears once even if observed twice; points behind the camera (z <= 0) are dropped.
    """
    if isinstance(image, ColmapImage):
        im = image
    elif isinstance(image, numbers.Integral):
        im = model.images.get(int(image))
    else:
        im = model.image_by_name(image)
    if im is None:
        raise KeyError(f"colmap_image_points: no image with id {image} (ids: {sorted(model.images)[:10]})")
    if im.camera_id not in model.cameras:
        raise KeyError(f"colmap_image_points: image {im.id} ({im.name}) refers to camera {im.camera_id}, which "
                       "the model does not have")
    cam = model.cameras[im.camera_id]
    K = colmap_intrinsics(cam)
    obs = np.nonzero(im.point3D_ids >= 0)[0]
    pids = im.point3D_ids[obs]
    pids, first = np.unique(pids, return_index=True)
    obs = obs[first]
    rows = model.points3D.rows(pids)
    if np.any(rows < 0):
        raise KeyError(f"colmap_image_points: image {im.id} ({im.name}) observes point(s) "
                       f"{pids[rows < 0][:5].tolist()} that the model does not have")
    P = model.points3D
    keep = np.ones(len(rows), bool)
    if max_error is not None:
        keep &= P.error[rows] <= max_error
    if min_track_length > 0:
        keep &= np.array([len(P.tracks[r]) for r in rows], dtype=np.int64) >= min_track_length
    R = im.rotation()
    cam_pts = P.xyz[rows] @ R.T + im.tvec
    keep &= cam_pts[:, 2] > 0
    rows, obs = rows[keep], obs[keep]
    return ColmapView(points=cam_pts[keep].astype(np.float32), uv=(im.xys[obs] - 0.5).astype(np.float32),
                      point3D_ids=P.ids[rows].copy(), error=P.error[rows].astype(np.float32),
                      rgb=P.rgb[rows].copy(), intrinsics=K, size=(cam.height, cam.width), name=im.name)
