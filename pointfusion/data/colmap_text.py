"""COLMAP's text model files (``cameras.txt``, ``images.txt``, ``points3D.txt``): readers that name the file
and line of a problem and check the counts the header comments announce, and the writers. Used by
:func:`pointfusion.data.colmap.read_colmap_model` / ``write_colmap_model``.
"""
from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ._common import DataFormatError, atomic_write
from .colmap_types import _MODEL_IDS, ColmapCamera, ColmapImage, ColmapModel, ColmapPoints3D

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



# ---- text writing -------------------------------------------------------------------------------------------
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
