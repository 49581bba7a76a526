"""Image-like file formats: depth PNGs (KITTI /256, mm, TUM /5000), RGB images, NYU-v2 h5, intrinsics files,
and two datasets over them: a generic RGB-D folder and the NYU-v2 "sparse-to-dense" h5 tree.

File readers return numpy arrays as stored (RGB uint8 [H, W, 3]; depth float32 [H, W] in metres, 0 = invalid;
intrinsics float64 [3, 3]). Datasets return torch tensors in the library's layout: ``rgb`` [3, H, W] float32 in
[0, 1], ``depth`` [1, H, W] float32 metres (0 = invalid), ``intrinsics`` [3, 3] float32 (pixel centres at integer
coordinates, docs/data.md#conventions).

pillow (images) and h5py (NYU) are optional: ``pip install pointfusion[io]``.
"""
from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from ._common import DataFormatError, PathLike, as_numpy, atomic_write, check_real_dtype, require
from .camera import (crop_intrinsics, decompose_projection, depth_grid_intrinsics, resample_to_camera,
                     scale_intrinsics)

__all__ = [
    "KITTI_DEPTH_SCALE", "read_depth", "write_depth_png", "read_kitti_depth", "write_kitti_depth", "read_rgb",
    "write_rgb", "read_nyu_h5", "write_nyu_h5", "read_intrinsics", "RGBDFolder", "NYUv2H5", "NYU_INTRINSICS",
    "IMAGE_EXTENSIONS", "DEPTH_CONVENTIONS", "depth_convention", "rgbd_sample",
]

KITTI_DEPTH_SCALE = 256.0
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")
# NYU-v2 RGB camera, 640x480 (toolbox camera_params.m), as used by sparse-to-dense and NLSPN. The toolbox's
# MATLAB code indexes pixels from 1, so the principal point may be one pixel off in the integer-centre convention;
# the field uses these values unchanged and so do we.
NYU_INTRINSICS = np.array([[5.1885790117450188e+02, 0.0, 3.2558244941119034e+02],
                           [0.0, 5.1946961112127485e+02, 2.5373616633400465e+02],
                           [0.0, 0.0, 1.0]])


# ---- images ---------------------------------------------------------------------------------------------------
def _open_image(path: PathLike, func: str):
    Image = require("PIL.Image", func)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{func}: no such file: {path}")
    try:
        im = Image.open(path)
        im.load()  # decode now: a truncated file fails here, not later
    except Exception as e:  # noqa: BLE001 - PIL raises many types for broken files
        raise DataFormatError(path, f"not a readable image ({type(e).__name__}: {e})") from e
    return im


DEPTH_CONVENTIONS: Dict[str, Dict[str, object]] = {
    # name: stored units per metre, stored values meaning "no measurement" besides 0, default --max-depth (m)
    "kinect": {"scale": 1000.0, "invalid": (65535,), "max_depth": None,
               "note": "Kinect v1/v2 (OpenNI, libfreenect2, Azure Kinect SDK), 16-bit mm"},
    "7scenes": {"scale": 1000.0, "invalid": (65535,), "max_depth": None,
                "note": "Microsoft 7-Scenes: Kinect v1 mm, 65535 = no measurement; depth not registered to colour"},
    "tum": {"scale": 5000.0, "invalid": (65535,), "max_depth": None,
            "note": "TUM RGB-D (Kinect v1): value / 5000 m, registered to colour; readings to ~10.5 m occur"},
    "scannet": {"scale": 1000.0, "invalid": (65535,), "max_depth": None,
                "note": "ScanNet (Structure sensor): 640x480 mm beside 1296x968 colour"},
    "realsense": {"scale": 1000.0, "invalid": (65535,), "max_depth": None,
                  "note": "Intel RealSense D4xx at its default depth unit 0.001 m"},
    "arkit": {"scale": 1000.0, "invalid": (65535,), "max_depth": 5.0,
              "note": "iPhone/iPad LiDAR (ARKit sceneDepth) exported as 16-bit mm, 256x192 beside the image"},
    "kitti": {"scale": 256.0, "invalid": (65535,), "max_depth": None,
              "note": "KITTI depth completion: value / 256 m (velodyne_raw, groundtruth)"},
}
"""Per-sensor defaults of :func:`read_depth` (``--sensor NAME`` on the command line). 0 is always invalid; a
stored 65535 (the largest 16-bit value: Kinect's and 7-Scenes' "no measurement" code, a saturated reading
elsewhere) is invalid unless ``invalid=()``; depths beyond ``max_depth`` are invalid (None: no limit)."""


