"""KITTI formats of pointfusion.data: calibration files (object and raw layouts), velodyne scans, the bottom
crop, the depth-completion trees, and the real KITTI frame of docs/data.md where present."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pointfusion import data as pd
from pointfusion.data import DataFormatError

from samples import REAL_FRAMES, REAL_FRAMES_MISSING

PIL = pytest.importorskip("PIL.Image")
KITTI_DEMO = REAL_FRAMES / "kitti_object_lidar_pointpillars_demo" / "val"


P2 = np.array([[721.5377, 0, 609.5593, 44.85728], [0, 721.5377, 172.854, 0.2163791], [0, 0, 1, 0.002745884]])
R0 = np.array([[0.9999239, 0.00983776, -0.007445048], [-0.009869795, 0.9999421, -0.004278459],
               [0.007402527, 0.004351614, 0.9999631]])
TR = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
               [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
               [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]])


def _write_object_calib(path: Path, p2=P2) -> None:
    lines = [f"P{i}: " + " ".join(f"{x:.12e}" for x in (p2 if i == 2 else P2).reshape(-1)) for i in range(4)]
    lines += ["R0_rect: " + " ".join(map(str, R0.reshape(-1))), "Tr_velo_to_cam: " + " ".join(map(str, TR.reshape(-1)))]
    path.write_text("\n".join(lines) + "\n")


def test_kitti_calib_decomposition_and_velodyne_frame(tmp_path):
    _write_object_calib(tmp_path / "calib.txt")
    calib = pd.read_kitti_calib(tmp_path / "calib.txt")
    assert calib["P2"].shape == (3, 4) and calib["R0_rect"].shape == (3, 3)
    K, t = pd.kitti_camera(calib, 2)
    np.testing.assert_allclose(K @ np.concatenate([np.eye(3), t[:, None]], 1), P2, atol=1e-9)
    np.testing.assert_allclose(t, np.linalg.solve(P2[:, :3], P2[:, 3]))
    assert 0.05 < t[0] < 0.07  # camera 2 sits about 6 cm left of camera 0 (t = +6 cm)
    velo = np.array([[10.0, 1.0, -0.5, 0.3], [25.0, -4.0, 1.0, 0.1]], dtype=np.float32)
    cam = pd.velodyne_to_camera(velo, calib)
    h = P2 @ np.concatenate([R0 @ (TR[:, :3] @ velo[:, :3].T + TR[:, 3:]), np.ones((1, 2))])
    np.testing.assert_allclose(cam[:, 2], h[2], rtol=1e-6)  # z = the depth KITTI stores
    uv = (K @ cam.T.astype(np.float64)).T
    np.testing.assert_allclose(uv[:, :2] / uv[:, 2:], (h[:2] / h[2]).T, rtol=1e-5)


def test_kitti_calib_errors_and_raw_format(tmp_path):
    (tmp_path / "short.txt").write_text("P2: 1 2 3 4 5\nR0_rect: " + " ".join(["0"] * 9) + "\n")
    with pytest.raises(DataFormatError, match=r"short\.txt.*P2 needs 12 numbers, got 5"):
        pd.read_kitti_calib(tmp_path / "short.txt")
    (tmp_path / "mixed.txt").write_text("P2: 1 2 x 4\n")
    with pytest.raises(DataFormatError, match=r"mixed\.txt.*line 1"):
        pd.read_kitti_calib(tmp_path / "mixed.txt")
    bad = P2.copy()
    bad[1, 0] = 3.0
    _write_object_calib(tmp_path / "skew.txt", bad)
    with pytest.raises(DataFormatError, match=r"K \[I \| t\]"):
        pd.kitti_camera(pd.read_kitti_calib(tmp_path / "skew.txt"), 2)
    (tmp_path / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
        "P_rect_02: " + " ".join(map(str, P2.reshape(-1))) + "\nR_rect_00: " + " ".join(map(str, R0.reshape(-1))))
    (tmp_path / "calib_velo_to_cam.txt").write_text(
        "calib_time: 15-Mar-2012 11:37:16\nR: " + " ".join(map(str, TR[:, :3].reshape(-1))) +
        "\nT: " + " ".join(map(str, TR[:, 3])))
    raw = {**pd.read_kitti_calib(tmp_path / "calib_cam_to_cam.txt"),
           **pd.read_kitti_calib(tmp_path / "calib_velo_to_cam.txt")}
    assert "calib_time" not in raw
    K, t = pd.kitti_camera(raw, 2)
    assert K[0, 0] == P2[0, 0]
    _write_object_calib(tmp_path / "obj.txt")
    velo = np.array([[10.0, 1.0, -0.5]])
    np.testing.assert_allclose(pd.velodyne_to_camera(velo, raw),
                               pd.velodyne_to_camera(velo, pd.read_kitti_calib(tmp_path / "obj.txt")))


def test_velodyne_bin(tmp_path):
    pts = np.arange(20, dtype=np.float32).reshape(5, 4)
    pts.tofile(tmp_path / "s.bin")
    np.testing.assert_array_equal(pd.read_velodyne_bin(tmp_path / "s.bin"), pts)
    (tmp_path / "cut.bin").write_bytes((tmp_path / "s.bin").read_bytes()[:-3])
    with pytest.raises(DataFormatError, match=r"cut\.bin.*not a multiple of 16"):
        pd.read_velodyne_bin(tmp_path / "cut.bin")


def test_kitti_crop_intrinsics():
    top, left = pd.kitti_bottom_crop(375, 1242)
    assert (top, left) == (23, 13)
    K = torch.tensor(P2[:, :3], dtype=torch.float64)
    Kc = pd.crop_intrinsics(K, top, left)
    p = torch.tensor([[2.0, 0.5, 15.0]], dtype=torch.float64)
    torch.testing.assert_close(pd.project(p, Kc)[0], pd.project(p, K)[0] - torch.tensor([left, top]))
    with pytest.raises(ValueError, match="smaller than the crop"):
        pd.kitti_bottom_crop(300, 1242)


@pytest.mark.skipif(not KITTI_DEMO.is_dir(), reason=REAL_FRAMES_MISSING)
def test_real_kitti_calib_and_projection():
    calib = pd.read_kitti_calib(KITTI_DEMO / "000134.txt")
    K, t = pd.kitti_camera(calib, 2)
    np.testing.assert_allclose(K, [[707.0493, 0, 604.0814], [0, 707.0493, 180.5066], [0, 0, 1]])
    np.testing.assert_allclose(t, [0.06046166, -0.00176016, 0.00498102], atol=1e-7)
    velo = pd.read_velodyne_bin(KITTI_DEMO / "000134.bin")
    cam = torch.from_numpy(pd.velodyne_to_camera(velo, calib)).double()
    ref = pd.read_kitti_depth(KITTI_DEMO / "derived_velodyne_proj" / "000134.png")
    ours = pd.points_to_depth(cam, torch.from_numpy(K), ref.shape).numpy()
    # the same pixels (pixel centres at integers: pixel = floor(u + 0.5)) and the same depths, which the
    # reference stored truncated to 1/256 m
    assert ((ours > 0) != (ref > 0)).sum() == 0
    both = ours > 0
    assert both.sum() > 15000
    diff = ours[both] - ref[both]
    assert diff.min() >= -1e-5 and diff.max() < 1 / 256


def _kitti_tree(tmp_path: Path, H=20, W=30):
    drive = "2011_09_26_drive_0001_sync"
    sparse = np.zeros((H, W), np.float32)
    sparse[12, 5], sparse[15, 20] = 5.0, 7.5
    for sub, val in (("velodyne_raw", sparse), ("groundtruth", np.full((H, W), 6.0))):
        d = tmp_path / "train" / drive / "proj_depth" / sub / "image_02"
        d.mkdir(parents=True)
        pd.write_kitti_depth(d / "0000000005.png", val)
    img = tmp_path / "raw" / "2011_09_26" / drive / "image_02" / "data"
    img.mkdir(parents=True)
    PIL.fromarray(np.zeros((H, W, 3), np.uint8)).save(img / "0000000005.png")
    (tmp_path / "raw" / "2011_09_26" / "calib_cam_to_cam.txt").write_text(
        "P_rect_02: " + " ".join(map(str, P2.reshape(-1))))
    return tmp_path / "train", tmp_path / "raw"


def test_kitti_depth_completion_tree_layout(tmp_path):
    root, raw = _kitti_tree(tmp_path)
    ds = pd.KittiDepthCompletion(root, raw_root=raw, crop=(16, 24))
    item = ds[0]
    assert item["rgb"].shape == (3, 16, 24) and item["depth"].shape == (1, 16, 24)
    top, left = 4, 3
    assert float(item["intrinsics"][0, 2]) == pytest.approx(P2[0, 2] - left)
    assert float(item["intrinsics"][1, 2]) == pytest.approx(P2[1, 2] - top)
    # the scan's points project back onto their crop pixels
    pts = item["points"]
    assert pts.shape == (2, 3)
    pix = pd.pixel_index(pd.project(pts, item["intrinsics"])[0])
    assert sorted(map(tuple, pix.tolist())) == [(5 - left, 12 - top), (20 - left, 15 - top)]
    with pytest.raises(ValueError, match="raw_root"):
        pd.KittiDepthCompletion(root)


def test_kitti_depth_completion_selection_layout(tmp_path):
    stem = "2011_09_26_drive_0002_sync_{}_0000000005_image_02"
    for sub in ("image", "velodyne_raw", "groundtruth_depth", "intrinsics"):
        (tmp_path / sub).mkdir()
    PIL.fromarray(np.zeros((8, 10, 3), np.uint8)).save(tmp_path / "image" / (stem.format("image") + ".png"))
    sp = np.zeros((8, 10))
    sp[3, 4] = 2.0
    pd.write_kitti_depth(tmp_path / "velodyne_raw" / (stem.format("velodyne_raw") + ".png"), sp)
    pd.write_kitti_depth(tmp_path / "groundtruth_depth" / (stem.format("groundtruth_depth") + ".png"),
                         np.full((8, 10), 3.0))
    (tmp_path / "intrinsics" / (stem.format("image") + ".txt")).write_text("100 0 4.5 0 100 3.5 0 0 1")
    item = pd.KittiDepthCompletion(tmp_path)[0]
    assert item["points"].shape == (1, 3) and float(item["points"][0, 2]) == 2.0
    assert float(item["depth"].mean()) == 3.0 and float(item["intrinsics"][0, 2]) == 4.5
    (tmp_path / "velodyne_raw" / (stem.format("velodyne_raw") + ".png")).unlink()
    with pytest.raises(DataFormatError, match="sparse file"):
        pd.KittiDepthCompletion(tmp_path)
    # the anonymous test set: equal names in every folder, no ground truth
    anon = tmp_path / "anon"
    for sub in ("image", "velodyne_raw", "intrinsics"):
        (anon / sub).mkdir(parents=True)
    PIL.fromarray(np.zeros((8, 10, 3), np.uint8)).save(anon / "image" / "0000000000.png")
    pd.write_kitti_depth(anon / "velodyne_raw" / "0000000000.png", sp)
    (anon / "intrinsics" / "0000000000.txt").write_text("100 0 4.5 0 100 3.5 0 0 1")
    item = pd.KittiDepthCompletion(anon)[0]
    assert "depth" not in item and item["points"].shape == (1, 3)
