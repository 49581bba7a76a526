"""pointfusion.predict / load_model on the bundled real TUM frame, input conventions, errors, lazy import."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import REAL, tiny_checkpoint, tum_frame  # noqa: E402,F401

import pointfusion  # noqa: E402


def test_import_is_lazy():
    code = ("import sys, pointfusion; heavy = [m for m in ('pointfusion.inference', 'pointfusion.models', "
            "'pointfusion.training', 'pointfusion.checkpoint') if m in sys.modules]; assert not heavy, heavy; "
            "pointfusion.predict; assert 'pointfusion.inference' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_no_shipped_default_is_a_clear_error(monkeypatch, tmp_path):
    from pointfusion import inference

    monkeypatch.setattr(inference, "WEIGHTS_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"no default checkpoint is shipped(.|\n)*pointfusion train"):
        pointfusion.predict(np.zeros((8, 8, 3), np.uint8), np.zeros((0, 3)), np.eye(3))
    with pytest.raises(FileNotFoundError, match="'pointfusion-small' is not shipped"):
        pointfusion.load_model("pointfusion-small")


def test_missing_checkpoint_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file or directory"):
        pointfusion.load_model(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no model.index.json there"):
        pointfusion.load_model(tmp_path)


@REAL
def test_load_model_reads_the_saved_config(tiny_checkpoint):
    from pointfusion.models import PointFusion

    model = pointfusion.load_model(tiny_checkpoint, device="cpu")
    assert isinstance(model, PointFusion) and not model.training
    assert model.config.width == 0.125
    # also from the run folder (its latest checkpoint) and from a file inside the checkpoint
    for p in (tiny_checkpoint.parent.parent, tiny_checkpoint / "model.index.json"):
        m2 = pointfusion.load_model(p, device="cpu")
        assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), m2.state_dict().values()))


@REAL
def test_predict_on_a_real_frame(tiny_checkpoint):
    from pointfusion.data import uniform_points

    rgb, depth, K = tum_frame()
    H, W = depth.shape
    pts = uniform_points(torch.from_numpy(depth), torch.from_numpy(K), 200,
                         generator=torch.Generator().manual_seed(0)).numpy()
    pred = pointfusion.predict(rgb, pts, K, checkpoint=tiny_checkpoint, device="cpu")
    assert pred.depth.shape == pred.confidence.shape == (H, W)
    assert pred.depth.dtype == pred.confidence.dtype == np.float32
    assert np.isfinite(pred.depth).all() and (pred.depth > 0).all()
    assert ((pred.confidence > 0) & (pred.confidence <= 1)).all()
    # the two rgb conventions agree; torch inputs work too
    rgb_t = torch.from_numpy(rgb).permute(2, 0, 1).float() / 255
    pred_t = pointfusion.predict(rgb_t, torch.from_numpy(pts), torch.from_numpy(K), checkpoint=tiny_checkpoint,
                                 device="cpu")
    np.testing.assert_allclose(pred_t.depth, pred.depth, rtol=1e-5)
    # no points at all, and an odd image size
    none = pointfusion.predict(rgb[:101, :77], np.zeros((0, 3)), K, checkpoint=tiny_checkpoint, device="cpu")
    assert none.depth.shape == (101, 77) and (none.depth > 0).all()


@REAL
@pytest.mark.parametrize("args, match", [
    ((np.zeros((8, 8, 4), np.uint8), np.zeros((0, 3)), np.eye(3)), "uint8 rgb must be H x W x 3"),
    ((np.zeros((8, 8, 3), np.float32), np.zeros((0, 3)), np.eye(3)), r"float rgb must be \[3, H, W\].*permute"),
    ((torch.full((3, 8, 8), 255.0), np.zeros((0, 3)), np.eye(3)), "must be in \\[0, 1\\], got values up to 255"),
    ((np.zeros((8, 8, 3), np.uint8), np.zeros((5, 2)), np.eye(3)), r"points must be \[N, 3\]"),
    ((np.zeros((8, 8, 3), np.uint8), np.zeros((0, 3)), np.eye(4)), r"intrinsics must be \[3, 3\], got shape \[4, 4\]"),
    ((np.zeros((8, 8, 3), np.uint8), np.zeros((0, 3)), np.zeros((3, 3))), "fx, fy > 0"),
])
def test_predict_input_errors(tiny_checkpoint, args, match):
    with pytest.raises(ValueError, match=match):
        pointfusion.predict(*args, checkpoint=tiny_checkpoint, device="cpu")


# the shipped checkpoints (add "pointfusion" with its parameter count when a full-width default ships again)
@pytest.mark.parametrize("name,params", [("pointfusion-small", 576_523)])
def test_shipped_checkpoints_load_verified_and_predict(name, params):
    """The checkpoints in pointfusion/weights/ (docs/model_card.md): SHA-256 checked on load, the recorded
    architecture, float32 after loading, and a finite positive prediction through predict()."""
    from pointfusion import inference

    if not (inference.WEIGHTS_DIR / name / "model.index.json").is_file():
        pytest.skip(f"{name} is not shipped in this copy")
    model = pointfusion.load_model(name, device="cpu")
    assert sum(p.numel() for p in model.parameters()) == params
    assert all(p.dtype == torch.float32 for p in model.parameters())
    K = np.array([[40.0, 0, 23.5], [0, 40.0, 15.5], [0, 0, 1]])
    pts = np.array([[0.0, 0.0, 2.0], [0.5, 0.2, 3.0], [-0.4, -0.3, 2.5]])
    pred = pointfusion.predict(np.full((32, 48, 3), 128, np.uint8), pts, K, checkpoint=name, device="cpu")
    assert pred.depth.shape == (32, 48) and np.isfinite(pred.depth).all() and (pred.depth > 0).all()
    default = "pointfusion" if (inference.WEIGHTS_DIR / "pointfusion" / "model.index.json").is_file() else \
        "pointfusion-small"
    if name == default:
        assert inference.default_checkpoint() == inference.WEIGHTS_DIR / name  # checkpoint=None means this one