def depth_convention(name: str) -> Dict[str, object]:
    """The :data:`DEPTH_CONVENTIONS` entry of a sensor name (case-insensitive; ``7-scenes`` = ``7scenes``)."""
    key = name.lower().replace("-", "").replace("_", "")
    if key not in DEPTH_CONVENTIONS:
        raise ValueError(f"unknown sensor {name!r}; known: {', '.join(DEPTH_CONVENTIONS)}")
    return DEPTH_CONVENTIONS[key]


def read_depth(path: PathLike, scale: float, *, max_depth: Optional[float] = None,
               invalid: Sequence[int] = (65535,)) -> np.ndarray:
    """Read a depth map stored as integers (16-bit PNG/PGM/TIFF) or floats (``.npy``, 32-bit float TIFF).

    Invalid pixels (returned as 0): a stored 0, a stored value listed in ``invalid`` (integer files only; by
    default 65535, Kinect's and 7-Scenes' "no measurement" code), a non-finite or negative value, and a depth
    beyond ``max_depth`` metres. Per-sensor values: :data:`DEPTH_CONVENTIONS`.

    Args:
        path: ``.png`` / ``.pgm`` (16-bit; PGM is big-endian, pillow handles it), ``.tif`` or ``.npy`` (metres if
            ``scale`` is 1).
        scale: stored units per metre: 256 for KITTI, 1000 for millimetres (RealSense, Kinect, ScanNet), 5000
            for TUM.
        max_depth: metres; deeper pixels become 0 (None: no limit).
        invalid: stored integer values that mean "no measurement" besides 0 (``()`` for none).

    Returns:
        float32 [H, W] depth in metres, 0 = invalid.

    Raises:
        DataFormatError: unreadable file, a colour image, an 8-bit image (a depth map saved with 8 bits has
            lost its range - the classic ``cv2.imwrite`` mistake), an array that is not [H, W] real numbers.
    """
    if not (scale > 0) or not np.isfinite(scale):
        raise ValueError(f"read_depth: scale must be > 0 (stored units per metre), got {scale}")
    if max_depth is not None and not (max_depth > 0):
        raise ValueError(f"read_depth: max_depth must be > 0 metres (or None), got {max_depth}")
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001
            raise DataFormatError(path, f"not a readable .npy file ({type(e).__name__}: {e})") from e
        check_real_dtype(raw, path, "a depth array")
        if raw.ndim == 3 and 1 in (raw.shape[0], raw.shape[-1]):
            raw = raw.squeeze(0 if raw.shape[0] == 1 else -1)
        if raw.ndim != 2 or 0 in raw.shape:
            raise DataFormatError(path, f"depth array must be [H, W] (H, W >= 1), got shape {raw.shape}")
    else:
        im = _open_image(path, "read_depth")
        if im.mode in ("L", "P", "1", "LA", "PA"):
            raise DataFormatError(path, f"8-bit image (mode {im.mode}); depth images must be 16-bit "
                                        "(was it written with cv2.imwrite from a non-uint16 array?)")
        if im.mode not in ("I;16", "I;16B", "I;16L", "I", "F"):
            raise DataFormatError(path, f"a depth image must have one 16-bit channel, got mode {im.mode}")
        raw = np.array(im)
    bad = ~np.isfinite(raw) if raw.dtype.kind == "f" else np.zeros(raw.shape, bool)
    if raw.dtype.kind in "iu" and len(invalid):
        bad |= np.isin(raw, np.asarray(list(invalid), dtype=np.int64))
    with np.errstate(invalid="ignore", over="ignore"):
        d = raw.astype(np.float32) / np.float32(scale)
    bad |= ~np.isfinite(d) | (d < 0)
    if max_depth is not None:
        bad |= d > max_depth
    d[bad] = 0.0
    return d


