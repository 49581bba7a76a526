"""The training loop: paper recipe, exact resume, torchrun + DDP, atomic checkpoints, CSV/TensorBoard logs.

One step = one global batch of ``batch_size x world_size`` consecutive samples of the training stream
(:mod:`pointfusion.training.data`); an epoch = ``epoch_samples`` samples, and a step belongs to the epoch of its
first sample. The learning rate is set per epoch (:class:`PaperLRDecay`). At the end of each epoch the model is
validated and a checkpoint is written; also every ``checkpoint.every_steps`` steps and when the run stops (end,
``max_steps``, ``max_minutes``, SIGTERM/SIGINT).

**Exact resume.** A checkpoint holds the float32 weights, Adam's state, the scheduler, the RNG states (torch CPU
and CUDA, numpy, python) and the stream position (the next sample index); :mod:`pointfusion.checkpoint` lays
them out (:func:`~pointfusion.checkpoint.rng_state`, :func:`~pointfusion.checkpoint.flatten_optimizer_state`). Data
depends only on the sample index, so an interrupted run resumed from its checkpoint ends with bitwise the same
weights as an uninterrupted one (on the same device type, world size and thread count; tested on the CPU). On CUDA,
kernels with floating-point atomics (some backward passes) make even two uninterrupted runs differ in the last
bits; the resumed run still continues from exactly the saved state and data position.

**Distributed.** Under ``torchrun`` (``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE`` in the environment; never a
``--local-rank`` argument) each process joins the process group (NCCL on CUDA, gloo on the CPU), takes
``cuda:LOCAL_RANK``, and trains a DDP-wrapped copy; batch norms become SyncBatchNorm on CUDA. Rank 0 alone
validates, logs and writes checkpoints (from the unwrapped module, so keys have no ``module.`` prefix); the others
wait at a barrier. Stopping (time budget, signals) is agreed by all ranks each step.

All ops go through ``pointfusion.ops``, so ``POINTFUSION_USE_REFERENCE=1`` / ``pointfusion.set_use_reference``
trains on the pure-PyTorch references where a kernel is missing or slow.
"""
from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Dict, List, Optional

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor, nn

from .. import checkpoint as ckpt
from ..models import build_model, model_config_dict
from .config import RUN_LENGTH_KEYS, TrainConfig, config_diff, config_from_dict, config_to_dict
from .data import (StreamBatchSampler, SyntheticFrames, SyntheticTrainingStream, collate_training_batch, draw_points,
                   mix_seed)
from .distributed import DistInfo, pick_device
from .logs import RunLogs
from .schedules import CosineLR, PaperLRDecay, paper_lr

# The schedules, build_model and DistInfo are re-exported: they were defined here before.
__all__ = ["Trainer", "PaperLRDecay", "CosineLR", "paper_lr", "build_model", "DistInfo"]


