"""Two CPU processes under torchrun (gloo): both ranks end with identical weights, take disjoint strided shares of
each global batch, rank 0 writes one checkpoint (no ``module.`` prefix) that a single process loads and resumes."""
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
from train_standins import StandInDepthModel  # noqa: E402

from pointfusion import checkpoint as ckpt  # noqa: E402

HERE = Path(__file__).parent


def launch(tmp_path: Path, steps: int, kind: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(HERE.parent))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(HERE / "ddp_worker.py"), str(tmp_path), str(steps), kind]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def test_two_process_ddp_gloo(tmp_path):
    launch(tmp_path, 2, "standin")
    w0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert list(w0) == list(w1)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    # DistributedSampler-style sharding of the stream: global batch t = [4t, 4t + 4), rank r takes 4t + r + 2j
    assert json.loads((tmp_path / "indices0.json").read_text()) == [0, 2, 4, 6]
    assert json.loads((tmp_path / "indices1.json").read_text()) == [1, 3, 5, 7]
    # rank 0's checkpoint: unwrapped keys, the final weights, loadable and resumable in one process
    d = ckpt.resolve_checkpoint(tmp_path / "run")
    weights, index = ckpt.load_tensors(d, "model")
    assert not any(k.startswith("module.") for k in weights)
    for k in w0:
        assert torch.equal(weights[k], w0[k]), k
    assert index["metadata"]["progress"] == {**index["metadata"]["progress"], "step": 2, "samples_seen": 8,
                                             "world_size": 2, "global_batch": 4}
    model = StandInDepthModel()
    model.load_state_dict(weights)
    from pointfusion.training import Trainer, apply_overrides, TrainConfig
    from train_standins import StandInStream
    cfg = apply_overrides(TrainConfig(), json_overrides(d))
    with pytest.warns(RuntimeWarning, match="world size 2 with 1 processes"):
        tr = Trainer(cfg, model=StandInDepthModel(), train_data=StandInStream(), val_data=[], resume=d)
    assert tr.step == 2 and tr.samples_seen == 8
    s = tr.fit()
    assert s["step"] == 3 and tr.samples_seen == 10


def json_overrides(d: Path) -> list:
    """The checkpoint's config as overrides, with one more step and no progress bar."""
    cfg = json.loads((d / "config.json").read_text())
    return [f"{k}={json.dumps(v)}" for k, v in cfg.items() if not isinstance(v, dict)] + \
        [f"{sec}.{k}={json.dumps(v)}" for sec, sub in cfg.items() if isinstance(sub, dict) and sec != "model"
         for k, v in sub.items()] + ["max_steps=3"]


@REAL
def test_two_process_ddp_real_model(tmp_path):
    """Point-Fusion (width 0.125) on synthetic scenes: identical weights on both ranks, checkpoint loads in one."""
    import pointfusion

    launch(tmp_path, 2, "pointfusion")
    w0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    model = pointfusion.load_model(tmp_path / "run", device="cpu")
    sd = model.state_dict()
    assert list(sd) == list(w0) and all(torch.equal(sd[k], w0[k]) for k in w0)
