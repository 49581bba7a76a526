"""COLMAP models of pointfusion.data: text and binary round trips with known projections (the model of
tests/data_cases.py), missing references, corrupt files and distortion models."""
from __future__ import annotations

import struct

import numpy as np
import pytest
import torch

from pointfusion import data as pd
from pointfusion.data import DataFormatError

from data_cases import colmap_model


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
    model, world, poses = colmap_model()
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
    model, _, _ = colmap_model()
    pd.write_colmap_model(tmp_path, model)
    head = (tmp_path / "images.txt").read_text().splitlines()[:4]
    assert head[1].startswith("#   IMAGE_ID") and head[2].startswith("#   POINTS2D") and "Number of images: 2" in head[3]  # noqa: E501 (one message or literal, kept greppable)


def test_colmap_prefers_binary_and_validates(tmp_path):
    model, _, _ = colmap_model()
    pd.write_colmap_model(tmp_path, model, binary=True)
    model.cameras[1].params = np.array([1.0, 1.0, 1.0, 1.0])
    pd.write_colmap_model(tmp_path, model)  # a different text model beside the binary one
    assert pd.read_colmap_model(tmp_path).cameras[1].params[0] == 50.0
    with pytest.raises(FileNotFoundError, match="no complete COLMAP model"):
        pd.read_colmap_model(tmp_path / "nowhere")


@pytest.mark.parametrize("binary", [False, True], ids=["text", "binary"])
def test_colmap_missing_camera_and_point(tmp_path, binary):
    model, _, _ = colmap_model()
    model.images[9].camera_id = 42
    pd.write_colmap_model(tmp_path, model, binary=binary)
    with pytest.raises(DataFormatError, match=r"images\.(bin|txt).*image 9 .*camera 42"):
        pd.read_colmap_model(tmp_path)
    model, _, _ = colmap_model()
    model.images[7].point3D_ids[2] = 555
    pd.write_colmap_model(tmp_path, model, binary=binary)
    with pytest.raises(DataFormatError, match=r"images\.(bin|txt).*555"):
        pd.read_colmap_model(tmp_path)


def test_colmap_corrupt_binary(tmp_path):
    model, _, _ = colmap_model()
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
    model, _, _ = colmap_model()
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
    model, _, _ = colmap_model()
    model.cameras[1] = pd.ColmapCamera(1, "OPENCV", 64, 48, np.array([50.0, 52, 32, 24, -0.1, 0.01, 0, 0]))
    with pytest.raises(ValueError, match=r"camera 1 uses model OPENCV .*image_undistorter"):
        pd.colmap_image_points(model, 7)
    model.cameras[1] = pd.ColmapCamera(1, "OPENCV_FISHEYE", 64, 48, np.zeros(8))
    with pytest.raises(ValueError, match="OPENCV_FISHEYE .*fisheye"):
        pd.colmap_image_points(model, 7)
    model.cameras[3] = pd.ColmapCamera(3, "SIMPLE_RADIAL", 40, 30, np.array([30.0, 20.0, 15.0, 0.0]))
    view = pd.colmap_image_points(model, 9)  # zero distortion is a pinhole
    np.testing.assert_allclose(view.intrinsics, [[30, 0, 19.5], [0, 30, 14.5], [0, 0, 1]])
