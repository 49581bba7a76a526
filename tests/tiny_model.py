"""Helpers for the tests that need the real model and data: a skip marker for when the ops are not built yet, a
tiny trained checkpoint (Point-Fusion at width 0.125, two steps on 32 x 40 synthetic scenes), and the bundled real
TUM RGB-D frame (tests/data/tum_rgbd, see tests/data/NOTICE)."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

DATA = Path(__file__).parent / "data"
TUM = DATA / "tum_rgbd"


def _real_available() -> bool:
    try:
        from pointfusion.data import SyntheticScenes  # noqa: F401
        from pointfusion.models import PointFusion  # noqa: F401
        from pointfusion.ops import fkaconv, project_points  # noqa: F401
    except ImportError:
        return False
    return True


REAL = pytest.mark.skipif(not _real_available(), reason="needs the projection/FKAConv ops and pointfusion.data")

TINY = ["batch_size=2", "model.width=0.125", "data.image_size=32,40", "data.shadows=false", "data.points_max=60",
        "data.num_workers=0", "data.val_samples=2", "data.val_points=0,16", "epoch_samples=4", "progress=false",
        "log_every=1", "tensorboard=false", "device=cpu"]
"""Overrides of a tiny, fast training run (2 steps per epoch)."""


_made: dict = {}


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A checkpoint directory of a 2-step tiny run (one epoch, validated); made once per session, although each
    test module that imports this fixture registers its own copy."""
    from pointfusion.training import TrainConfig, Trainer, apply_overrides

    if "path" not in _made:
        out = tmp_path_factory.mktemp("tiny_run")
        torch.manual_seed(0)
        with Trainer(apply_overrides(TrainConfig(), [f"output_dir={out}", "max_steps=2"] + TINY)) as tr:
            _made["path"] = Path(tr.fit()["checkpoint"])
    return _made["path"]


def tum_frame():
    """(rgb uint8 [480, 640, 3], depth float32 [480, 640] metres, K [3, 3]) of the bundled TUM frame."""
    from pointfusion.data import RGBDFolder

    s = RGBDFolder(TUM)[0]
    rgb = (s["rgb"].permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
    return rgb, s["depth"][0].numpy(), s["intrinsics"].numpy()
