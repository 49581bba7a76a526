"""One rank of the 2-process DDP test (launched by tests/test_ddp.py through torchrun; not a test itself).

    python -m torch.distributed.run --nproc_per_node=2 tests/ddp_worker.py OUT STEPS MODEL

Trains STEPS steps of MODEL (``standin`` or ``pointfusion``: the real model at width 0.125 on synthetic scenes)
with gloo on the CPU, then writes ``OUT/rank<r>.pt`` (this rank's final weights) and ``OUT/indices<r>.json`` (the
stream indices this rank trained on).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from train_standins import StandInDepthModel, StandInStream  # noqa: E402

from pointfusion.training import TrainConfig, Trainer, apply_overrides  # noqa: E402


class RecordingStream(torch.utils.data.Dataset):
    """Wraps a stream and remembers which indices this process fetched."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def __len__(self):
        return len(self.inner)

    def __getitems__(self, indices):
        self.seen.extend(int(i) for i in indices)
        return self.inner.__getitems__(indices) if hasattr(self.inner, "__getitems__") \
            else [self.inner[i] for i in indices]


def main():
    out, steps, kind = Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    rank = int(os.environ["RANK"])
    torch.set_num_threads(1)
    base = [f"output_dir={out / 'run'}", "batch_size=2", f"max_steps={steps}", "epoch_samples=1000",
            "data.num_workers=0", "progress=false", "log_every=1", "tensorboard=false", "device=cpu"]
    if kind == "standin":
        cfg = apply_overrides(TrainConfig(), base + ["validate=false"])
        model, stream = StandInDepthModel(), StandInStream()
    else:
        cfg = apply_overrides(TrainConfig(), base + ["model.width=0.125", "data.image_size=32,40", "data.shadows=false",
                                                     "data.points_max=40", "validate=false"])
        model, stream = None, None
    with Trainer(cfg, model=model, train_data=stream, val_data=[]) as tr:
        tr.train_data = RecordingStream(tr.train_data)
        tr.fit()
        torch.save(tr.model.state_dict(), out / f"rank{rank}.pt")
        (out / f"indices{rank}.json").write_text(json.dumps(tr.train_data.seen))


if __name__ == "__main__":
    main()
