"""Intrinsics files (JSON or text, the layouts RealSense, KITTI, ScanNet and hand-written files use) to a
float64 [3, 3] ``K`` with pixel centres at integer coordinates. Re-exported by :mod:`pointfusion.data.formats`.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ._common import DataFormatError, PathLike, as_numpy
from .camera import decompose_projection

__all__ = ["read_intrinsics"]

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


def _intrinsics_value(intrinsics, func: str) -> np.ndarray:
    """[3, 3] float64 from an array/tensor or an intrinsics file path."""
    if isinstance(intrinsics, (str, Path)):
        return read_intrinsics(intrinsics)
    K = as_numpy(intrinsics, "intrinsics", func).astype(np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"{func}: intrinsics must be [3, 3], got {list(K.shape)}")
    return K