# ---- trainer ---------------------------------------------------------------------------------------------------------
class Trainer:
    """Trains a depth model with the paper's recipe (see the module docstring).

    Args:
        config: the resolved :class:`TrainConfig`.
        model: the model to train (default: ``PointFusion`` built from ``config.model``). Its forward must be
            ``forward(rgb [B,3,H,W], points [B,N,3], intrinsics [B,3,3], *, lengths [B]) -> dict`` with
            ``multiscale``, a list of [B, 1, H_s, W_s] depth maps finest first (H_0, W_0 >= H, W).
        train_data: the training stream, a map-style dataset over sample indices 0, 1, 2, ... (default
            :class:`SyntheticTrainingStream`); items as that class's.
        val_data: the validation frames (default :class:`SyntheticFrames` of the ``val`` split), items with
            ``rgb``, ``depth``, ``intrinsics``; points are drawn per ``config.data.val_points`` count with fixed
            seeds, so every validation sees the same inputs.
        resume: a checkpoint to continue from (directory, or a run folder: its latest checkpoint).
        init_weights: a checkpoint whose weights start a new run (fine-tuning: step 0, a fresh optimizer, this
            config's data, schedule and sizes); its model config must equal ``config.model``. Excludes ``resume``.

    Call :meth:`fit`, then :meth:`close` (or use it as a context manager). Rank 0 writes under
    ``config.output_dir``: ``config.json``, ``train_log.csv``, ``val_log.csv``, ``checkpoints/``,
    ``tensorboard/``.
    """

    def __init__(self, config: TrainConfig, *, model: Optional[nn.Module] = None, train_data=None, val_data=None,
                 resume=None, init_weights=None):
        config.check()
        if resume is not None and init_weights is not None:
            raise ValueError("pointfusion train: --resume and --init-weights exclude each other (resume continues a "
                             "run, init-weights starts a new one from a checkpoint's weights)")
        self.cfg = config
        self.info = DistInfo.from_env()
        self._own_group = False
        self.device = pick_device(config.device, self.info)
        if self.info.distributed and not dist.is_initialized():
            if self.device.type == "cuda":
                torch.cuda.set_device(self.device)
            dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
            self._own_group = True
        self.out = Path(config.output_dir)
        self.global_batch = config.batch_size * self.info.world_size
        torch.manual_seed(config.seed)  # the same initial weights on every rank (DDP broadcasts rank 0's anyway)
        model = model if model is not None else build_model(config.model)
        self.model_config = model_config_dict(model, config.model.to_dict())
        if self.info.distributed and self.device.type == "cuda":
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model.to(self.device)
        o = config.optim
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=o.lr, betas=tuple(o.betas), eps=o.eps,
                                          weight_decay=o.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, PaperLRDecay(o.lr_decay, o.lr_decay_every, o.lr_decay_start))
        self.cosine = None
        if o.schedule == "cosine":
            horizon = o.horizon_samples or self.total_steps * self.global_batch
            self.cosine = CosineLR(o.warmup_samples, horizon, o.min_lr_ratio, o.schedule_start, o.horizon_minutes)
        self.amp = config.amp == "bf16" or (config.amp == "auto" and self.device.type == "cuda")
        self.step = 0
        self.samples_seen = 0
        self.train_seconds = 0.0
        workers = config.data.num_workers if config.data.render_device == "cpu" else 0
        if self.device.type == "cpu" and workers:
            # Leave a core to each renderer worker: oversubscribed OpenMP threads spin at barriers and can make
            # a step several times slower (seen on 2-core machines).
            cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
            torch.set_num_threads(max(1, min(torch.get_num_threads(), cores - workers)))
        render_dev = self.device if config.data.render_device == "train" else "cpu"
        self.train_data = train_data if train_data is not None else SyntheticTrainingStream(
            config.data, seed=config.seed, device=render_dev)
        self.val_data = val_data if val_data is not None else SyntheticFrames(
            config.data, split="val", num=config.data.val_samples, device=render_dev)
        self.resumed_from: Optional[Path] = None
        if resume is not None:
            self.load_checkpoint(resume)
        if init_weights is not None:
            self.load_weights(init_weights)
        self.ddp = self.model
        if self.info.distributed:
            self.ddp = nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=config.find_unused_parameters)
        self._stop_signal: Optional[int] = None

    # ---- context manager -------------------------------------------------------------------------------------
    def __enter__(self) -> "Trainer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Leaves the process group if this trainer created it."""
        if self._own_group and dist.is_initialized():
            dist.destroy_process_group()
            self._own_group = False

    # ---- properties ------------------------------------------------------------------------------------------
    @property
    def epoch(self) -> int:
        """The epoch of the next step (0-based)."""
        return self.samples_seen // self.cfg.epoch_samples

    @property
    def total_steps(self) -> int:
        """Steps of the whole run: enough global batches to cover ``epochs x epoch_samples``, or ``max_steps``."""
        n = math.ceil(self.cfg.epochs * self.cfg.epoch_samples / self.global_batch)
        return min(n, self.cfg.max_steps) if self.cfg.max_steps else n

    def lr(self) -> float:
        return self.optimizer.param_groups[0]["lr"]

    # ---- data ------------------------------------------------------------------------------------------------
    def _batches(self):
        sampler = StreamBatchSampler(self.samples_seen, self.cfg.batch_size, self.info.rank, self.info.world_size)
        workers = self.cfg.data.num_workers if self.cfg.data.render_device == "cpu" else 0
        if workers == 0:
            batched = hasattr(self.train_data, "__getitems__")
            for indices in sampler:
                yield collate_training_batch(self.train_data.__getitems__(indices) if batched
                                             else [self.train_data[i] for i in indices])
        else:
            loader = torch.utils.data.DataLoader(self.train_data, batch_sampler=sampler, num_workers=workers,
                                                 collate_fn=collate_training_batch,
                                                 pin_memory=self.device.type == "cuda", persistent_workers=False,
                                                 prefetch_factor=2)
            yield from loader

    def _to_device(self, batch: Dict[str, Tensor]) -> Dict[str, Tensor]:
        return {k: v.to(self.device, non_blocking=True) if isinstance(v, Tensor) else v for k, v in batch.items()}

    # ---- one step --------------------------------------------------------------------------------------------
    def _gammas(self, n: int) -> List[float]:
        from ..losses import DEFAULT_GAMMAS

        g = list(self.cfg.loss.gammas) or list(DEFAULT_GAMMAS)
        while len(g) < n:
            g.append(g[-1] / 2)
        return g[:n]

    def loss(self, out: dict, depth: Tensor) -> Tensor:
        """Multi-scale Hu loss of a model output against GT depth [B, 1, H, W] (0 = hole), padded to the
        prediction's grid (the model pads its input bottom/right to its stride)."""
        from ..losses import multiscale_loss

        preds = out["multiscale"]
        H0, W0 = preds[0].shape[-2:]
        gt = F.pad(depth, (0, W0 - depth.shape[-1], 0, H0 - depth.shape[-2]))
        lc = self.cfg.loss
        # align="stride": the model's coarse pixel i sits on fine pixel 2^s i (its stride-2 convolutions)
        return multiscale_loss(preds, gt, gammas=self._gammas(len(preds)), alpha=lc.alpha, lam=lc.lam, mu=lc.mu,
                               l1=lc.l1, l2=lc.l2, align="stride")

    def train_step(self, batch: Dict[str, Tensor]) -> Tensor:
        """Forward, backward and optimizer step on one batch; returns the (detached) loss."""
        self.ddp.train()
        b = self._to_device(batch)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            out = self.ddp(b["rgb"], b["points"], b["intrinsics"], lengths=b["lengths"])
        loss = self.loss(out, b["depth"])
        if self.cosine is not None:  # a function of the samples (and minutes) seen, so a resumed run continues it
            for group in self.optimizer.param_groups:
                group["lr"] = self.cfg.optim.lr * self.cosine(self.samples_seen, self.train_seconds / 60)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.optim.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.optim.grad_clip)
        self.optimizer.step()
        return loss.detach()

    def _sync_epoch(self) -> None:
        """Steps the per-epoch scheduler up to the epoch of the next step."""
        with warnings.catch_warnings():
            # catching up after a resume steps it before this run's first optimizer.step(): meant, not a misuse
            warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler.step\(\)` before")
            while self.scheduler.last_epoch < self.epoch:
                self.scheduler.step()

    # ---- validation ------------------------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> Dict[int, Dict[str, float]]:
        """Metrics on the validation frames at each ``data.val_points`` count (rank 0's model; metres).

        Returns:
            ``{count: {"rmse", "mae", "rel", "delta1", "n_images"}}`` (NYU protocol: per-image metrics averaged over
            images), or {} without validation frames.
        """
        from ..metrics import MetricAccumulator

        if len(self.val_data) == 0:
            return {}
        self.model.eval()
        results = {}
        frames = [self.val_data[i] for i in range(len(self.val_data))]
        for count in self.cfg.data.val_points:
            acc = MetricAccumulator.nyu()
            for start in range(0, len(frames), self.cfg.batch_size):
                items = []
                for i, fr in enumerate(frames[start:start + self.cfg.batch_size], start):
                    gen = torch.Generator().manual_seed(mix_seed(0xFA1, i, count))
                    items.append(dict(fr, points=draw_points(self.cfg.data.val_pattern, fr, count, gen).float()))
                b = self._to_device(collate_training_batch(items))
                with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
                    out = self.model(b["rgb"], b["points"], b["intrinsics"], lengths=b["lengths"])
                acc.update(out["depth"].float(), b["depth"])
            m = acc.mean_over_images()
            results[int(count)] = {k: m[k] for k in ("rmse", "mae", "rel", "delta1", "n_images")}
        self.model.train()
        return results

    # ---- checkpoints -----------------------------------------------------------------------------------------
    def _progress(self) -> dict:
        return {"step": self.step, "samples_seen": self.samples_seen, "epoch": self.epoch,
                "next_sample": self.samples_seen, "train_seconds": round(self.train_seconds, 3),
                "world_size": self.info.world_size, "global_batch": self.global_batch}

    def sync_buffers(self) -> None:
        """Copies rank 0's buffers (batch-norm statistics...) to every rank.

        DDP broadcasts buffers at the start of each forward, so after the last step each rank still holds the
        statistics of its own last batch (on the CPU, where SyncBatchNorm is unavailable); this makes every rank
        end with the weights of the checkpoint.
        """
        if self.info.distributed:
            for b in self.model.buffers():
                dist.broadcast(b, src=0)

    def save_checkpoint(self) -> Optional[Path]:
        """Writes ``checkpoints/step_XXXXXXXX/`` (rank 0; every rank must call it, they meet at a barrier).

        Returns:
            The checkpoint directory on rank 0, None on the other ranks.
        """
        self.sync_buffers()
        path = None
        if self.info.is_main:
            path = self._write_checkpoint()
        if self.info.distributed:
            dist.barrier()
        return path

    def _write_checkpoint(self) -> Path:
        from .. import __version__

        c = self.cfg.checkpoint
        max_bytes = int(c.shard_mib * (1 << 20)) if c.shard_mib else None
        wdtype = ckpt.dtype_from_name(c.weights_dtype, "checkpoint.weights_dtype")
        state = ckpt.strip_prefixes(self.model.state_dict())
        meta = {"model_config": self.model_config, "progress": self._progress(), "pointfusion": __version__,
                "torch": torch.__version__}
        parts: Dict[str, Any] = {
            "config.json": json.dumps(config_to_dict(self.cfg), indent=1) + "\n",
            "model": lambda d: ckpt.save_tensors(d, "model", state, max_shard_bytes=max_bytes,
                                                 dtype=None if wdtype == torch.float32 else wdtype, metadata=meta),
        }
        if c.training_state:
            flat, opt_rest = ckpt.flatten_optimizer_state(self.optimizer.state_dict())
            parts["optimizer"] = lambda d: ckpt.save_tensors(d, "optimizer", flat, max_shard_bytes=max_bytes)
            if wdtype != torch.float32:
                parts["master"] = lambda d: ckpt.save_tensors(d, "master", state, max_shard_bytes=max_bytes)
            parts["training_state.pt"] = {
                "format": ckpt.FORMAT, "progress": self._progress(),
                "optimizer": opt_rest, "scheduler": self.scheduler.state_dict(), "rng": ckpt.rng_state(),
                "config": config_to_dict(self.cfg)}
        return ckpt.write_checkpoint_dir(self.out / "checkpoints", f"step_{self.step:08d}", parts,
                                         keep_last=c.keep_last)

    @staticmethod
    def _saved_config(d: Path) -> TrainConfig:
        """The training config a checkpoint folder was written with (its config.json)."""
        return config_from_dict(json.loads((d / "config.json").read_text()), source=f"{d / 'config.json'}")

    def _load_model_weights(self, d: Path, grow: bool = False) -> dict:
        """Loads checkpoint ``d``'s weights (float32) into the model; returns their index. ``grow``: the checkpoint
        lacks the image inputs of ``model.image_guidance`` (``PointFusion.load_grown_state_dict``)."""
        weights, index = ckpt.load_tensors(d, "model")
        weights = {k: v.float() if v.is_floating_point() else v for k, v in weights.items()}
        (self.model.load_grown_state_dict if grow else self.model.load_state_dict)(weights)
        return index

    def load_weights(self, path) -> None:
        """Starts this run from a checkpoint's weights only (fine-tuning; see ``init_weights``).

        Raises :class:`pointfusion.checkpoint.CheckpointError` on a corrupt checkpoint and ValueError when its model
        config differs from this run's (the weights would not fit, or would mean another network).
        """
        d = ckpt.resolve_checkpoint(path)
        saved = self._saved_config(d)
        diff = config_diff(saved, self.cfg).get("model")  # the model section is compared whole
        grow = diff is not None and {**diff[0], "image_guidance": True} == {**diff[1], "image_guidance": True} \
            and not diff[0].get("image_guidance") and diff[1].get("image_guidance")
        if diff is not None and not grow:
            raise ValueError(f"pointfusion train --init-weights {d}: its model config {diff[0]!r} differs from this "
                             f"run's {diff[1]!r}; set the same model.* keys (or add only model.image_guidance=true)")
        self._load_model_weights(d, grow)  # grow: the same network plus image inputs that start at zero

    def load_checkpoint(self, path) -> None:
        """Restores weights, optimizer, scheduler, RNG states and the stream position from a checkpoint.

        Without a training state (``checkpoint.training_state=false``), restores the weights and the position and
        restarts Adam (a warning says so). Raises :class:`pointfusion.checkpoint.CheckpointError` on a corrupt
        checkpoint and ValueError when the checkpoint's config differs from this run's in a key that changes the
        result (those of :data:`RUN_LENGTH_KEYS` may differ).
        """
        d = ckpt.resolve_checkpoint(path)
        saved = self._saved_config(d)
        diff = {k: v for k, v in config_diff(saved, self.cfg).items() if k not in RUN_LENGTH_KEYS}
        if diff:
            lines = "; ".join(f"{k}: checkpoint {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"pointfusion train --resume {d}: the config differs from the checkpoint's in keys "
                             f"that change the result ({lines}); resume with the checkpoint's config (only "
                             f"{', '.join(RUN_LENGTH_KEYS)} may change)")
        ts_path = d / "training_state.pt"
        if ts_path.is_file():
            ts = torch.load(ts_path, map_location="cpu", weights_only=True)
            if ts["progress"]["world_size"] != self.info.world_size:
                warnings.warn(f"resuming a run of world size {ts['progress']['world_size']} with "
                              f"{self.info.world_size} processes: training continues, but not bitwise as the "
                              "original run would have", RuntimeWarning, stacklevel=2)
            stem = "master" if (d / "master.index.json").is_file() else "model"
            weights, _ = ckpt.load_tensors(d, stem)
            self.model.load_state_dict(weights)
            flat, _ = ckpt.load_tensors(d, "optimizer")
            self.optimizer.load_state_dict(ckpt.unflatten_optimizer_state(flat, ts["optimizer"]))
            self.scheduler.load_state_dict(ts["scheduler"])
            ckpt.set_rng_state(ts["rng"])
            progress = ts["progress"]
        else:
            progress = self._load_model_weights(d)["metadata"]["progress"]
            warnings.warn(f"checkpoint {d} has no training state: resuming from its weights and data position "
                          "with a fresh optimizer (not an exact continuation)", RuntimeWarning, stacklevel=2)
        self.step, self.samples_seen = int(progress["step"]), int(progress["samples_seen"])
        self.train_seconds = float(progress.get("train_seconds", 0.0))
        self._sync_epoch()
        self.resumed_from = d

    # ---- stopping --------------------------------------------------------------------------------------------
    def _on_signal(self, signum, frame) -> None:
        self._stop_signal = signum

    def _agree(self, flag: bool) -> bool:
        """True on every rank when ``flag`` is True on any rank."""
        if not self.info.distributed:
            return flag
        t = torch.tensor([1 if flag else 0], device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item())

    # ---- the loop --------------------------------------------------------------------------------------------
    def fit(self) -> dict:
        """Trains until the run is complete or stopped; writes a checkpoint at every epoch end and at the stop.

        Returns:
            dict with ``step``, ``samples_seen``, ``epoch``, ``stopped`` (``"done"``, ``"max_steps"``,
            ``"max_minutes"`` or ``"signal"``), ``checkpoint`` (path on rank 0), ``last_loss`` and ``val`` (the last
            validation metrics).
        """
        cfg = self.cfg
        logs = None
        if self.info.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            ckpt.atomic_write_text(self.out / "config.json", json.dumps(config_to_dict(cfg), indent=1) + "\n")
            logs = RunLogs(self.out, total_steps=self.total_steps, step=self.step,
                           resume_step=self.step if self.resumed_from is not None else None,
                           global_batch=self.global_batch, tensorboard=cfg.tensorboard, progress=cfg.progress,
                           device=self.device)
        old_handlers = {}
        if threading.current_thread() is threading.main_thread():  # signal handlers only work there
            for sig in (signal.SIGTERM, signal.SIGINT):
                old_handlers[sig] = signal.signal(sig, self._on_signal)
        batches = self._batches()
        try:
            stopped, last_ckpt, val, last_loss = self._train_loop(batches, logs)
        finally:
            batches.close()  # shuts the DataLoader workers down
            for sig, h in old_handlers.items():
                signal.signal(sig, h)
            if logs is not None:
                logs.close()
        return {"step": self.step, "samples_seen": self.samples_seen, "epoch": self.epoch, "stopped": stopped,
                "checkpoint": str(last_ckpt) if last_ckpt is not None else None, "last_loss": last_loss,
                "val": val}

    def _train_loop(self, batches, logs: Optional[RunLogs]) -> tuple:
        """The steps of :meth:`fit` (``logs`` on rank 0, None on the others); returns ``(stopped, checkpoint, val,
        last_loss)``."""
        cfg = self.cfg
        t_start = time.monotonic()
        stopped, last_ckpt, val, last_loss = "done", None, {}, float("nan")
        saved_at = -1
        while self.step < self.total_steps:
            self._sync_epoch()
            epoch = self.epoch
            t0 = time.monotonic()
            loss = self.train_step(next(batches))
            self.step += 1
            self.samples_seen += self.global_batch
            self.train_seconds += time.monotonic() - t0
            if logs is not None:
                logs.add_loss(loss)
                if self.step % cfg.log_every == 0 or self.step == self.total_steps:
                    last_loss = self._log_train_row(logs, epoch)
                logs.step_done()
            epoch_done = self.epoch > epoch
            if epoch_done and cfg.validate:
                if logs is not None:
                    val = self.validate()
                    logs.val_rows(val, step=self.step, epoch=epoch, samples=self.samples_seen)
                if self.info.distributed:
                    dist.barrier()
            over_time = cfg.max_minutes > 0 and time.monotonic() - t_start > cfg.max_minutes * 60
            stop = self._agree(over_time or self._stop_signal is not None)
            periodic = cfg.checkpoint.every_steps and self.step % cfg.checkpoint.every_steps == 0
            if epoch_done or periodic or stop or self.step == self.total_steps:
                if logs is not None and stop and logs.pending:  # the log ends where the checkpoint is
                    last_loss = self._log_train_row(logs, epoch)
                last_ckpt = self.save_checkpoint()
                saved_at = self.step
            if stop:
                stopped = "signal" if self._stop_signal is not None else "max_minutes"
                break
        else:
            if cfg.max_steps and self.step >= cfg.max_steps and \
                    self.step < math.ceil(cfg.epochs * cfg.epoch_samples / self.global_batch):
                stopped = "max_steps"
        if saved_at != self.step:  # resumed a finished run: the loop did not run
            last_ckpt = self.save_checkpoint()
        return stopped, last_ckpt, val, last_loss

    def _log_train_row(self, logs: RunLogs, epoch: int) -> float:
        return logs.train_row(step=self.step, epoch=epoch, samples=self.samples_seen, lr=self.lr(),
                              seconds=self.train_seconds)
