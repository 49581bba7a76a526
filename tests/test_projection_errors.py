"""Errors of pointfusion.ops.project_points / scale_intrinsics / sparse_depth: registered kernels and every
error message of the raw ops, the wrappers and the fake kernels (tests/op_tester.py), the image_size argument,
scale_intrinsics' arguments, the CUDA device checks and unchecked values, and the accelerator path of the value
checks (one host transfer, one read-back)."""
from __future__ import annotations

import pytest
import torch

import pointfusion
from pointfusion.ops import project_points, scale_intrinsics, sparse_depth

from conftest import CUDA_SKIP
from op_tester import ErrorCase, OpErrorTester, OpSpec
from samples import camera, scene_points

PROJECT = torch.ops.pointfusion.project_points.default
SPARSE = torch.ops.pointfusion.sparse_depth.default


# ---- project_points, sparse_depth: registration and every error message ---------------------------------------
def _pk(B=1, N=5, dtype=torch.float32):
    return scene_points(B, N, dtype=dtype), camera(4, 4, dtype=dtype)


PROJECT_ERRORS = [
    ErrorCase(lambda: (torch.rand(1, 5, 2), camera(4, 4), None, None, 4, 4),
              RuntimeError, r"points must be \[B, N, 3\]"),
    ErrorCase(lambda: (torch.rand(5, 3), camera(4, 4), None, None, 4, 4), RuntimeError, r"points must be \[B, N, 3\]"),
    ErrorCase(lambda: (torch.rand(1, 5, 3).half(), camera(4, 4).half(), None, None, 4, 4), RuntimeError,
              "points must be float32 or float64"),
    ErrorCase(lambda: (_pk()[0], torch.eye(4), None, None, 4, 4), RuntimeError,
              r"intrinsics must be \[3, 3\] or \[B, 3, 3\] with B = 1, got \[4, 4\]"),
    ErrorCase(lambda: (_pk(2)[0], torch.eye(3).expand(3, 3, 3), None, None, 4, 4), RuntimeError,
              r"intrinsics must be \[3, 3\] or \[B, 3, 3\] with B = 2, got \[3, 3, 3\]"),
    ErrorCase(lambda: (_pk()[0], _pk()[1].double(), None, None, 4, 4), RuntimeError,
              "points and intrinsics must have the same dtype"),
    ErrorCase(lambda: (*_pk(), torch.eye(3), None, 4, 4), RuntimeError, r"extrinsics must be \[4, 4\] or \[B, 4, 4\]"),
    ErrorCase(lambda: (*_pk(), torch.eye(4).double(), None, 4, 4), RuntimeError,
              "points and extrinsics must have the same dtype"),
    ErrorCase(lambda: (*_pk(), None, torch.tensor([5], dtype=torch.int32), 4, 4),
              RuntimeError, "lengths must be int64"),
    ErrorCase(lambda: (*_pk(2), None, torch.tensor([5]), 4, 4),
              RuntimeError, r"lengths must be \[B\] = \[2\], got \[1\]"),
    ErrorCase(lambda: (*_pk(), None, None, 0, 4), ValueError, r"image_size \(H, W\) must be positive, got \(0, 4\)"),
    ErrorCase(lambda: (*_pk(), None, None, 4, -2), ValueError, r"image_size \(H, W\) must be positive, got \(4, -2\)"),
    ErrorCase(lambda: (*_pk(), None, torch.tensor([6]), 4, 4), ValueError,
              r"lengths must lie in \[0, N\] = \[0, 5\], got values in \[6, 6\]", reads_values=True),
    ErrorCase(lambda: (_pk()[0], torch.zeros(3, 3), None, None, 4, 4), ValueError,
              "intrinsics must be invertible, got a singular matrix 0", reads_values=True),
    ErrorCase(lambda: (_pk(2)[0], torch.stack([camera(4, 4), camera(4, 4) * torch.tensor([1.0, 0, 1]).view(3, 1)]),
                       None, None, 4, 4), ValueError, "intrinsics must be invertible, got a singular matrix 1",
              reads_values=True),
    ErrorCase(lambda: (_pk()[0], camera(4, 4) * float("nan"), None, None, 4, 4), ValueError,
              "intrinsics must be finite, got a non-finite entry in matrix 0", reads_values=True),
    ErrorCase(lambda: (*_pk(), torch.eye(4) * float("inf"), None, 4, 4),
              ValueError, "extrinsics must be finite", reads_values=True),
]
SPARSE_ERRORS = [
    ErrorCase(lambda: (torch.zeros(5, dtype=torch.int64), torch.rand(5), 2, 2, "min"),
              RuntimeError, r"pix must be \[B, N\]"),
    ErrorCase(lambda: (torch.zeros(1, 5, dtype=torch.int32), torch.rand(1, 5), 2, 2, "min"),
              RuntimeError, "pix must be int64"),
    ErrorCase(lambda: (torch.zeros(1, 5, dtype=torch.int64), torch.rand(1, 4), 2, 2, "min"), RuntimeError,
              r"depth must be \[B, N\] = \[1, 5\] like pix, got \[1, 4\]"),
    ErrorCase(lambda: (torch.zeros(1, 5, dtype=torch.int64), torch.rand(1, 5).half(), 2, 2, "min"), RuntimeError,
              "depth must be float32 or float64"),
    ErrorCase(lambda: (torch.zeros(1, 5, dtype=torch.int64), torch.rand(1, 5), 2, 0, "min"), ValueError,
              r"image_size \(H, W\) must be positive, got \(2, 0\)"),
    ErrorCase(lambda: (torch.zeros(1, 5, dtype=torch.int64), torch.rand(1, 5), 2, 2, "max"), ValueError,
              "reduce must be 'min' or 'mean', got 'max'"),
    ErrorCase(lambda: (torch.tensor([[0, 4, -1]]), torch.rand(1, 3), 2, 2, "min"), ValueError,
              r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[-1, 4\]", reads_values=True),
    ErrorCase(lambda: (torch.tensor([[0, -2]]), torch.rand(1, 2), 2, 2, "mean"), ValueError,
              r"pix must lie in \[-1, H\*W\) = \[-1, 4\), got values in \[-2, 0\]", reads_values=True),
]


class TestProjectPointsOp(OpErrorTester):  # registered kernels and every error message (tests/op_tester.py)
    spec = OpSpec(name="project_points", kernels=("CPU", "Meta", "Autograd"), errors=PROJECT_ERRORS,
                  error_call=lambda p, K, E, L, H, W: project_points(p, K, (H, W), extrinsics=E, lengths=L))


class TestSparseDepthOp(OpErrorTester):
    spec = OpSpec(name="sparse_depth", kernels=("CPU", "Meta", "Autograd"), errors=SPARSE_ERRORS,
                  error_call=lambda pix, d, H, W, reduce: sparse_depth(pix, d, (H, W), reduce=reduce))


def test_projection_image_size_argument():
    with pytest.raises(ValueError, match=r"pointfusion::project_points: image_size must be \(H, W\), got 5"):
        project_points(*_pk(), 5)
    with pytest.raises(ValueError, match=r"pointfusion::sparse_depth: image_size must be \(H, W\)"):
        sparse_depth(torch.zeros(1, 2, dtype=torch.int64), torch.ones(1, 2), (1, 2, 3))
    assert project_points(*_pk(), torch.Size([4, 4])).pix.shape == (1, 5)


@CUDA_SKIP
@pytest.mark.cuda
def test_projection_cuda_errors_and_validation():
    p, K = scene_points(1, 5, device="cuda"), camera(4, 4, device="cuda")
    with pytest.raises(RuntimeError, match="points and intrinsics must be on the same device"):
        PROJECT(p, K.cpu(), None, None, 4, 4)
    with pytest.raises(RuntimeError, match="lengths must be on cuda"):
        PROJECT(p, K, None, torch.tensor([5]), 4, 4)
    with pytest.raises(ValueError, match="intrinsics must be invertible, got a singular matrix 0"):
        project_points(p, torch.zeros_like(K), (4, 4))
    with pytest.raises(ValueError, match="intrinsics must be finite"):
        project_points(p, K * float("nan"), (4, 4))
    with pytest.raises(ValueError, match=r"lengths must lie in \[0, N\]"):
        project_points(p, K, (4, 4), lengths=torch.tensor([7], device="cuda"))
    pix = torch.tensor([[0, 3, 16, -5]], device="cuda")
    depth = torch.ones(1, 4, device="cuda")
    with pytest.raises(ValueError, match=r"pix must lie in \[-1, H\*W\) = \[-1, 16\), got values in \[-5, 16\]"):
        sparse_depth(pix, depth, (4, 4))
    with pytest.raises(RuntimeError, match="pix and depth must be on the same device"):
        SPARSE(pix, depth.cpu(), 4, 4, "min")
    with pointfusion.value_checks(False):  # unchecked out-of-range values are treated as -1, never out of bounds
        for reduce in ("min", "mean"):
            dm, mask = sparse_depth(pix, depth, (4, 4), reduce=reduce)
            want = sparse_depth(torch.tensor([[0, 3, -1, -1]]), depth.cpu(), (4, 4), reduce=reduce)
            assert torch.equal(dm.cpu(), want.depth_map) and torch.equal(mask.cpu(), want.mask)
        out = project_points(p, K, (4, 4), lengths=torch.tensor([9], device="cuda"))  # clamped to N
        assert torch.equal(out.pix.cpu(), project_points(p.cpu(), K.cpu(), (4, 4)).pix)


def test_scale_intrinsics_errors():
    K = torch.eye(3)
    with pytest.raises(ValueError, match="scale_intrinsics: mode must be 'area' or 'stride', got 'bilinear'"):
        scale_intrinsics(K, (4, 4), (2, 2), mode="bilinear")
    with pytest.raises(ValueError, match=r"scale_intrinsics: intrinsics must be a floating-point \[\.\.\., 3, 3\]"):
        scale_intrinsics(torch.eye(4), (4, 4), (2, 2))
    with pytest.raises(ValueError, match="scale_intrinsics: sizes must be positive"):
        scale_intrinsics(K, (4, 0), (2, 2))
    with pytest.raises(ValueError, match="scale_intrinsics: image_size must be"):
        scale_intrinsics(K, 4, (2, 2))
    with pytest.raises(ValueError, match="mode='stride' needs .* got src 10 and dst 4"):
        scale_intrinsics(K, (10, 10), (4, 5), mode="stride")


# ---- the accelerator path of the value checks, run on the CPU ------------------------------------------------------
def test_accelerator_camera_checks_on_host_copies():
    """The value checks run for CUDA inputs (on a host copy of the [B, 3, 3] matrices) give the CPU kernel's
    messages; called directly here so they run without a GPU."""
    from pointfusion.ops.projection import _check_camera_values

    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]).repeat(3, 1, 1)
    _check_camera_values(K, torch.eye(4))
    bad = K.clone()
    bad[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"intrinsics must be finite, got a non-finite entry in matrix 1"):
        _check_camera_values(bad, None)
    sing = K.clone()
    sing[2, 1] = sing[2, 0]
    with pytest.raises(ValueError, match=r"project_points: intrinsics must be invertible, got a singular matrix 2"):
        _check_camera_values(sing, None)
    ext = torch.eye(4)
    ext[0, 3] = float("inf")
    with pytest.raises(ValueError, match="project_points: extrinsics must be finite"):
        _check_camera_values(K, ext)


