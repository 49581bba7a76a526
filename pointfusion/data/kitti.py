"""KITTI: calibration files, velodyne scans, the depth-completion folder layouts.

Frames. KITTI's rectified projection of camera ``i`` is ``P_i = K [I | t_i]`` (3x4), acting on points of the
rectified camera-0 frame. :func:`velodyne_to_camera` returns points in the **rectified camera-i frame** (camera 2 =
the left colour camera by default)::

    x_rect0 = R0_rect @ (Tr_velo_to_cam @ [x, y, z, 1])     # velodyne -> rectified camera 0
    x_cam   = x_rect0 + t_i,   t_i = K^-1 P_i[:, 3]          # rectified camera 0 -> rectified camera i

so that ``K @ x_cam`` equals ``P_i @ [x_rect0, 1]``: the points project with the plain pinhole ``K`` onto image i,
and their z is the depth that KITTI's depth maps store (``P_i``'s third row is ``[0, 0, 1, t_z]``).

KITTI's principal points already use pixel centres at integer coordinates (the devkit projects with
``u = P[0] x / P[2] x`` and indexes ``round(u)``), which is the project's convention: no half-pixel shift.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from ._common import DataFormatError, PathLike, as_numpy
from .camera import crop_intrinsics, decompose_projection, depth_to_points
from .formats import read_intrinsics, read_kitti_depth, read_rgb

__all__ = ["read_kitti_calib", "decompose_projection", "kitti_camera", "read_velodyne_bin", "velodyne_to_camera",
           "kitti_bottom_crop", "KITTI_CROP", "KittiDepthCompletion"]

KITTI_CROP = (352, 1216)  # the usual depth-completion training crop (H, W), taken at the bottom of the image


# Entry sizes checked on reading, so a truncated line is reported with its file.
_SIZES = ((r"P\d|P_rect_\d\d|Tr_\w+", 12), (r"R0_rect|R_rect(_\d\d)?|R(_\d\d)?|K_\d\d", 9), (r"T(_\d\d)?", 3))


def _float_or_none(token: str) -> Optional[float]:
    try:
        return float(token)
    except ValueError:
        return None


def read_kitti_calib(path: PathLike) -> Dict[str, np.ndarray]:
    """Parse a KITTI calibration text file into named float64 arrays.

    Works for the object/tracking format (``P0..P3``, ``R0_rect``/``R_rect``, ``Tr_velo_to_cam``/``Tr_velo_cam``,
    ``Tr_imu_to_velo``) and the raw/depth-completion files (``calib_cam_to_cam.txt``: ``P_rect_02``,
    ``R_rect_00``, ``K_02``, ...; ``calib_velo_to_cam.txt``: ``R``, ``T``). ``key: values`` and ``key values``
    lines are both accepted; non-numeric entries (``calib_time``) are skipped.

    Returns:
        dict: 12 numbers -> [3, 4], 9 numbers -> [3, 3], anything else -> a 1-D array.

    Raises:
        DataFormatError: a line mixing numbers and text, a known entry with the wrong count (``P2`` needs 12,
            ``R0_rect`` 9, ...), or no numeric entries at all.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_kitti_calib: no such file: {path}")
    out: Dict[str, np.ndarray] = {}
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, f"not a text file ({e})") from e
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        m = re.match(r"^([A-Za-z_][\w]*)\s*:?\s*(.*)$", line)
        if m is None:
            raise DataFormatError(path, f"line {lineno}: expected 'KEY: numbers', got {line[:60]!r}")
        key, tokens = m.group(1), m.group(2).split()
        nums = [_float_or_none(t) for t in tokens]
        if all(v is None for v in nums):
            continue  # a text field such as calib_time
        if any(v is None for v in nums):
            raise DataFormatError(path, f"line {lineno}: key {key!r} mixes numbers and text: {line[:80]!r}")
        vals = np.array(nums, dtype=np.float64)
        for pattern, count in _SIZES:
            if re.fullmatch(pattern, key) and vals.size != count:
                raise DataFormatError(path, f"line {lineno}: {key} needs {count} numbers, got {vals.size}")
        out[key] = vals.reshape(3, 4) if vals.size == 12 else vals.reshape(3, 3) if vals.size == 9 else vals
    if not out:
        raise DataFormatError(path, "no calibration entries found (expected lines like 'P2: 12 numbers')")
    return out


def _calib_get(calib: Dict[str, np.ndarray], names, what: str, source: str) -> np.ndarray:
    for n in names:
        if n in calib:
            return calib[n]
    raise DataFormatError(source, f"calibration has no {what} (looked for {list(names)}; has {sorted(calib)})")


