"""One rank of the 2-process DDP test (launched by tests/test_ddp.py through torchrun; not a test itself).

    python -m torch.distributed.run --standalone --nproc_per_node=2 tests/ddp_worker.py OUT STEPS

Trains STEPS steps of Point-Fusion (width 0.125, 32 x 40 synthetic scenes) with gloo on the CPU, then writes
``OUT/rank<r>.pt`` (this rank's final weights) and ``OUT/indices<r>.json`` (the stream indices it trained on).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from tiny_model import TINY  # noqa: E402

from pointfusion.training import TrainConfig, Trainer, apply_overrides  # noqa: E402


class RecordingStream(torch.utils.data.Dataset):
    """Wraps a stream and remembers which indices this process fetched."""

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def __len__(self):
        return len(self.inner)

    def __getitems__(self, indices):
        self.seen.extend(int(i) for i in indices)
        return self.inner.__getitems__(indices)


def main():
    out, steps = Path(sys.argv[1]), int(sys.argv[2])
    rank = int(os.environ["RANK"])
    cfg = apply_overrides(TrainConfig(), TINY + [f"output_dir={out / 'run'}", f"max_steps={steps}",
                                                 "epoch_samples=1000", "validate=false"])
    with Trainer(cfg, val_data=[]) as tr:
        tr.train_data = RecordingStream(tr.train_data)
        tr.fit()
        torch.save(tr.model.state_dict(), out / f"rank{rank}.pt")
        (out / f"indices{rank}.json").write_text(json.dumps(tr.train_data.seen))


if __name__ == "__main__":
    main()
