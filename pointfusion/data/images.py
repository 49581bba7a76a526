"""Depth and colour image files: 16-bit depth PNGs (KITTI /256, mm, TUM /5000) and ``.npy`` depth maps with the
per-sensor conventions of :data:`DEPTH_CONVENTIONS`, and RGB images.

Readers return numpy arrays as stored (RGB uint8 [H, W, 3]; depth float32 [H, W] in metres, 0 = invalid); writers
are atomic. pillow is optional: ``pip install pointfusion[io]``. Re-exported by :mod:`pointfusion.data.formats`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Sequence

import numpy as np

from ._common import DataFormatError, PathLike, as_numpy, atomic_write, check_real_dtype, require

__all__ = ["KITTI_DEPTH_SCALE", "IMAGE_EXTENSIONS", "DEPTH_CONVENTIONS", "depth_convention", "read_depth",
           "write_depth_png", "read_kitti_depth", "write_kitti_depth", "read_rgb", "write_rgb"]

KITTI_DEPTH_SCALE = 256.0
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")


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