def write_depth_png(path: PathLike, depth, scale: float) -> None:
    """Write metres as a 16-bit PNG of ``round(depth * scale)``, atomically.

    Args:
        path: output ``.png``.
        depth: [H, W] or [1, H, W] float metres (array or tensor). Values <= 0 or non-finite are written as 0
            (invalid); values are rounded and clipped to [0, 65534], so the largest representable depth is
            ``65534 / scale`` (255.99 m for KITTI's scale, 65.5 m for mm); 65535 is left to mean "no
            measurement", as Kinect and 7-Scenes use it (see :func:`read_depth`).
        scale: stored units per metre (256 KITTI, 1000 mm, 5000 TUM).
    """
    if not (scale > 0):
        raise ValueError(f"write_depth_png: scale must be > 0 (stored units per metre), got {scale}")
    Image = require("PIL.Image", "write_depth_png")
    d = as_numpy(depth, "depth", "write_depth_png").astype(np.float64)
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"write_depth_png: depth must be [H, W] or [1, H, W], got shape {d.shape}")
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    q = np.clip(np.rint(d * scale), 0, 65534).astype(np.uint16)
    with atomic_write(path) as f:
        Image.fromarray(q).save(f, format="PNG")


def read_kitti_depth(path: PathLike) -> np.ndarray:
    """Read a KITTI depth-completion PNG (uint16, metres = value / 256, 0 = invalid) as float32 [H, W] metres."""
    return read_depth(path, KITTI_DEPTH_SCALE)


def write_kitti_depth(path: PathLike, depth) -> None:
    """Write float metres [H, W] as a KITTI depth PNG (uint16 round(256 d), clipped, 0 = invalid), atomically."""
    write_depth_png(path, depth, KITTI_DEPTH_SCALE)


def read_rgb(path: PathLike) -> np.ndarray:
    """Read a colour image as uint8 [H, W, 3].

    Greyscale and palette images are expanded to 3 channels and an alpha channel is dropped (an RGBA PNG is a
    common cause of "5-channel input" errors elsewhere). 16-bit single-channel images are refused: those are
    depth maps.
    """
    im = _open_image(path, "read_rgb")
    if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        raise DataFormatError(path, f"mode {im.mode} is a 16-bit/float single-channel image (a depth map?), "
                                    "not a colour image")
    return np.array(im.convert("RGB"))


def write_rgb(path: PathLike, rgb) -> None:
    """Write a colour image atomically; the format follows the suffix (``.png``, ``.jpg``...).

    Args:
        path: output file.
        rgb: uint8 [H, W, 3], or float [3, H, W] / [H, W, 3] in [0, 1] (array or tensor).
    """
    Image = require("PIL.Image", "write_rgb")
    a = as_numpy(rgb, "rgb", "write_rgb")
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = a.transpose(1, 2, 0)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"write_rgb: rgb must be [H, W, 3] or [3, H, W], got shape {a.shape}")
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    fmt = Image.registered_extensions().get(Path(path).suffix.lower(), "PNG")
    with atomic_write(path) as f:
        Image.fromarray(np.ascontiguousarray(a)).save(f, format=fmt)


# ---- NYU-v2 h5 ----------------------------------------------------------------------------------------------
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


# ---- intrinsics files ---------------------------------------------------------------------------------------
_ALIASES = {"fx": ("fx", "focal_x", "fl_x"), "fy": ("fy", "focal_y", "fl_y"),
            "cx": ("cx", "x_offset", "ppx", "principal_x"), "cy": ("cy", "y_offset", "ppy", "principal_y")}


