"""COLMAP's binary model files (``cameras.bin``, ``images.bin``, ``points3D.bin``; little-endian): readers that
report truncation with the file name and byte offset, and the writers. Used by
:func:`pointfusion.data.colmap.read_colmap_model` / ``write_colmap_model``.
"""
from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Dict

import numpy as np

from ._common import DataFormatError, atomic_write
from .colmap_types import _MODEL_IDS, CAMERA_MODELS, ColmapCamera, ColmapImage, ColmapModel, ColmapPoints3D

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



# ---- binary writing -----------------------------------------------------------------------------------------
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
