"""What rank 0 of a training run reports: ``train_log.csv``, ``val_log.csv``, TensorBoard scalars, a progress bar
(tqdm) or plain progress lines."""
from __future__ import annotations

import csv
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import torch
from torch import Tensor

__all__ = ["CsvLog", "RunLogs", "TRAIN_FIELDS", "VAL_FIELDS"]

TRAIN_FIELDS = ["step", "epoch", "samples", "lr", "loss", "samples_per_s", "seconds"]
VAL_FIELDS = ["step", "epoch", "samples", "points", "rmse", "mae", "rel", "delta1", "n_images"]


class CsvLog:
    """Append-only CSV with a header; on resume, rows after the resumed step are dropped (they were logged by the
    interrupted run after its last checkpoint and are about to be redone)."""

    def __init__(self, path: Path, fields: List[str], resume_step: Optional[int]):
        self.path, self.fields = path, fields
        rows = []
        if resume_step is not None and path.is_file():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows({k: r.get(k, "") for k in fields} for r in rows)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fields).writerow({k: row.get(k, "") for k in self.fields})


def _tensorboard(path: Path, wanted: bool):
    if not wanted:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        print("pointfusion train: TensorBoard logging off (pip install tensorboard to turn it on); "
              "CSV logs are written either way", file=sys.stderr)
        return None
    return SummaryWriter(str(path))


def _progress_bar(total: int, initial: int, wanted: bool):
    if not wanted:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, file=sys.stderr)


class RunLogs:
    """Rank 0's logs of one :meth:`pointfusion.training.Trainer.fit` call.

    The training loss is summed over the steps since the last row (:meth:`add_loss`); :meth:`train_row` writes
    their mean. ``resume_step``: the step a resumed run continues from (the logs' later rows are dropped), None for
    a new run.
    """

    def __init__(self, out: Path, *, total_steps: int, step: int, resume_step: Optional[int], global_batch: int,
                 tensorboard: bool, progress: bool, device: torch.device):
        self.train = CsvLog(out / "train_log.csv", TRAIN_FIELDS, resume_step)
        self.val = CsvLog(out / "val_log.csv", VAL_FIELDS, resume_step)
        self.tb = _tensorboard(out / "tensorboard", tensorboard)
        self.bar = _progress_bar(total_steps, step, progress)
        self.progress, self.total_steps, self.global_batch = progress, total_steps, global_batch
        self.loss_sum = torch.zeros((), device=device)
        self.pending = 0  # steps summed in loss_sum
        self.t_row = time.monotonic()

    def add_loss(self, loss: Tensor) -> None:
        self.loss_sum += loss
        self.pending += 1

    def train_row(self, *, step: int, epoch: int, samples: int, lr: float, seconds: float) -> float:
        """Writes a ``train_log.csv`` row (and the TensorBoard scalars, the progress) for the pending steps; returns
        their mean loss."""
        mean = float(self.loss_sum) / self.pending
        dt = time.monotonic() - self.t_row
        rate = self.pending * self.global_batch / dt
        self.train.write({"step": step, "epoch": epoch, "samples": samples, "lr": f"{lr:.6g}", "loss": f"{mean:.6f}",
                          "samples_per_s": f"{rate:.2f}", "seconds": f"{seconds:.1f}"})
        if self.tb is not None:
            self.tb.add_scalar("train/loss", mean, step)
            self.tb.add_scalar("train/lr", lr, step)
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{mean:.4f}", epoch=epoch)
        elif self.progress:  # no tqdm: a plain line per log row, so a run is never silent until its end
            print(f"pointfusion train: step {step}/{self.total_steps} epoch {epoch} loss {mean:.4f} "
                  f"lr {lr:.3g} {rate:.1f} samples/s", file=sys.stderr, flush=True)
        self.loss_sum.zero_()
        self.pending, self.t_row = 0, time.monotonic()
        return mean

    def val_rows(self, val: Dict[int, Dict[str, float]], *, step: int, epoch: int, samples: int) -> None:
        """Writes the metrics of one validation (``{point count: metrics}``)."""
        for count, m in val.items():
            self.val.write(dict(m, step=step, epoch=epoch, samples=samples, points=count))
            if self.tb is not None:
                for k in ("rmse", "mae", "rel", "delta1"):
                    self.tb.add_scalar(f"val/{k}@{count}", m[k], step)
        if self.bar is not None and val:
            self.bar.write(f"epoch {epoch}: " + ", ".join(f"rmse@{c}={m['rmse']:.4f}" for c, m in val.items()))

    def step_done(self) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.tb is not None:
            self.tb.close()
