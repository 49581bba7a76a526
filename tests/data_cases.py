"""Shared helpers of the data-format tests (tests/test_data_*.py, tests/test_readers_fuzz.py): a small COLMAP
model with known projections, 16-bit PNG writing, and the check that atomic writes leave no temporary file."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pointfusion import data as pd


def no_temp_files(folder: Path) -> bool:
    return not any(p.name.endswith(".tmp") for p in folder.iterdir())


def write_png16(path: Path, raw: np.ndarray) -> None:
    from PIL import Image  # a test extra: the callers skip without it

    Image.fromarray(raw.astype(np.uint16)).save(path)


def rot_y(a: float) -> np.ndarray:
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def colmap_model() -> tuple:
    """Two cameras, two posed images, four points observed at their exact COLMAP projections."""
    cams = {1: pd.ColmapCamera(1, "PINHOLE", 64, 48, np.array([50.0, 52.0, 32.0, 24.0])),
            3: pd.ColmapCamera(3, "SIMPLE_PINHOLE", 40, 30, np.array([30.0, 20.0, 15.0]))}
    world = np.array([[0.1, 0.2, 3.0], [-0.4, 0.1, 4.0], [0.3, -0.3, 2.5], [0.05, 0.0, 5.0]])
    poses = {7: (rot_y(0.1), np.array([0.1, -0.05, 0.2]), 1), 9: (rot_y(-0.2), np.array([-0.3, 0.0, 0.5]), 3)}
    images, tracks = {}, {i: [] for i in range(4)}
    for iid, (R, t, cid) in poses.items():
        f = cams[cid].params
        fx, fy, cx, cy = (f[0], f[1], f[2], f[3]) if cams[cid].model == "PINHOLE" else (f[0], f[0], f[1], f[2])
        cam_pts = world @ R.T + t
        xy = np.stack([fx * cam_pts[:, 0] / cam_pts[:, 2] + cx, fy * cam_pts[:, 1] / cam_pts[:, 2] + cy], 1)
        xys = np.concatenate([xy, [[1.0, 2.0]]])  # plus one untriangulated keypoint
        ids = np.array([100, 101, 102, 103, -1])
        images[iid] = pd.ColmapImage(iid, pd.rotmat_to_qvec(R), t, cid, f"img_{iid}.jpg", xys, ids)
        for j in range(4):
            tracks[j].append((iid, j))
    pts = pd.ColmapPoints3D(np.array([100, 101, 102, 103]), world, np.array([[255, 0, 0]] * 4, np.uint8),
                            np.array([0.5, 0.7, 1.5, 0.2]), [np.array(tracks[j]) for j in range(4)])
    return pd.ColmapModel(cams, images, pts), world, poses
