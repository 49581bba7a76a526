"""RGB-D datasets of pointfusion.data: intrinsics files, RGB-D folders (RealSense/Kinect layouts, TUM RGB-D,
ScanNet, depth of another resolution) and NYU h5 files, on tiny valid and corrupt files in tmp_path and, where
present, the real frames of docs/data.md."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pointfusion import data as pd
from pointfusion.data import DataFormatError

from data_cases import write_png16
from samples import REAL_FRAMES, REAL_FRAMES_MISSING

PIL = pytest.importorskip("PIL.Image")


# ---- intrinsics files ---------------------------------------------------------------------------------------------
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


# ---- RGB-D folders ----------------------------------------------------------------------------------------------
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
    root = REAL_FRAMES / name
    if not root.is_dir():
        pytest.skip(REAL_FRAMES_MISSING)
    ds = pd.RGBDFolder(root, **kwargs)
    item = ds[0]
    assert len(ds) >= 2 and item["rgb"].shape == (3, *size) and item["depth"].shape == (1, *size)
    valid = item["depth"][item["depth"] > 0]
    assert depth_range[0] < float(valid.min()) and float(valid.max()) < depth_range[1]


# ---- TUM RGB-D, ScanNet, depth of another resolution ----------------------------------------------------------
def _tum_sequence(root: Path, stamps_rgb, stamps_depth, H=6, W=8):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i, t in enumerate(stamps_rgb):
        PIL.fromarray(np.full((H, W, 3), 10 * i, np.uint8)).save(root / "rgb" / f"{t:.6f}.png")
    for i, t in enumerate(stamps_depth):
        write_png16(root / "depth" / f"{t:.6f}.png", np.full((H, W), 5000 * (i + 1)))  # i + 1 metres at /5000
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
    root = REAL_FRAMES / "tum_fr1_rpy"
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
