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
"""
from __future__ import annotations

import io
import numbers
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from ._common import DataFormatError, PathLike, atomic_write

__all__ = ["CAMERA_MODELS", "ColmapCamera", "ColmapImage", "ColmapPoints3D", "ColmapModel", "ColmapView",
           "read_colmap_model", "write_colmap_model", "colmap_intrinsics", "colmap_image_points", "qvec_to_rotmat",
           "rotmat_to_qvec"]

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
        i, j, l = (k - 1, k % 3, (k + 1) % 3)
        v = np.sqrt(1.0 + R[i, i] - R[j, j] - R[l, l]) / 2
        q = np.zeros(4)
        q[0] = (R[l, j] - R[j, l]) / (4 * v)
        q[1 + i], q[1 + j], q[1 + l] = v, (R[j, i] + R[i, j]) / (4 * v), (R[l, i] + R[i, l]) / (4 * v)
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


# ---- binary reading -----------------------------------------------------------------------------------------
_POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<i8")])  # one images.bin observation, 24 bytes


class _Bin:
    """Little-endian reader over a file's bytes that reports truncation with the file name and offset."""

    def __init__(self, path: Path):
        self.path, self.buf, self.pos = path, path.read_bytes(), 0

    def take(self, n: int, what: str) -> bytes:
        if self.pos + n > len(self.buf):
            raise DataFormatError(self.path, f"truncated: {what} needs {n} bytes at offset {self.pos}, only "
                                             f"{len(self.buf) - self.pos} left (file is {len(self.buf)} bytes)")
        b = self.buf[self.pos:self.pos + n]
        self.pos += n
        return b

    def unpack(self, fmt: str, what: str):
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt), what))

    def array(self, dtype, count: int, what: str) -> np.ndarray:
        dt = np.dtype(dtype)
        if count < 0 or count * dt.itemsize > len(self.buf):
            raise DataFormatError(self.path, f"{what}: count {count} is impossible for a {len(self.buf)}-byte file")
        return np.frombuffer(self.take(count * dt.itemsize, what), dtype=dt).copy()

    def cstring(self, what: str) -> str:
        end = self.buf.find(b"\0", self.pos)
        if end < 0:
            raise DataFormatError(self.path, f"truncated: {what} (a NUL-terminated name) at offset {self.pos} "
                                             "never ends")
        s = self.buf[self.pos:end].decode("utf-8", errors="replace")
        self.pos = end + 1
        return s

    def count(self, what: str) -> int:
        (n,) = self.unpack("Q", f"the number of {what}")
        return n

    def done(self, n: int, what: str) -> None:
        if self.pos != len(self.buf):
            raise DataFormatError(self.path, f"{len(self.buf) - self.pos} unexpected bytes after the {n} {what} "
                                             "the header announces (count mismatch or corrupt file)")


def _read_cameras_bin(path: Path) -> Dict[int, ColmapCamera]:
    r = _Bin(path)
    n = r.count("cameras")
    cams = {}
    for i in range(n):
        cid, mid, w, h = r.unpack("iiQQ", f"camera {i} header")
        if mid not in CAMERA_MODELS:
            raise DataFormatError(path, f"camera {cid}: unknown model id {mid} (known: 0..{max(CAMERA_MODELS)})")
        name, k = CAMERA_MODELS[mid]
        cams[cid] = ColmapCamera(cid, name, int(w), int(h), r.array("<f8", k, f"camera {cid} params"))
    r.done(n, "cameras")
    return cams


def _read_images_bin(path: Path) -> Dict[int, ColmapImage]:
    r = _Bin(path)
    n = r.count("images")
    ims = {}
    for i in range(n):
        vals = r.unpack("i7di", f"image {i} header")
        iid, q, t, cid = vals[0], np.array(vals[1:5]), np.array(vals[5:8]), vals[8]
        name = r.cstring(f"image {iid} name")
        (m,) = r.unpack("Q", f"image {iid} number of 2D points")
        raw = r.array(_POINT2D, m, f"image {iid} 2D points")
        ims[iid] = ColmapImage(iid, q, t, cid, name, np.stack([raw["x"], raw["y"]], 1).astype(np.float64),
                               raw["id"].astype(np.int64))
    r.done(n, "images")
    return ims


