"""Image files of pointfusion.data (pointfusion/data/images.py): depth PNG/PGM/npy and colour images, read and
written on tiny valid and corrupt files in tmp_path, and the per-sensor depth conventions."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from pointfusion import data as pd
from pointfusion.data import DataFormatError

from data_cases import no_temp_files, write_png16

PIL = pytest.importorskip("PIL.Image")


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
    assert no_temp_files(tmp_path)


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
    assert path.read_bytes() == before and no_temp_files(tmp_path)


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


# ---- invalid values, sensor conventions, written files -------------------------------------------------------
def test_depth_invalid_values_and_max_depth(tmp_path):
    raw = np.array([[0, 300, 65535], [1000, 20000, 65534]], np.uint16)
    write_png16(tmp_path / "k.png", raw)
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
