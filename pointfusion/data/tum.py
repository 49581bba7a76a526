"""TUM RGB-D sequences: colour and depth taken at different times, paired by timestamp.

Layout of a sequence folder (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats)::

    rgb.txt, depth.txt      "timestamp filename" per line, '#' comments (the dataset's own lists)
    associations.txt        optional: "t_rgb rgb/<t>.png t_depth depth/<t>.png" per line, as TUM's associate.py
                            writes it (also found as associate.txt, assoc.txt, rgbd_assoc.txt)
    rgb/<t>.png             640x480 colour
    depth/<t>.png           uint16, metres = value / 5000, 0 = no measurement; registered to colour
    intrinsics.json         optional (fx, fy, cx, cy[, depth_scale]); else the published values of the
                            freiburg1/2/3 camera when the folder's path names it, else give intrinsics

With an associations file its pairs are used as they are; otherwise rgb.txt and depth.txt are paired by nearest
timestamp exactly as associate.py does (all candidate pairs closer than ``max_difference`` seconds, closest first,
each frame used once).
"""
from __future__ import annotations

import bisect
import json
import math
import re
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from ._common import DataFormatError, PathLike
from .formats import _intrinsics_value, read_intrinsics, read_pair_sample

__all__ = ["TUMRGBD", "TUM_INTRINSICS", "ASSOCIATION_FILES", "read_tum_list", "read_associations", "associate",
           "is_tum_folder"]

TUM_INTRINSICS: Dict[str, Tuple[float, float, float, float]] = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
"""Published colour intrinsics (fx, fy, cx, cy) of the three TUM RGB-D cameras (images not undistorted)."""

ASSOCIATION_FILES = ("associations.txt", "association.txt", "associate.txt", "assoc.txt", "rgbd_assoc.txt")
_K_FILES = ("intrinsics.json", "intrinsics.txt", "camera.json", "camera_params.json", "K.txt")


def is_tum_folder(root: PathLike) -> bool:
    """True when ``root`` has an associations file, or both ``rgb.txt`` and ``depth.txt``."""
    root = Path(root)
    return root.is_dir() and (any((root / n).is_file() for n in ASSOCIATION_FILES)
                              or ((root / "rgb.txt").is_file() and (root / "depth.txt").is_file()))


def _lines(path: Path):
    try:
        text = path.read_text(errors="strict")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, f"not a text file ({e})") from e
    for no, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            yield no, line.replace(",", " ").split()


def _timestamp(path: Path, no: int, token: str) -> float:
    try:
        t = float(token)
    except ValueError:
        t = math.nan
    if not math.isfinite(t):
        raise DataFormatError(path, f"line {no}: expected a timestamp (seconds), got {token[:40]!r}")
    return t


def read_tum_list(path: PathLike) -> List[Tuple[float, str]]:
    """A TUM list file (``rgb.txt``, ``depth.txt``): ``[(timestamp, filename), ...]`` in file order.

    Raises:
        DataFormatError: a line that is not ``timestamp filename``.
    """
    path = Path(path)
    out = []
    for no, tok in _lines(path):
        if len(tok) < 2:
            raise DataFormatError(path, f"line {no}: expected 'timestamp filename', got {' '.join(tok)[:60]!r}")
        out.append((_timestamp(path, no, tok[0]), tok[1]))
    return out


def read_associations(path: PathLike) -> List[Tuple[float, str, float, str]]:
    """An associations file: ``[(t_rgb, rgb_file, t_depth, depth_file), ...]``.

    Lines are ``t1 file1 t2 file2`` (further columns, e.g. a merged pose, are ignored); when the first file is
    the depth image (its path names ``depth`` and the other's does not) the pair is swapped.
    """
    path = Path(path)
    out = []
    for no, tok in _lines(path):
        if len(tok) < 4:
            raise DataFormatError(path, f"line {no}: expected 't_rgb rgb_file t_depth depth_file', got "
                                        f"{' '.join(tok)[:80]!r}")
        t1, f1, t2, f2 = _timestamp(path, no, tok[0]), tok[1], _timestamp(path, no, tok[2]), tok[3]
        if re.search("depth", f1, re.I) and not re.search("depth", f2, re.I):
            t1, f1, t2, f2 = t2, f2, t1, f1
        out.append((t1, f1, t2, f2))
    return out


def associate(first: Sequence[float], second: Sequence[float], max_difference: float = 0.02) -> List[Tuple[int, int]]:
    """Pairs of indices ``(i, j)`` with ``|first[i] - second[j]| < max_difference``, as TUM's associate.py
    pairs them: closest candidates first, each index used at most once; returned in order of ``first``."""
    order = sorted(range(len(second)), key=lambda j: second[j])
    ts = [second[j] for j in order]
    cands = []
    for i, a in enumerate(first):
        lo = bisect.bisect_left(ts, a - max_difference)
        hi = bisect.bisect_right(ts, a + max_difference)
        for k in range(lo, hi):
            d = abs(a - ts[k])
            if d < max_difference:
                cands.append((d, i, order[k]))
    cands.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