def test_accelerator_value_checks_one_transfer(monkeypatch):
    """The accelerator path of project_points' value checks (lengths range, intrinsics, extrinsics) moves
    everything to the host in one copy before reading any value; called directly so it runs without a GPU."""
    from pointfusion.ops.projection import _check_values

    p = scene_points(2, 5)
    K = camera(4, 4, B=2)
    events = []
    for name in ("cpu", "tolist", "item", "__bool__", "__int__", "__float__"):
        original = getattr(torch.Tensor, name)

        def patched(self, *args, _name=name, _original=original, **kwargs):
            events.append(_name)
            return _original(self, *args, **kwargs)
        monkeypatch.setattr(torch.Tensor, name, patched)
    _check_values(p, K, torch.eye(4), torch.tensor([5, 3]))
    assert events.count("cpu") == 1 and events[0] == "cpu"
    events.clear()
    with pytest.raises(ValueError, match=r"project_points: lengths must lie in \[0, N\] = \[0, 5\], got values in "
                                         r"\[3, 6\]"):
        _check_values(p, K, None, torch.tensor([6, 3]))
    assert events.count("cpu") == 1 and events[0] == "cpu"
    bad = K.clone()
    bad[1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="intrinsics must be finite, got a non-finite entry in matrix 1"):
        _check_values(p, bad, None, torch.tensor([5, 3]))
    with pytest.raises(ValueError, match="project_points: intrinsics must be invertible, got a singular matrix 0"):
        _check_values(p, torch.zeros(3, 3), None, None)
    ext = torch.eye(4)
    ext[0, 3] = float("inf")
    with pytest.raises(ValueError, match="project_points: extrinsics must be finite"):
        _check_values(p, K[0], ext, None)
    monkeypatch.undo()
    _check_values(p, K, None, torch.zeros(0, dtype=torch.int64))  # nothing to check but K


def test_value_ranges_one_read_back(monkeypatch):
    from pointfusion.ops._common import check_lengths_values_all, value_ranges

    calls = []
    original = torch.Tensor.tolist
    monkeypatch.setattr(torch.Tensor, "tolist", lambda self: calls.append(1) or original(self))
    assert value_ranges(torch.tensor([3, -1, 7]), torch.tensor([[2]]), torch.tensor([0, 9])) == \
        [(-1, 7), (2, 2), (0, 9)]
    assert value_ranges(torch.tensor([4, 5])) == [(4, 5)]
    assert len(calls) == 2
    meta = torch.tensor([1, 2], device="meta")  # accelerator tensors only (CPU kernels check their own)
    check_lengths_values_all("knn", [("a", None, 3, "M"), ("b", torch.tensor([9]), 3, "N")])  # CPU: skipped
    with pytest.raises(NotImplementedError):  # a meta tensor cannot be read: the check does try, once
        check_lengths_values_all("knn", [("a", meta, 3, "M"), ("b", meta, 3, "N")])
