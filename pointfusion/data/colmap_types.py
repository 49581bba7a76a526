"""COLMAP model types: the camera model table, the dataclasses of a sparse model (:class:`ColmapCamera`,
:class:`ColmapImage`, :class:`ColmapPoints3D`, :class:`ColmapModel`, :class:`ColmapView`) and the quaternion
conversions. Conventions: :mod:`pointfusion.data.colmap`, which re-exports all of it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Tuple

import numpy as np

__all__ = ["CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapPoints3D", "ColmapModel", "ColmapView",
           "qvec_to_rotmat", "rotmat_to_qvec"]

# id -> (name, number of parameters), COLMAP src/colmap/sensor/models.h
CAMERA_MODELS: Dict[int, Tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5), 4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5), 8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12), 11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
_MODEL_IDS = {name: (mid, n) for mid, (name, n) in CAMERA_MODELS.items()}
# Models that are a pinhole when their distortion coefficients (params[first:]) are all zero.
_ZERO_DISTORTION_OK = {"SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 4, "FOV": 4}


@dataclass
class ColmapCamera:
    """One COLMAP camera. ``params`` float64 in COLMAP's order and pixel convention (first pixel centre 0.5)."""

    id: int
    model: str
    width: int
    height: int
    params: np.ndarray


@dataclass
class ColmapImage:
    """One registered image: world->camera pose and its 2D observations (COLMAP pixel convention).

    Attributes:
        qvec: float64 [4] (qw, qx, qy, qz). tvec: float64 [3].
        xys: float64 [M, 2] observation coordinates. point3D_ids: int64 [M], -1 = not triangulated.
    """

    id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point3D_ids: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))

    def rotation(self) -> np.ndarray:
        """World->camera rotation float64 [3, 3]."""
        return qvec_to_rotmat(self.qvec)


@dataclass
class ColmapPoints3D:
    """All 3D points, as arrays (ids are not contiguous: the largest id is not the count).

    Attributes:
        ids: int64 [P]. xyz: float64 [P, 3] world frame. rgb: uint8 [P, 3]. error: float64 [P] mean reprojection
        error (pixels). tracks: list of P int64 [L, 2] arrays of (image_id, point2D_idx).
    """

    ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    tracks: List[np.ndarray]

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def rows(self, ids: np.ndarray) -> np.ndarray:
        """Row indices int64 of the given point ids; -1 where an id is absent."""
        ids = np.asarray(ids, dtype=np.int64)
        if len(self) == 0:
            return np.full(ids.shape, -1, np.int64)
        order = np.argsort(self.ids, kind="stable")
        sorted_ids = self.ids[order]
        pos = np.clip(np.searchsorted(sorted_ids, ids), 0, len(self) - 1)
        return np.where(sorted_ids[pos] == ids, order[pos], -1)


@dataclass
class ColmapModel:
    """A sparse model: cameras and images by id, and the 3D points."""

    cameras: Dict[int, ColmapCamera]
    images: Dict[int, ColmapImage]
    points3D: ColmapPoints3D

    def image_by_name(self, name: str) -> ColmapImage:
        """The image whose ``name`` (path relative to the image folder) is ``name``."""
        for im in self.images.values():
            if im.name == name:
                return im
        raise KeyError(f"ColmapModel: no image named {name!r} (has e.g. "
                       f"{[im.name for im in list(self.images.values())[:3]]})")


@dataclass
class ColmapView:
    """What one image sees, in the project's conventions.

    Attributes:
        points: float32 [N, 3] camera-frame points (metres if the model is metric; COLMAP's scale otherwise).
        uv: float32 [N, 2] their observed pixel coordinates (pixel centres at integers).
        point3D_ids: int64 [N]. error: float32 [N] reprojection error (pixels). rgb: uint8 [N, 3].
        intrinsics: float64 [3, 3] (``cx, cy`` shifted by -0.5). size: (H, W). name: image file name.
    """

    points: np.ndarray
    uv: np.ndarray
    point3D_ids: np.ndarray
    error: np.ndarray
    rgb: np.ndarray
    intrinsics: np.ndarray
    size: Tuple[int, int]
    name: str



# ---- rotations ----------------------------------------------------------------------------------------------
def qvec_to_rotmat(qvec) -> np.ndarray:
    """Hamilton quaternion (qw, qx, qy, qz), normalised first, to a rotation matrix float64 [3, 3]."""
    q = np.asarray(qvec, dtype=np.float64)
    n = np.linalg.norm(q)
    if not (q.shape == (4,) and np.isfinite(n) and n > 0):
        raise ValueError(f"qvec_to_rotmat: qvec must be 4 finite numbers, not all zero; got {q.tolist()}")
    w, x, y, z = q / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotmat_to_qvec(R) -> np.ndarray:
    """Rotation matrix [3, 3] to a unit Hamilton quaternion (qw, qx, qy, qz) with qw >= 0."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    # Shepperd's method: divide by the largest of the four candidate magnitudes, so no step loses precision.
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = np.sqrt(1.0 + tr) / 2
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i, j, m = (k - 1, k % 3, (k + 1) % 3)
        v = np.sqrt(1.0 + R[i, i] - R[j, j] - R[m, m]) / 2
        q = np.zeros(4)
        q[0] = (R[m, j] - R[j, m]) / (4 * v)
        q[1 + i], q[1 + j], q[1 + m] = v, (R[j, i] + R[i, j]) / (4 * v), (R[m, i] + R[i, m]) / (4 * v)
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q