def _read_points3D_bin(path: Path) -> ColmapPoints3D:
    r = _Bin(path)
    n = r.count("points")
    if n * 43 > len(r.buf):
        raise DataFormatError(path, f"header announces {n} points, impossible for a {len(r.buf)}-byte file")
    ids, xyz, rgb, err, tracks = np.zeros(n, np.int64), np.zeros((n, 3)), np.zeros((n, 3), np.uint8), \
        np.zeros(n), []
    for i in range(n):
        vals = r.unpack("Q3d3Bd", f"point {i}")
        ids[i], xyz[i], rgb[i], err[i] = vals[0], vals[1:4], vals[4:7], vals[7]
        (L,) = r.unpack("Q", f"point {vals[0]} track length")
        tracks.append(r.array("<i4", 2 * L, f"point {vals[0]} track").reshape(L, 2).astype(np.int64))
    r.done(n, "points")
    return ColmapPoints3D(ids, xyz, rgb, err, tracks)


# ---- text reading -------------------------------------------------------------------------------------------
def _text_lines(path: Path) -> Tuple[List[Tuple[int, str]], Optional[int]]:
    """Non-comment lines with their numbers, and the count announced by a '# Number of ...: N' comment."""
    lines, announced = [], None
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, f"not a text file ({e}); COLMAP's binary models are named *.bin") from e
    for no, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            m = re.match(r"#\s*Number of \w+:\s*(\d+)", line)
            if m:
                announced = int(m.group(1))
            continue
        lines.append((no, line.strip()))
    return lines, announced


def _parse(path: Path, no: int, tokens: List[str], types, what: str):
    try:
        return [t(x) for t, x in zip(types, tokens)]
    except ValueError as e:
        raise DataFormatError(path, f"line {no}: bad {what} ({e})") from e


def _check_announced(path: Path, announced: Optional[int], got: int, what: str) -> None:
    if announced is not None and announced != got:
        raise DataFormatError(path, f"header says {announced} {what} but the file holds {got} (truncated?)")


def _read_cameras_txt(path: Path) -> Dict[int, ColmapCamera]:
    lines, announced = _text_lines(path)
    cams = {}
    for no, line in lines:
        if not line:
            continue
        tok = line.split()
        if len(tok) < 4:
            raise DataFormatError(path, f"line {no}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {line!r}")
        cid, model, w, h = _parse(path, no, tok[:4], (int, str, int, int), "camera")
        if model not in _MODEL_IDS:
            raise DataFormatError(path, f"line {no}: camera {cid}: unknown model {model!r}")
        k = _MODEL_IDS[model][1]
        if len(tok) - 4 != k:
            raise DataFormatError(path, f"line {no}: camera {cid} model {model} needs {k} parameters, "
                                        f"got {len(tok) - 4}")
        cams[cid] = ColmapCamera(cid, model, w, h, np.array(_parse(path, no, tok[4:], [float] * k, "parameters")))
    _check_announced(path, announced, len(cams), "cameras")
    return cams


def _read_images_txt(path: Path) -> Dict[int, ColmapImage]:
    lines, announced = _text_lines(path)
    ims, i = {}, 0
    while i < len(lines):
        no, line = lines[i]
        if not line:  # blank lines between records; an image's own (possibly empty) 2D line follows its header
            i += 1
            continue
        tok = line.split()
        if len(tok) < 10:
            raise DataFormatError(path, f"line {no}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', "
                                        f"got {line[:80]!r}")
        vals = _parse(path, no, tok[:9], [int] + [float] * 7 + [int], "image header")
        name = line.split(None, 9)[9]
        pts = lines[i + 1][1].split() if i + 1 < len(lines) else []
        if len(pts) % 3:
            raise DataFormatError(path, f"line {no + 1}: image {vals[0]}: POINTS2D must be triples "
                                        f"(X Y POINT3D_ID), got {len(pts)} numbers")
        arr = np.array(_parse(path, no + 1, pts, [float] * len(pts), "POINTS2D"), dtype=np.float64).reshape(-1, 3)
        ims[vals[0]] = ColmapImage(vals[0], np.array(vals[1:5]), np.array(vals[5:8]), vals[8], name,
                                   arr[:, :2].copy(), arr[:, 2].astype(np.int64))
        i += 2
    _check_announced(path, announced, len(ims), "images")
    return ims


