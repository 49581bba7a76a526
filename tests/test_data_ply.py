"""PLY point files of pointfusion.data: ASCII and binary round trips, foreign layouts and corrupt files."""
from __future__ import annotations

import struct

import numpy as np
import pytest
import torch

from pointfusion import data as pd
from pointfusion.data import DataFormatError

from data_cases import no_temp_files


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
    assert no_temp_files(tmp_path)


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
