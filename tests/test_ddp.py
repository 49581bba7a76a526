"""Two CPU processes under torchrun (gloo), Point-Fusion at width 0.125 on synthetic scenes: both ranks end with
identical weights, take disjoint strided shares of each global batch, and rank 0 writes one checkpoint (no
``module.`` prefix) that a single process loads and resumes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import REAL  # noqa: E402

HERE = Path(__file__).parent


def launch(tmp_path: Path, steps: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(HERE.parent))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(HERE / "ddp_worker.py"), str(tmp_path), str(steps)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@REAL
def test_two_process_ddp_gloo(tmp_path):
    import pointfusion
    from pointfusion import checkpoint as ckpt
    from pointfusion.training import Trainer, apply_overrides, config_from_dict

    launch(tmp_path, 2)
    w0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert list(w0) == list(w1)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    # DistributedSampler-style sharding of the stream: global batch t = [4t, 4t + 4), rank r takes 4t + r + 2j
    assert json.loads((tmp_path / "indices0.json").read_text()) == [0, 2, 4, 6]
    assert json.loads((tmp_path / "indices1.json").read_text()) == [1, 3, 5, 7]
    # rank 0's checkpoint: unwrapped keys, the final weights; loads in one process and resumes there
    d = ckpt.resolve_checkpoint(tmp_path / "run")
    weights, index = ckpt.load_tensors(d, "model")
    assert not any(k.startswith("module.") for k in weights)
    assert list(weights) == list(w0) and all(torch.equal(weights[k], w0[k]) for k in w0)
    progress = index["metadata"]["progress"]
    assert (progress["step"], progress["samples_seen"], progress["world_size"], progress["global_batch"]) == \
        (2, 8, 2, 4)
    model = pointfusion.load_model(d, device="cpu")
    assert all(torch.equal(model.state_dict()[k], w0[k]) for k in w0)
    cfg = apply_overrides(config_from_dict(json.loads((d / "config.json").read_text())), ["max_steps=3"])
    with pytest.warns(RuntimeWarning, match="world size 2 with 1 processes"):
        tr = Trainer(cfg, val_data=[], resume=d)
    assert tr.step == 2 and tr.samples_seen == 8
    assert tr.fit()["step"] == 3 and tr.samples_seen == 10