def _intrinsics_from_mapping(d: dict, path: Path) -> np.ndarray:
    for key in ("K", "intrinsics", "camera_matrix", "intrinsic_matrix"):
        if key in d:
            try:
                K = np.asarray(d[key], dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise DataFormatError(path, f"'{key}' must hold 9 numbers (3x3 row-major): {e}") from e
            if K.size == 9:
                return K.reshape(3, 3)
            raise DataFormatError(path, f"'{key}' must hold 9 numbers (3x3 row-major), got {K.size}")
    vals = {}
    for name, aliases in _ALIASES.items():
        hit = [a for a in aliases if a in d]
        if not hit:
            raise DataFormatError(path, f"no '{name}' (or {aliases[1:]}) nor 'K' key; found {sorted(d)}")
        v = d[hit[0]]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise DataFormatError(path, f"'{hit[0]}' must be a number, got {str(v)[:40]!r}")
        vals[name] = float(v)
    return np.array([[vals["fx"], 0.0, vals["cx"]], [0.0, vals["fy"], vals["cy"]], [0.0, 0.0, 1.0]])


def read_intrinsics(path: PathLike) -> np.ndarray:
    """Read camera intrinsics from a small text or JSON file.

    Accepted contents (pixel centres at integer coordinates, i.e. OpenCV's convention):

    - JSON object with ``fx, fy, cx, cy`` (aliases ``x_offset/y_offset`` as RealSense dumps, ``ppx/ppy``), or a
      ``"K"`` / ``"intrinsics"`` / ``"camera_matrix"`` 3x3 (nested or flat row-major list).
    - Text with 4 numbers ``fx fy cx cy``, 9 numbers (3x3 row-major, KITTI depth-completion ``intrinsics/*.txt``),
      12 numbers (a 3x4 projection ``K [I | t]``, whose K is returned) or 16 numbers (a 4x4 matrix with K in its
      top-left 3x3, as ScanNet's ``intrinsic_color.txt``).

    Returns:
        float64 [3, 3].
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_intrinsics: no such file: {path}")
    raw = path.read_bytes()
    if len(raw) > 1 << 20:
        raise DataFormatError(path, f"{len(raw)} bytes: too large for an intrinsics file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, f"not a text or JSON file ({e})") from e
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as e:
            raise DataFormatError(path, f"invalid JSON ({type(e).__name__}: {e})") from e
        if not isinstance(d, dict):
            raise DataFormatError(path, f"expected a JSON object, got {type(d).__name__}")
        K = _intrinsics_from_mapping(d, path)
    else:
        try:
            nums = np.array([float(t) for t in re.split(r"[\s,;]+", text.strip()) if t], dtype=np.float64)
        except ValueError as e:
            raise DataFormatError(path, f"intrinsics text must hold only numbers ({e})") from e
        if nums.size == 4:
            fx, fy, cx, cy = nums
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        elif nums.size == 9:
            K = nums.reshape(3, 3)
        elif nums.size == 12:
            K, _ = decompose_projection(nums.reshape(3, 4), source=str(path))
        elif nums.size == 16:
            M = nums.reshape(4, 4)
            if not (np.allclose(M[3], [0, 0, 0, 1]) and np.allclose(M[:3, 3], 0)):
                raise DataFormatError(path, f"a 4x4 intrinsics matrix must be [[K, 0], [0, 1]]: {M.tolist()}")
            K = M[:3, :3].copy()
        else:
            raise DataFormatError(path, f"expected 4 (fx fy cx cy), 9 (3x3), 12 (3x4) or 16 (4x4) numbers, got "
                                        f"{nums.size}")
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
            and K[1, 0] == 0):
        raise DataFormatError(path, f"not a pinhole intrinsics matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                    f"with fx, fy > 0: {K.tolist()}")
    return K


# ---- datasets -----------------------------------------------------------------------------------------------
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


def _intrinsics_value(intrinsics, func: str) -> np.ndarray:
    """[3, 3] float64 from an array/tensor or an intrinsics file path."""
    if isinstance(intrinsics, (str, Path)):
        return read_intrinsics(intrinsics)
    K = as_numpy(intrinsics, "intrinsics", func).astype(np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{func}: intrinsics must be [3, 3], got {list(K.shape)}")
    return K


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


class NYUv2H5(torch.utils.data.Dataset):
    """NYU-v2 frames in the "sparse-to-dense" h5 layout (``train/<scene>/*.h5``, ``val/official/*.h5``).

    With ``crop=True`` (the usual evaluation protocol) each 480x640 frame is halved to 240x320 (RGB and depth
    averaged over 2x2 blocks, depth over its valid pixels only) and centre-cropped to 228x304; the intrinsics follow
    exactly (:func:`scale_intrinsics` then :func:`crop_intrinsics`; NLSPN's ``cx/2 - 8`` differs by 0.25 px).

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
        K = crop_intrinsics(scale_intrinsics(self.K, 0.5), top, left)
        return {"rgb": img[:, top:top + 228, left:left + 304].contiguous(),
                "depth": d2[:, top:top + 228, left:left + 304].contiguous(),
                "intrinsics": torch.from_numpy(np.asarray(K, dtype=np.float32)), "name": name}