class TUMRGBD(torch.utils.data.Dataset):
    """A TUM RGB-D sequence folder (see the module docstring). Items as :class:`RGBDFolder`'s: ``rgb``
    [3, H, W], ``depth`` [1, H, W] metres (0 = invalid), ``intrinsics`` [3, 3], ``name`` (the rgb timestamp).

    Args:
        root: the sequence folder.
        depth_scale: stored units per metre (default: the intrinsics JSON's ``depth_scale``, else 5000).
        intrinsics: [3, 3] or a file (default: an intrinsics file in ``root``, else the freiburg camera the
            path names).
        associations: an associations file (default: the first of :data:`ASSOCIATION_FILES` in ``root``, else
            rgb.txt + depth.txt paired by timestamp).
        max_difference: seconds, for the timestamp pairing.
        max_depth, invalid: the invalid-value rule of :func:`read_depth`.
        depth_intrinsics: the depth camera's [3, 3] when it differs (see :class:`RGBDFolder`).
    """

    def __init__(self, root: PathLike, *, depth_scale: Optional[float] = None, intrinsics=None,
                 associations: Optional[PathLike] = None, max_difference: float = 0.02,
                 max_depth: Optional[float] = None, invalid: Sequence[int] = (65535,), depth_intrinsics=None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"TUMRGBD: root is not a folder: {self.root}")
        self.max_depth, self.invalid = max_depth, tuple(invalid)
        assoc = Path(associations) if associations is not None else next(
            (self.root / n for n in ASSOCIATION_FILES if (self.root / n).is_file()), None)
        if assoc is not None:
            rows = read_associations(assoc)
            self.source = assoc
        elif (self.root / "rgb.txt").is_file() and (self.root / "depth.txt").is_file():
            rgb_list, depth_list = read_tum_list(self.root / "rgb.txt"), read_tum_list(self.root / "depth.txt")
            pairs = associate([t for t, _ in rgb_list], [t for t, _ in depth_list], max_difference)
            rows = [rgb_list[i] + depth_list[j] for i, j in pairs]
            self.source = self.root / "rgb.txt"
            if rgb_list and depth_list and not rows:
                raise DataFormatError(self.root, f"no rgb.txt/depth.txt timestamps within {max_difference} s of "
                                                 "each other (pass max_difference, or an associations file)")
        else:
            raise DataFormatError(self.root, f"not a TUM RGB-D folder: no {ASSOCIATION_FILES[0]} (or "
                                             f"{', '.join(ASSOCIATION_FILES[1:])}) and no rgb.txt + depth.txt")
        if not rows:
            raise DataFormatError(self.source, "lists no colour/depth pairs")
        self.pairs = [(self.root / r, self.root / d) for _, r, _, d in rows]
        self.names = [f"{t:.6f}" for t, _, _, _ in rows]
        missing = [p for pair in self.pairs for p in pair if not p.is_file()]
        if missing:
            raise DataFormatError(self.source, f"{len(missing)} listed file(s) missing, e.g. {missing[0]}")
        self.K, file_scale = self._intrinsics(intrinsics)
        scale = depth_scale if depth_scale is not None else (file_scale if file_scale is not None else 5000.0)
        if not (isinstance(scale, (int, float)) and scale >= 1):
            raise ValueError(f"TUMRGBD: depth_scale must be stored units per metre (5000 for TUM), got {scale!r}")
        self.depth_scale = float(scale)
        self.depth_K = None if depth_intrinsics is None else _intrinsics_value(depth_intrinsics, "TUMRGBD")

    def _intrinsics(self, intrinsics) -> Tuple[np.ndarray, Optional[float]]:
        if intrinsics is not None and not isinstance(intrinsics, (str, Path)):
            return _intrinsics_value(intrinsics, "TUMRGBD"), None
        path = Path(intrinsics) if intrinsics is not None else next(
            (self.root / n for n in _K_FILES if (self.root / n).is_file()), None)
        if path is not None:
            scale = None
            if path.suffix.lower() == ".json":
                try:
                    scale = json.loads(path.read_text()).get("depth_scale")
                except (json.JSONDecodeError, AttributeError, UnicodeDecodeError):
                    pass  # read_intrinsics reports the problem
            return read_intrinsics(path), scale
        m = re.search(r"(?:freiburg|fr)([123])(?![0-9])", str(self.root.resolve()), re.I)
        if m is None:
            raise FileNotFoundError(f"TUMRGBD: {self.root}: no intrinsics given, none of {_K_FILES} there, and "
                                    "the path names no freiburg1/2/3 camera")
        fx, fy, cx, cy = TUM_INTRINSICS[f"freiburg{m.group(1)}"]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> Dict[str, object]:
        return read_pair_sample(self, i, self.names[i])