def kitti_camera(calib: Dict[str, np.ndarray], camera: int = 2) -> Tuple[np.ndarray, np.ndarray]:
    """Intrinsics and offset of rectified camera ``camera`` (``P{camera}`` or ``P_rect_0{camera}``).

    Returns:
        ``(K, t)`` as :func:`decompose_projection`.
    """
    P = _calib_get(calib, (f"P{camera}", f"P_rect_0{camera}", f"P_rect_{camera:02d}"), f"projection of camera "
                   f"{camera}", "kitti_camera")
    return decompose_projection(P, source=f"kitti_camera(camera={camera})")


def read_velodyne_bin(path: PathLike) -> np.ndarray:
    """Read a KITTI velodyne scan: little-endian float32 records (x, y, z, reflectance).

    Returns:
        float32 [N, 4] in the velodyne frame (x forward, y left, z up, metres).

    Raises:
        DataFormatError: the size is not a multiple of 16 bytes (truncated or not a scan).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"read_velodyne_bin: no such file: {path}")
    raw = path.read_bytes()
    if len(raw) % 16:
        raise DataFormatError(path, f"size {len(raw)} bytes is not a multiple of 16 (float32 x, y, z, "
                                    "reflectance records): truncated or not a velodyne scan")
    return np.frombuffer(raw, dtype="<f4").reshape(-1, 4).astype(np.float32)


def velodyne_to_camera(points, calib: Dict[str, np.ndarray], camera: int = 2) -> np.ndarray:
    """Velodyne points to the rectified camera-``camera`` frame (see the module docstring for the maths).

    Args:
        points: [N, 3] or [N, 4] (reflectance ignored) velodyne-frame points.
        calib: from :func:`read_kitti_calib`; needs ``R0_rect`` (or ``R_rect``/``R_rect_00``), ``Tr_velo_to_cam``
            (or ``Tr_velo_cam``, or ``R`` + ``T`` of ``calib_velo_to_cam.txt``) and the camera's projection.
        camera: rectified camera index (2 = left colour).

    Returns:
        float32 [N, 3] camera-frame points (x right, y down, z forward). Points behind the camera (z <= 0) are
        kept: filter with ``z > 0`` and the image bounds as needed.
    """
    pts = np.asarray(as_numpy(points, "points", "velodyne_to_camera"), dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (3, 4):
        raise ValueError(f"velodyne_to_camera: points must be [N, 3] or [N, 4], got {list(pts.shape)}")
    R0 = _calib_get(calib, ("R0_rect", "R_rect", "R_rect_00"), "rectifying rotation", "velodyne_to_camera")
    if "Tr_velo_to_cam" in calib or "Tr_velo_cam" in calib:
        Tr = _calib_get(calib, ("Tr_velo_to_cam", "Tr_velo_cam"), "", "velodyne_to_camera")
    elif "R" in calib and "T" in calib:
        Tr = np.concatenate([calib["R"].reshape(3, 3), calib["T"].reshape(3, 1)], axis=1)
    else:
        raise DataFormatError("velodyne_to_camera", f"calibration has no Tr_velo_to_cam (nor Tr_velo_cam, nor R + "
                                                    f"T); has {sorted(calib)}")
    _, t = kitti_camera(calib, camera)
    x_rect0 = (pts[:, :3] @ Tr[:, :3].T + Tr[:, 3]) @ np.asarray(R0).reshape(3, 3).T
    return (x_rect0 + t).astype(np.float32)


def kitti_bottom_crop(height: int, width: int, crop: Tuple[int, int] = KITTI_CROP) -> Tuple[int, int]:
    """Offsets (top, left) of KITTI's bottom crop: the last ``crop[0]`` rows, horizontally centred.

    Use them with :func:`~pointfusion.data.camera.crop_intrinsics` (``cy -= top``, ``cx -= left``).
    """
    ch, cw = crop
    if height < ch or width < cw:
        raise ValueError(f"kitti_bottom_crop: image {width}x{height} is smaller than the crop {cw}x{ch} (W x H)")
    return height - ch, (width - cw) // 2


class KittiDepthCompletion(torch.utils.data.Dataset):
    """KITTI depth completion, in either of its two layouts.

    - **Selection layout** (``val_selection_cropped``, ``test_depth_completion_anonymous``): ``root`` holds
      ``image/``, ``velodyne_raw/``, ``intrinsics/`` (9 numbers, 3x3 row-major) and, for the validation set,
      ``groundtruth_depth/``; files are paired by replacing ``_image_`` in the name (or by equal names, as in the
      anonymous test set).
    - **Tree layout** (``train``, ``val``): ``root`` holds ``<drive>/proj_depth/{velodyne_raw,groundtruth}/
      image_0{2,3}/<id>.png``; the RGB comes from KITTI raw (``raw_root/<date>/<drive>/image_0X/data/<id>.png``)
      and the intrinsics from ``raw_root/<date>/calib_cam_to_cam.txt`` (``P_rect_0X``). With ``crop`` the frames
      are bottom-cropped (default 352x1216) and the intrinsics corrected.

    Items: ``rgb`` [3, H, W] float32 [0, 1]; ``sparse_depth`` [1, H, W] metres (the projected scan, 0 = none);
    ``points`` [N, 3] float32 camera-frame points of that scan (pixel centres); ``depth`` [1, H, W] ground truth
    when present; ``intrinsics`` [3, 3]; ``name``.

    Args:
        root: the split folder.
        raw_root: KITTI raw root (tree layout only).
        crop: (H, W) bottom crop for the tree layout, or None for full frames.
    """

    def __init__(self, root: PathLike, *, raw_root: Optional[PathLike] = None,
                 crop: Optional[Tuple[int, int]] = KITTI_CROP):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"KittiDepthCompletion: root is not a folder: {self.root}")
        self.crop = crop
        self.items: List[dict] = []
        if (self.root / "image").is_dir() and (self.root / "velodyne_raw").is_dir():
            self._index_selection()
        else:
            if raw_root is None:
                raise ValueError(f"KittiDepthCompletion: {self.root} has no image/ + velodyne_raw/ (selection "
                                 "layout), so it is read as the train/val tree, which needs raw_root (KITTI raw, "
                                 "for the RGB images and calib_cam_to_cam.txt)")
            self._index_tree(Path(raw_root))
        if not self.items:
            raise DataFormatError(self.root, "no KITTI depth-completion frames found")

    def _index_selection(self) -> None:
        for img in sorted((self.root / "image").glob("*.png")):
            def partner(folder: str) -> Path:
                # val_selection_cropped: ..._sync_image_0000000005_image_02.png -> ..._sync_<folder>_...;
                # test_depth_completion_anonymous: the same 0000000000.png in every folder
                name = img.name.replace("_image_", f"_{folder}_", 1) if "_image_" in img.name else img.name
                return self.root / folder / name

            item = {"name": img.stem, "rgb": img, "sparse": partner("velodyne_raw"),
                    "K": self.root / "intrinsics" / (img.stem + ".txt"), "crop": None}
            gt = partner("groundtruth_depth")
            item["gt"] = gt if gt.is_file() else None
            for key in ("sparse", "K"):
                if not item[key].is_file():
                    raise DataFormatError(img, f"its {key} file {item[key]} is missing")
            self.items.append(item)

    def _index_tree(self, raw_root: Path) -> None:
        for sparse in sorted(self.root.glob("*/proj_depth/velodyne_raw/image_0[23]/*.png")):
            drive, cam = sparse.parents[3].name, sparse.parent.name
            date = drive[:10]
            rgb = raw_root / date / drive / cam / "data" / sparse.name
            calib = raw_root / date / "calib_cam_to_cam.txt"
            for what, p in (("RGB image", rgb), ("calibration", calib)):
                if not p.is_file():
                    raise DataFormatError(sparse, f"its {what} {p} is missing under raw_root")
            gt = self.root / drive / "proj_depth" / "groundtruth" / cam / sparse.name
            self.items.append({"name": f"{drive}/{cam}/{sparse.stem}", "rgb": rgb, "sparse": sparse, "K": calib,
                               "camera": int(cam[-1]), "gt": gt if gt.is_file() else None, "crop": self.crop})

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> Dict[str, object]:
        it = self.items[i]
        rgb = read_rgb(it["rgb"])
        sparse = read_kitti_depth(it["sparse"])
        gt = read_kitti_depth(it["gt"]) if it["gt"] is not None else None
        if it["K"].suffix == ".txt" and it.get("camera") is not None:
            K, _ = kitti_camera(read_kitti_calib(it["K"]), it["camera"])
        else:
            K = read_intrinsics(it["K"])
        H, W = rgb.shape[:2]
        for name, m in (("velodyne_raw", sparse), ("groundtruth", gt)):
            if m is not None and m.shape != (H, W):
                raise DataFormatError(it["sparse"] if name == "velodyne_raw" else it["gt"],
                                      f"{name} is {m.shape[1]}x{m.shape[0]} but the image is {W}x{H} (W x H)")
        if it["crop"] is not None:
            top, left = kitti_bottom_crop(H, W, it["crop"])
            ch, cw = it["crop"]
            sl = (slice(top, top + ch), slice(left, left + cw))
            rgb, sparse = rgb[sl], sparse[sl]
            gt = gt[sl] if gt is not None else None
            K = crop_intrinsics(K, top, left)
        Kt = torch.from_numpy(np.asarray(K, dtype=np.float32))
        sparse_t = torch.from_numpy(np.ascontiguousarray(sparse))[None]
        out = {"rgb": torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0),
               "sparse_depth": sparse_t, "points": depth_to_points(sparse_t, Kt), "intrinsics": Kt,
               "name": it["name"]}
        if gt is not None:
            out["depth"] = torch.from_numpy(np.ascontiguousarray(gt))[None]
        return out
