"""File formats of pointfusion.data: every reader on tiny valid and corrupt files written into tmp_path."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from pointfusion import data as pd
from samples import REAL_FRAMES, REAL_FRAMES_MISSING
from pointfusion.data import DataFormatError

PIL = pytest.importorskip("PIL.Image")

SHARED = REAL_FRAMES
KITTI_DEMO = SHARED / "kitti_object_lidar_pointpillars_demo" / "val"


def _no_temp_files(folder: Path) -> bool:
    return not any(p.name.endswith(".tmp") for p in folder.iterdir())


# ---- depth PNGs -----------------------------------------------------------------------------------------------
def test_kitti_png_round_trip_invalid_rounding_and_clipping(tmp_path):
    depth = np.array([[0.0, 1.0, 2.5, 300.0], [np.nan, -1.0, 0.001, 10.0 + 1.4 / 256]], dtype=np.float32)
    path = tmp_path / "d.png"
    pd.write_kitti_depth(path, depth)
    raw = np.array(PIL.open(path))
    assert raw.dtype == np.uint16 and PIL.open(path).mode.startswith("I;16")
    # 0, NaN and negative are invalid (0); values are rounded; 300 m is clipped to 65534 (65535 = no measurement)
    np.testing.assert_array_equal(raw, [[0, 256, 640, 65534], [0, 0, 0, 2561]])
    back = pd.read_kitti_depth(path)
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, raw / 256.0)
    assert back[0, 0] == 0 and back[1, 0] == 0
    assert _no_temp_files(tmp_path)


@pytest.mark.parametrize("scale", [1000.0, 5000.0])
def test_depth_png_with_scale(tmp_path, scale):
    depth = torch.tensor([[0.0, 0.5], [1.234, 6.0]])
    pd.write_depth_png(tmp_path / "d.png", depth[None], scale)  # [1, H, W] tensors are accepted
    back = pd.read_depth(tmp_path / "d.png", scale)
    np.testing.assert_allclose(back, np.round(depth.numpy() * scale) / scale, atol=1e-6)


def test_depth_png_rejects_8bit_and_corrupt_files(tmp_path):
    PIL.fromarray(np.full((4, 4), 7, np.uint8)).save(tmp_path / "eight.png")
    with pytest.raises(DataFormatError, match=r"eight\.png.*8-bit"):
        pd.read_kitti_depth(tmp_path / "eight.png")
    pd.write_kitti_depth(tmp_path / "ok.png", np.ones((32, 32)))
    (tmp_path / "cut.png").write_bytes((tmp_path / "ok.png").read_bytes()[:60])
    with pytest.raises(DataFormatError, match=r"cut\.png.*not a readable image"):
        pd.read_kitti_depth(tmp_path / "cut.png")
    with pytest.raises(FileNotFoundError, match="missing.png"):
        pd.read_kitti_depth(tmp_path / "missing.png")
    with pytest.raises(ValueError, match="scale"):
        pd.read_depth(tmp_path / "ok.png", 0)


def test_depth_png_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "d.png"
    pd.write_kitti_depth(path, np.ones((3, 3)))
    before = path.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(PIL.Image, "save", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        pd.write_kitti_depth(path, np.full((3, 3), 2.0))
    assert path.read_bytes() == before and _no_temp_files(tmp_path)


def test_read_depth_pgm_16bit_big_endian_and_npy(tmp_path):
    vals = np.array([[0, 1000], [2500, 9823]], dtype=">u2")
    (tmp_path / "d.pgm").write_bytes(b"P5\n2 2\n65535\n" + vals.tobytes())
    np.testing.assert_allclose(pd.read_depth(tmp_path / "d.pgm", 1000.0), vals.astype(np.float32) / 1000)
    np.save(tmp_path / "d.npy", np.array([[1.5, -2.0]], np.float32))
    np.testing.assert_array_equal(pd.read_depth(tmp_path / "d.npy", 1.0), [[1.5, 0.0]])


# ---- RGB ------------------------------------------------------------------------------------------------------
def test_read_rgb_modes(tmp_path):
    rgba = np.random.default_rng(0).integers(0, 255, (5, 6, 4), dtype=np.uint8)
    PIL.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    out = pd.read_rgb(tmp_path / "a.png")
    assert out.shape == (5, 6, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, rgba[..., :3])
    PIL.fromarray(np.full((5, 6), 9, np.uint8)).save(tmp_path / "g.png")
    assert pd.read_rgb(tmp_path / "g.png").shape == (5, 6, 3)
    pd.write_kitti_depth(tmp_path / "depth.png", np.ones((5, 6)))
    with pytest.raises(DataFormatError, match="depth map"):
        pd.read_rgb(tmp_path / "depth.png")
    pd.write_rgb(tmp_path / "w.png", torch.full((3, 5, 6), 0.5))
    assert (pd.read_rgb(tmp_path / "w.png") == 128).all()


# ---- NYU h5 ---------------------------------------------------------------------------------------------------
def test_nyu_h5_round_trip_and_errors(tmp_path):
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (6, 8, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 9, (6, 8)).astype(np.float32)
    pd.write_nyu_h5(tmp_path / "f.h5", rgb, depth)
    with h5py.File(tmp_path / "f.h5") as f:  # the sparse-to-dense layout: channel-first RGB
        assert f["rgb"].shape == (3, 6, 8) and f["depth"].shape == (6, 8)
    r, d = pd.read_nyu_h5(tmp_path / "f.h5")
    np.testing.assert_array_equal(r, rgb)
    np.testing.assert_array_equal(d, depth)
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        f["rgb"] = rgb.transpose(2, 0, 1)
    with pytest.raises(DataFormatError, match=r"bad\.h5.*missing dataset.*depth"):
        pd.read_nyu_h5(tmp_path / "bad.h5")
    with h5py.File(tmp_path / "shape.h5", "w") as f:
        f["rgb"], f["depth"] = rgb.transpose(2, 0, 1), depth[:5]
    with pytest.raises(DataFormatError, match=r"shape\.h5.*does not match"):
        pd.read_nyu_h5(tmp_path / "shape.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(DataFormatError, match=r"junk\.h5.*HDF5"):
        pd.read_nyu_h5(tmp_path / "junk.h5")


def test_nyu_dataset_crop_and_intrinsics(tmp_path):
    pytest.importorskip("h5py")
    (tmp_path / "val" / "official").mkdir(parents=True)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    depth = (2.0 + u / 640.0).astype(np.float32)
    rgb = np.stack([u % 256, v % 256, np.zeros_like(u)], -1).astype(np.uint8)
    pd.write_nyu_h5(tmp_path / "val" / "official" / "00001.h5", rgb, depth)
    ds = pd.NYUv2H5(tmp_path)
    item = ds[0]
    assert item["rgb"].shape == (3, 228, 304) and item["depth"].shape == (1, 228, 304)
    assert item["name"].endswith("00001.h5")
    # a 3D point seen at full-resolution pixel coordinate u lands at (u - 0.5) / 2 - 8 in the crop
    K_full, K = torch.as_tensor(pd.NYU_INTRINSICS, dtype=torch.float32), item["intrinsics"]
    p = torch.tensor([[0.3, -0.2, 2.5]])
    uv_full, _ = pd.project(p, K_full)
    uv, _ = pd.project(p, K)
    torch.testing.assert_close(uv, (uv_full - 0.5) / 2 - torch.tensor([8.0, 6.0]), atol=1e-4, rtol=0)
    # the 2x2 average of depth sits at the block centre: column i of the crop holds full-res u = 2 (i + 8) + 0.5
    i = 100
    assert abs(float(item["depth"][0, 50, i]) - (2.0 + (2 * (i + 8) + 0.5) / 640.0)) < 1e-5
    raw = pd.NYUv2H5(tmp_path, crop=False)[0]
    assert raw["depth"].shape == (1, 480, 640)


# ---- intrinsics files and the RGB-D folder ----------------------------------------------------------------------
def test_read_intrinsics_variants(tmp_path):
    K = np.array([[500.0, 0, 320.5], [0, 501.0, 240.25], [0, 0, 1]])
    (tmp_path / "a.json").write_text(json.dumps({"fx": 500, "fy": 501, "cx": 320.5, "cy": 240.25}))
    (tmp_path / "rs.json").write_text(json.dumps({"fx": 500, "fy": 501, "x_offset": 320.5, "y_offset": 240.25}))
    (tmp_path / "k.json").write_text(json.dumps({"K": K.tolist()}))
    (tmp_path / "four.txt").write_text("500 501 320.5 240.25\n")
    (tmp_path / "nine.txt").write_text(" ".join(map(str, K.reshape(-1))))
    (tmp_path / "p.txt").write_text(" ".join(map(str, np.concatenate([K, K @ [[0.1], [0], [0]]], 1).reshape(-1))))
    for name in ("a.json", "rs.json", "k.json", "four.txt", "nine.txt", "p.txt"):
        np.testing.assert_allclose(pd.read_intrinsics(tmp_path / name), K, err_msg=name)
    (tmp_path / "bad.txt").write_text("1 2 3")
    with pytest.raises(DataFormatError, match=r"bad\.txt.*got 3"):
        pd.read_intrinsics(tmp_path / "bad.txt")
    (tmp_path / "bad.json").write_text(json.dumps({"fx": 1, "fy": 1, "cx": 0}))
    with pytest.raises(DataFormatError, match=r"bad\.json.*'cy'"):
        pd.read_intrinsics(tmp_path / "bad.json")
    (tmp_path / "neg.txt").write_text("-5 5 1 1")
    with pytest.raises(DataFormatError, match="pinhole"):
        pd.read_intrinsics(tmp_path / "neg.txt")


def _write_frame(folder: Path, rgb_name: str, depth_name: str, H=6, W=8, value=1.5, scale=1000.0):
    PIL.fromarray(np.full((H, W, 3), 100, np.uint8)).save(folder / rgb_name)
    pd.write_depth_png(folder / depth_name, np.full((H, W), value), scale)


def test_rgbd_folder_layouts(tmp_path):
    a = tmp_path / "a"
    (a / "rgb").mkdir(parents=True)
    (a / "depth").mkdir()
    for i in range(3):
        _write_frame(a, f"rgb/{i:05d}.png", f"depth/{i:05d}.png", value=1.0 + i)
    (a / "intrinsics.json").write_text(json.dumps({"fx": 10, "fy": 11, "cx": 3.5, "cy": 2.5, "depth_scale": 1000}))
    ds = pd.RGBDFolder(a)
    assert len(ds) == 3
    item = ds[2]
    assert item["rgb"].shape == (3, 6, 8) and item["depth"].shape == (1, 6, 8)
    assert abs(float(item["rgb"][0, 0, 0]) - 100 / 255) < 1e-6 and float(item["depth"][0, 0, 0]) == 3.0
    assert item["intrinsics"][1, 1] == 11 and item["name"] == "00002"
    # a flat RealSense-style folder: NNNNNN-color.png + NNNNNN-depth.png, camera_params.json
    b = tmp_path / "b"
    b.mkdir()
    for i in range(2):
        _write_frame(b, f"{i:06d}-color.png", f"{i:06d}-depth.png")
    (b / "camera_params.json").write_text(json.dumps({"fx": 10, "fy": 10, "x_offset": 3.5, "y_offset": 2.5}))
    ds = pd.RGBDFolder(b, depth_scale=1000.0)
    assert len(ds) == 2 and float(ds[1]["depth"][0, 3, 3]) == 1.5
    with pytest.raises(ValueError, match="depth_scale"):
        pd.RGBDFolder(b)
    with pytest.raises(ValueError, match="metres per unit"):
        pd.RGBDFolder(b, depth_scale=0.001)


def test_rgbd_folder_errors(tmp_path):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    _write_frame(tmp_path, "rgb/0.png", "depth/0.png")
    _write_frame(tmp_path, "rgb/1.png", "depth/2.png")
    K = np.eye(3)
    with pytest.raises(DataFormatError, match="without a partner"):
        pd.RGBDFolder(tmp_path, depth_scale=1000, intrinsics=K)
    (tmp_path / "depth" / "2.png").rename(tmp_path / "depth" / "1.png")
    pd.write_depth_png(tmp_path / "depth" / "1.png", np.ones((5, 8)), 1000)
    ds = pd.RGBDFolder(tmp_path, depth_scale=1000, intrinsics=K)
    with pytest.raises(DataFormatError, match=r"1\.png.*8x5.*8x6"):
        ds[1]
    with pytest.raises(FileNotFoundError, match="no intrinsics"):
        pd.RGBDFolder(tmp_path, depth_scale=1000)


@pytest.mark.parametrize("name, kwargs, size, depth_range", [
    ("ucn_demo_realsense", {"depth_scale": 1000.0}, (480, 640), (0.3, 10.0)),  # flat NNNNNN-color/-depth + json
    ("slambook2_rgbd/ch7", {"depth_scale": 5000.0, "intrinsics": [[520.9, 0, 325.1], [0, 521.0, 249.7], [0, 0, 1]]},
     (480, 640), (0.9, 11.0)),  # flat N.png + N_depth.png (TUM)
    ("slambook2_rgbd/ch5_rgbd", {"depth_scale": 1000.0, "intrinsics": [[518.0, 0, 325.5], [0, 519.0, 253.5],
                                                                       [0, 0, 1]]},
     (480, 640), (0.7, 10.0)),  # color/ + depth/ with 16-bit big-endian PGM
])
def test_rgbd_folder_reads_shared_sets(name, kwargs, size, depth_range):
    root = SHARED / name
    if not root.is_dir():
        pytest.skip(REAL_FRAMES_MISSING)
    ds = pd.RGBDFolder(root, **kwargs)
    item = ds[0]
    assert len(ds) >= 2 and item["rgb"].shape == (3, *size) and item["depth"].shape == (1, *size)
    valid = item["depth"][item["depth"] > 0]
    assert depth_range[0] < float(valid.min()) and float(valid.max()) < depth_range[1]


# ---- KITTI --------------------------------------------------------------------------------------------------------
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


# ---- COLMAP -------------------------------------------------------------------------------------------------------
def _rot_y(a: float) -> np.ndarray:
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _colmap_model() -> tuple:
    """Two cameras, two posed images, four points observed at their exact COLMAP projections."""
    cams = {1: pd.ColmapCamera(1, "PINHOLE", 64, 48, np.array([50.0, 52.0, 32.0, 24.0])),
            3: pd.ColmapCamera(3, "SIMPLE_PINHOLE", 40, 30, np.array([30.0, 20.0, 15.0]))}
    world = np.array([[0.1, 0.2, 3.0], [-0.4, 0.1, 4.0], [0.3, -0.3, 2.5], [0.05, 0.0, 5.0]])
    poses = {7: (_rot_y(0.1), np.array([0.1, -0.05, 0.2]), 1), 9: (_rot_y(-0.2), np.array([-0.3, 0.0, 0.5]), 3)}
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


def _assert_models_equal(a: pd.ColmapModel, b: pd.ColmapModel) -> None:
    assert a.cameras.keys() == b.cameras.keys() and a.images.keys() == b.images.keys()
    for k in a.cameras:
        assert (a.cameras[k].model, a.cameras[k].width, a.cameras[k].height) == \
            (b.cameras[k].model, b.cameras[k].width, b.cameras[k].height)
        np.testing.assert_array_equal(a.cameras[k].params, b.cameras[k].params)
    for k in a.images:
        x, y = a.images[k], b.images[k]
        assert (x.name, x.camera_id) == (y.name, y.camera_id)
        for f in ("qvec", "tvec", "xys", "point3D_ids"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    for f in ("ids", "xyz", "rgb", "error"):
        np.testing.assert_array_equal(getattr(a.points3D, f), getattr(b.points3D, f))
    for ta, tb in zip(a.points3D.tracks, b.points3D.tracks):
        np.testing.assert_array_equal(ta, tb)


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_round_trip_and_known_projection(tmp_path, binary):
    model, world, poses = _colmap_model()
    pd.write_colmap_model(tmp_path, model, binary=binary)
    assert (tmp_path / ("images.bin" if binary else "images.txt")).is_file()
    back = pd.read_colmap_model(tmp_path)
    _assert_models_equal(model, back)
    for iid, (R, t, cid) in poses.items():
        view = pd.colmap_image_points(back, iid)
        assert view.points.shape == (4, 3) and view.size == (back.cameras[cid].height, back.cameras[cid].width)
        np.testing.assert_allclose(view.points, world @ R.T + t, rtol=1e-6)  # world -> camera frame
        # converted intrinsics: cx, cy shifted by -0.5 (COLMAP's first pixel centre is at (0.5, 0.5))
        assert view.intrinsics[0, 2] == back.cameras[cid].params[-2] - 0.5
        uv, z = pd.project(torch.from_numpy(view.points).double(), torch.from_numpy(view.intrinsics))
        np.testing.assert_allclose(uv.numpy(), view.uv, atol=1e-4)
        # ... so each point lands in the pixel COLMAP observed it in: (floor(x), floor(y)) in COLMAP terms
        obs = back.images[iid].xys[:4]
        np.testing.assert_array_equal(pd.pixel_index(uv).numpy(), np.floor(obs).astype(np.int64))
    assert pd.colmap_image_points(back, "img_9.jpg").name == "img_9.jpg"
    assert pd.colmap_image_points(back, np.int64(9)).name == "img_9.jpg"
    assert len(pd.colmap_image_points(back, 7, max_error=0.6).points) == 2


def test_colmap_header_comment_written_in_full(tmp_path):
    model, _, _ = _colmap_model()
    pd.write_colmap_model(tmp_path, model)
    head = (tmp_path / "images.txt").read_text().splitlines()[:4]
    assert head[1].startswith("#   IMAGE_ID") and head[2].startswith("#   POINTS2D") and "Number of images: 2" in head[3]  # noqa: E501 (one message or literal, kept greppable)


def test_colmap_prefers_binary_and_validates(tmp_path):
    model, _, _ = _colmap_model()
    pd.write_colmap_model(tmp_path, model, binary=True)
    model.cameras[1].params = np.array([1.0, 1.0, 1.0, 1.0])
    pd.write_colmap_model(tmp_path, model)  # a different text model beside the binary one
    assert pd.read_colmap_model(tmp_path).cameras[1].params[0] == 50.0
    with pytest.raises(FileNotFoundError, match="no complete COLMAP model"):
        pd.read_colmap_model(tmp_path / "nowhere")


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_missing_camera_and_point(tmp_path, binary):
    model, _, _ = _colmap_model()
    model.images[9].camera_id = 42
    pd.write_colmap_model(tmp_path, model, binary=binary)
    with pytest.raises(DataFormatError, match=r"images\.(bin|txt).*image 9 .*camera 42"):
        pd.read_colmap_model(tmp_path)
    model, _, _ = _colmap_model()
    model.images[7].point3D_ids[2] = 555
    pd.write_colmap_model(tmp_path, model, binary=binary)
    with pytest.raises(DataFormatError, match=r"images\.(bin|txt).*555"):
        pd.read_colmap_model(tmp_path)


def test_colmap_corrupt_binary(tmp_path):
    model, _, _ = _colmap_model()
    pd.write_colmap_model(tmp_path, model, binary=True)
    full = (tmp_path / "images.bin").read_bytes()
    (tmp_path / "images.bin").write_bytes(full[:-10])
    with pytest.raises(DataFormatError, match=r"images\.bin: truncated"):
        pd.read_colmap_model(tmp_path)
    (tmp_path / "images.bin").write_bytes(full + b"\0" * 7)
    with pytest.raises(DataFormatError, match=r"images\.bin: 7 unexpected bytes"):
        pd.read_colmap_model(tmp_path)
    (tmp_path / "images.bin").write_bytes(full)
    cams = bytearray((tmp_path / "cameras.bin").read_bytes())
    cams[12:16] = struct.pack("<i", 99)  # the first camera's model id
    (tmp_path / "cameras.bin").write_bytes(bytes(cams))
    with pytest.raises(DataFormatError, match=r"cameras\.bin.*unknown model id 99"):
        pd.read_colmap_model(tmp_path)
    (tmp_path / "cameras.bin").write_bytes(struct.pack("<Q", 10 ** 12))
    with pytest.raises(DataFormatError, match=r"cameras\.bin: truncated"):
        pd.read_colmap_model(tmp_path)


def test_colmap_corrupt_text(tmp_path):
    model, _, _ = _colmap_model()
    pd.write_colmap_model(tmp_path, model)
    text = (tmp_path / "points3D.txt").read_text().splitlines()
    (tmp_path / "points3D.txt").write_text("\n".join(text[:-1]) + "\n")  # the last point is gone
    with pytest.raises(DataFormatError, match=r"points3D\.txt.*says 4 points.*holds 3"):
        pd.read_colmap_model(tmp_path)
    pd.write_colmap_model(tmp_path, model)
    cams = (tmp_path / "cameras.txt").read_text().replace("PINHOLE 64 48 50.0 52.0 32.0 24.0", "PINHOLE 64 48 50.0 52.0")  # noqa: E501 (one message or literal, kept greppable)
    (tmp_path / "cameras.txt").write_text(cams)
    with pytest.raises(DataFormatError, match=r"cameras\.txt: line \d+: camera 1 model PINHOLE needs 4 parameters"):
        pd.read_colmap_model(tmp_path)


def test_colmap_distortion_models(tmp_path):
    model, _, _ = _colmap_model()
    model.cameras[1] = pd.ColmapCamera(1, "OPENCV", 64, 48, np.array([50.0, 52, 32, 24, -0.1, 0.01, 0, 0]))
    with pytest.raises(ValueError, match=r"camera 1 uses model OPENCV .*image_undistorter"):
        pd.colmap_image_points(model, 7)
    model.cameras[1] = pd.ColmapCamera(1, "OPENCV_FISHEYE", 64, 48, np.zeros(8))
    with pytest.raises(ValueError, match="OPENCV_FISHEYE .*fisheye"):
        pd.colmap_image_points(model, 7)
    model.cameras[3] = pd.ColmapCamera(3, "SIMPLE_RADIAL", 40, 30, np.array([30.0, 20.0, 15.0, 0.0]))
    view = pd.colmap_image_points(model, 9)  # zero distortion is a pinhole
    np.testing.assert_allclose(view.intrinsics, [[30, 0, 19.5], [0, 30, 14.5], [0, 0, 1]])


# ---- PLY ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("binary", [False, True], ids=["ascii", "binary"])
def test_ply_round_trip(tmp_path, binary):
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    col = rng.integers(0, 255, (50, 3), dtype=np.uint8)
    conf = rng.uniform(size=50).astype(np.float32)
    pd.write_ply(tmp_path / "c.ply", torch.from_numpy(pts), col, {"confidence": conf}, binary=binary)
    assert (tmp_path / "c.ply").read_bytes().startswith(b"ply\nformat " + (b"binary_little_endian" if binary
                                                                         else b"ascii"))
    back = pd.read_ply(tmp_path / "c.ply")
    np.testing.assert_array_equal(back.points, pts)
    np.testing.assert_array_equal(back.colors, col)
    np.testing.assert_array_equal(back.properties["confidence"], conf)
    pd.write_ply(tmp_path / "p.ply", pts, binary=binary)
    assert pd.read_ply(tmp_path / "p.ply").colors is None
    pd.write_ply(tmp_path / "e.ply", np.zeros((0, 3)), binary=binary)
    assert pd.read_ply(tmp_path / "e.ply").points.shape == (0, 3)
    assert _no_temp_files(tmp_path)


def test_ply_foreign_files(tmp_path):
    # big-endian doubles with the columns in another order, and a face element before the vertices
    header = (b"ply\nformat binary_big_endian 1.0\ncomment from elsewhere\nelement face 1\n"
              b"property list uchar int vertex_indices\nelement vertex 2\nproperty double z\nproperty double x\n"
              b"property double y\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    face = struct.pack(">B3i", 3, 0, 1, 0)
    verts = struct.pack(">3d3B", 3.0, 1.0, 2.0, 1, 2, 3) + struct.pack(">3d3B", 6.0, 4.0, 5.0, 4, 5, 6)
    (tmp_path / "be.ply").write_bytes(header + face + verts)
    back = pd.read_ply(tmp_path / "be.ply")
    np.testing.assert_array_equal(back.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(back.colors, [[1, 2, 3], [4, 5, 6]])
    mesh = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (tmp_path / "mesh.ply").write_bytes(mesh)
    assert pd.read_ply(tmp_path / "mesh.ply").points.shape == (3, 3)


def test_ply_corrupt(tmp_path):
    def rejects(name, data, match):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(DataFormatError, match=match):
            pd.read_ply(tmp_path / name)

    ascii_ply, xyz = b"ply\nformat ascii 1.0\n", b"property float x\nproperty float y\nproperty float z\nend_header\n"
    rejects("magic.ply", b"PLX\nformat ascii 1.0\nend_header\n", r"magic\.ply: not a PLY file")
    pd.write_ply(tmp_path / "b.ply", np.ones((10, 3)))
    rejects("cut.ply", (tmp_path / "b.ply").read_bytes()[:-5], r"cut\.ply: truncated")
    rejects("cols.ply", ascii_ply + b"element vertex 2\n" + xyz + b"1 2 3\n4 5\n",
            r"cols\.ply: vertex 1: expected 3 values")
    rejects("few.ply", ascii_ply + b"element vertex 3\n" + xyz + b"1 2 3\n", r"few\.ply: truncated.*3 vertices")
    rejects("nox.ply", ascii_ply + b"element vertex 1\nproperty float y\nproperty float z\nend_header\n1 2\n",
            r"nox\.ply: vertex element has no 'x'")
    rejects("hdr.ply", ascii_ply + b"element vertex 1\nproperty float x\n", r"hdr\.ply.*end_header")


# ---- issue 14: sensor conventions, TUM and ScanNet layouts, depth of another resolution ----------------------------
def _png16(path: Path, raw: np.ndarray) -> None:
    PIL.fromarray(raw.astype(np.uint16)).save(path)


def test_depth_invalid_values_and_max_depth(tmp_path):
    raw = np.array([[0, 300, 65535], [1000, 20000, 65534]], np.uint16)
    _png16(tmp_path / "k.png", raw)
    d = pd.read_depth(tmp_path / "k.png", 1000.0)  # 65535 is Kinect's "no measurement": invalid by default
    np.testing.assert_allclose(d, [[0, 0.3, 0], [1.0, 20.0, 65.534]], rtol=1e-6)
    np.testing.assert_allclose(pd.read_depth(tmp_path / "k.png", 1000.0, max_depth=10.0),
                               [[0, 0.3, 0], [1.0, 0, 0]], rtol=1e-6)
    assert pd.read_depth(tmp_path / "k.png", 1000.0, invalid=())[0, 2] == np.float32(65.535)
    assert pd.read_depth(tmp_path / "k.png", 1000.0, invalid=(300,))[0, 1] == 0
    with pytest.raises(ValueError, match="max_depth must be > 0"):
        pd.read_depth(tmp_path / "k.png", 1000.0, max_depth=0)


def test_depth_conventions_table():
    assert set(pd.DEPTH_CONVENTIONS) >= {"kinect", "7scenes", "tum", "kitti", "scannet", "arkit", "realsense"}
    assert pd.depth_convention("TUM")["scale"] == 5000 and pd.depth_convention("7-Scenes")["invalid"] == (65535,)
    assert pd.depth_convention("kitti")["scale"] == 256 and pd.depth_convention("arkit")["max_depth"] == 5.0
    with pytest.raises(ValueError, match="unknown sensor 'lidarx'"):
        pd.depth_convention("lidarx")


def test_complex_npy_depth_is_refused(tmp_path):
    np.save(tmp_path / "c.npy", np.ones((4, 5), np.complex64))
    with pytest.raises(DataFormatError, match="real numbers, got dtype complex64"):
        pd.read_depth(tmp_path / "c.npy", 1.0)


def test_written_files_are_0644(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        pd.write_depth_png(tmp_path / "d.png", np.ones((3, 4)), 1000)
        pd.write_rgb(tmp_path / "c.png", np.zeros((3, 4, 3), np.uint8))
        pd.write_ply(tmp_path / "p.ply", np.zeros((2, 3), np.float32))
    finally:
        os.umask(old)
    for name in ("d.png", "c.png", "p.ply"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_read_intrinsics_4x4_and_bad_json_values(tmp_path):
    (tmp_path / "intrinsic_color.txt").write_text("1170.2 0 647.8 0\n0 1170.2 483.8 0\n0 0 1 0\n0 0 0 1\n")
    K = pd.read_intrinsics(tmp_path / "intrinsic_color.txt")
    assert K[0, 0] == 1170.2 and K[1, 2] == 483.8 and K.shape == (3, 3)
    (tmp_path / "k.json").write_text(json.dumps({"fx": "wide", "fy": 1, "cx": 1, "cy": 1}))
    with pytest.raises(DataFormatError, match="'fx' must be a number"):
        pd.read_intrinsics(tmp_path / "k.json")
    (tmp_path / "b.txt").write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(DataFormatError, match="not a text or JSON file"):
        pd.read_intrinsics(tmp_path / "b.txt")


def _tum_sequence(root: Path, stamps_rgb, stamps_depth, H=6, W=8):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i, t in enumerate(stamps_rgb):
        PIL.fromarray(np.full((H, W, 3), 10 * i, np.uint8)).save(root / "rgb" / f"{t:.6f}.png")
    for i, t in enumerate(stamps_depth):
        _png16(root / "depth" / f"{t:.6f}.png", np.full((H, W), 5000 * (i + 1)))  # i + 1 metres at /5000
    (root / "rgb.txt").write_text("# color images\n# timestamp filename\n"
                                  + "".join(f"{t:.6f} rgb/{t:.6f}.png\n" for t in stamps_rgb))
    (root / "depth.txt").write_text("# depth maps\n" + "".join(f"{t:.6f} depth/{t:.6f}.png\n" for t in stamps_depth))


def test_tum_pairs_rgb_and_depth_by_nearest_timestamp(tmp_path):
    # colour at 30 Hz, depth offset by a few ms and one depth frame missing; the first colour frame has no partner
    rgb_t = [100.000, 100.033, 100.067, 100.100]
    depth_t = [100.040, 100.070, 100.104]
    root = tmp_path / "rgbd_dataset_freiburg2_desk"
    _tum_sequence(root, rgb_t, depth_t)
    assert pd.is_tum_folder(root) and not pd.is_tum_folder(tmp_path)
    ds = pd.TUMRGBD(root)
    assert [ds.names[i] for i in range(len(ds))] == ["100.033000", "100.067000", "100.100000"]
    item = ds[0]
    assert float(item["depth"][0, 0, 0]) == 1.0 and abs(float(item["rgb"][0, 0, 0]) - 10 / 255) < 1e-6
    assert item["intrinsics"][0, 0] == pytest.approx(520.9)  # freiburg2 from the folder's name
    assert pd.associate([1.0, 2.0], [1.5]) == []  # 0.5 s apart: no pair within 0.02 s
    assert pd.associate([1.0, 1.01], [1.009]) == [(1, 0)]  # the closer one wins


def test_tum_associations_file_either_order_and_errors(tmp_path):
    root = tmp_path / "seq"
    _tum_sequence(root, [5.0, 6.0], [5.001, 6.001])
    (root / "rgb.txt").unlink()
    (root / "associations.txt").write_text("6.001 depth/6.001000.png 6.000000 rgb/6.000000.png\n"
                                           "5.000000 rgb/5.000000.png 5.001 depth/5.001000.png\n")
    (root / "intrinsics.json").write_text(json.dumps({"fx": 10, "fy": 10, "cx": 3.5, "cy": 2.5}))
    ds = pd.TUMRGBD(root)
    assert len(ds) == 2 and ds.depth_scale == 5000 and float(ds[0]["depth"][0, 0, 0]) == 2.0
    assert ds[0]["intrinsics"][0, 0] == 10
    (root / "associations.txt").write_text("5.0 rgb/5.000000.png 5.001 depth/missing.png\n")
    with pytest.raises(DataFormatError, match="1 listed file\\(s\\) missing"):
        pd.TUMRGBD(root)
    (root / "associations.txt").write_text("five rgb/5.000000.png 5.001 depth/5.001000.png\n")
    with pytest.raises(DataFormatError, match="line 1: expected a timestamp"):
        pd.TUMRGBD(root)
    (root / "associations.txt").unlink()
    (root / "intrinsics.json").unlink()
    with pytest.raises(DataFormatError, match="not a TUM RGB-D folder"):
        pd.TUMRGBD(root)


def test_tum_fr1_rpy_from_its_readme():
    root = SHARED / "tum_fr1_rpy"
    if not root.is_dir():
        pytest.skip(REAL_FRAMES_MISSING)
    from pointfusion.evaluate import open_frames

    frames, protocol = open_frames(f"rgbd:{root}")
    assert len(frames) == 70 and protocol == "nyu"
    item = frames[0]
    assert item["rgb"].shape == (3, 480, 640) and item["depth"].shape == (1, 480, 640)
    valid = item["depth"][item["depth"] > 0]
    assert 0.5 < float(valid.min()) and float(valid.max()) < 4.0 and 0.6 < valid.numel() / (480 * 640) < 0.9
    assert item["intrinsics"][0, 0] == pytest.approx(517.3) and item["intrinsics"][1, 2] == pytest.approx(255.3)


def test_depth_of_another_resolution_is_read_on_its_own_grid(tmp_path):
    """ARKit-style: a 4x smaller depth map of the same field of view; the frame comes at the depth resolution with
    the colour intrinsics scaled, and the colour image resampled so that its left/right halves stay put."""
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, 32:] = 255
    PIL.fromarray(rgb).save(tmp_path / "rgb" / "0.png")
    pd.write_depth_png(tmp_path / "depth" / "0.png", np.full((12, 16), 2.0), 1000)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    item = pd.RGBDFolder(tmp_path, depth_scale=1000, intrinsics=K)[0]
    assert item["rgb"].shape == (3, 12, 16) and item["depth"].shape == (1, 12, 16)
    np.testing.assert_allclose(item["intrinsics"].numpy(), [[15, 0, 7.5], [0, 15, 5.5], [0, 0, 1]], atol=1e-6)
    assert float(item["rgb"][:, :, :8].max()) < 0.01 and float(item["rgb"][:, :, 8:].min()) > 0.99
    # identity resampling
    img = torch.rand(3, 6, 8)
    torch.testing.assert_close(pd.resample_to_camera(img, K, K, (6, 8)), img, atol=1e-5, rtol=0)


def test_scannet_folder(tmp_path):
    root = tmp_path / "scene0000_00"
    for d in ("color", "depth", "intrinsic", "pose"):
        (root / d).mkdir(parents=True)
    H, W, h, w = 64, 80, 32, 40
    for i in range(2):
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[:, W // 2:] = 200
        PIL.fromarray(rgb).save(root / "color" / f"{i}.jpg", quality=95)
        pd.write_depth_png(root / "depth" / f"{i}.png", np.full((h, w), 1.5 + i), 1000)
    (root / "intrinsic" / "intrinsic_color.txt").write_text("70 0 39.5 0\n0 70 31.5 0\n0 0 1 0\n0 0 0 1\n")
    (root / "intrinsic" / "intrinsic_depth.txt").write_text("36 0 19.5 0\n0 36 15.5 0\n0 0 1 0\n0 0 0 1\n")
    assert pd.is_scannet_folder(root)
    from pointfusion.evaluate import open_frames

    frames, _ = open_frames(f"rgbd:{root}")
    item = frames[1]
    assert item["rgb"].shape == (3, h, w) and float(item["depth"][0, 0, 0]) == 2.5
    assert item["intrinsics"][0, 0] == 36 and item["name"] == "1"
    assert float(item["rgb"][:, :, :18].max()) < 0.1 and float(item["rgb"][:, :, 22:].min()) > 0.7