def _read_points3D_txt(path: Path) -> ColmapPoints3D:
    lines, announced = _text_lines(path)
    ids, xyz, rgb, err, tracks = [], [], [], [], []
    for no, line in lines:
        if not line:
            continue
        tok = line.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise DataFormatError(path, f"line {no}: expected 'POINT3D_ID X Y Z R G B ERROR (IMAGE_ID "
                                        f"POINT2D_IDX)...', got {len(tok)} fields")
        v = _parse(path, no, tok[:8], [int, float, float, float, int, int, int, float], "point")
        ids.append(v[0]), xyz.append(v[1:4]), rgb.append(v[4:7]), err.append(v[7])
        tracks.append(np.array(_parse(path, no, tok[8:], [int] * (len(tok) - 8), "track"),
                               dtype=np.int64).reshape(-1, 2))
    _check_announced(path, announced, len(ids), "points")
    return ColmapPoints3D(np.array(ids, np.int64), np.array(xyz, np.float64).reshape(-1, 3),
                          np.array(rgb, np.uint8).reshape(-1, 3), np.array(err, np.float64), tracks)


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


def _write_txt(root: Path, m: ColmapModel) -> None:
    s = io.StringIO()
    s.write("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
            f"# Number of cameras: {len(m.cameras)}\n")
    for c in m.cameras.values():
        s.write(" ".join([str(c.id), c.model, str(c.width), str(c.height)] + [repr(float(p)) for p in c.params]))
        s.write("\n")
    _write_text_file(root / "cameras.txt", s.getvalue())
    s = io.StringIO()
    nobs = sum(len(im.point3D_ids) for im in m.images.values())
    s.write("# Image list with two lines of data per image:\n"
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
            f"# Number of images: {len(m.images)}, mean observations per image: {nobs / max(len(m.images), 1)}\n")
    for im in m.images.values():
        s.write(" ".join([str(im.id)] + [repr(float(x)) for x in (*im.qvec, *im.tvec)] + [str(im.camera_id),
                                                                                        im.name]) + "\n")
        s.write(" ".join(f"{float(x)!r} {float(y)!r} {int(p)}" for (x, y), p in zip(im.xys, im.point3D_ids)) + "\n")
    _write_text_file(root / "images.txt", s.getvalue())
    s = io.StringIO()
    P = m.points3D
    s.write("# 3D point list with one line of data per point:\n"
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
            f"# Number of points: {len(P)}, mean track length: "
            f"{sum(len(t) for t in P.tracks) / max(len(P), 1)}\n")
    for i in range(len(P)):
        fields = [str(int(P.ids[i]))] + [repr(float(v)) for v in P.xyz[i]] + [str(int(v)) for v in P.rgb[i]]
        fields += [repr(float(P.error[i]))] + [str(int(v)) for v in P.tracks[i].reshape(-1)]
        s.write(" ".join(fields) + "\n")
    _write_text_file(root / "points3D.txt", s.getvalue())


def _write_text_file(path: Path, text: str) -> None:
    with atomic_write(path, "w") as f:
        f.write(text)


def _write_bin(root: Path, m: ColmapModel) -> None:
    b = io.BytesIO()
    b.write(struct.pack("<Q", len(m.cameras)))
    for c in m.cameras.values():
        b.write(struct.pack("<iiQQ", c.id, _MODEL_IDS[c.model][0], c.width, c.height))
        b.write(np.asarray(c.params, "<f8").tobytes())
    _write_bytes(root / "cameras.bin", b.getvalue())
    b = io.BytesIO()
    b.write(struct.pack("<Q", len(m.images)))
    for im in m.images.values():
        b.write(struct.pack("<i7di", im.id, *map(float, im.qvec), *map(float, im.tvec), im.camera_id))
        b.write(im.name.encode("utf-8") + b"\0")
        b.write(struct.pack("<Q", len(im.point3D_ids)))
        rec = np.zeros(len(im.point3D_ids), dtype=_POINT2D)
        rec["x"], rec["y"], rec["id"] = im.xys[:, 0], im.xys[:, 1], im.point3D_ids
        b.write(rec.tobytes())
    _write_bytes(root / "images.bin", b.getvalue())
    b = io.BytesIO()
    P = m.points3D
    b.write(struct.pack("<Q", len(P)))
    for i in range(len(P)):
        b.write(struct.pack("<Q3d3Bd", int(P.ids[i]), *map(float, P.xyz[i]), *map(int, P.rgb[i]), float(P.error[i])))
        b.write(struct.pack("<Q", len(P.tracks[i])))
        b.write(np.asarray(P.tracks[i], "<i4").tobytes())
    _write_bytes(root / "points3D.bin", b.getvalue())


def _write_bytes(path: Path, data: bytes) -> None:
    with atomic_write(path) as f:
        f.write(data)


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
