"""``pointfusion train``: its options and the command (config < --config < --set < flags, --resume)."""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from .cli_args import EXIT_INTERRUPTED, _device_arg


def add_train_parser(sub) -> None:
    t = sub.add_parser("train", help="train a model (paper recipe on synthetic scenes; torchrun for several GPUs)",
                       description="Train Point-Fusion. Config: defaults < --config FILE < --set key=value < the "
                                   "explicit flags. Under torchrun, rank and device come from the environment "
                                   "(RANK, LOCAL_RANK, WORLD_SIZE).")
    t.add_argument("--config", help="config file (.json, .toml; .yaml with PyYAML)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config value, e.g. --set optim.lr=3e-4 --set data.image_size=96,128 (repeatable)")
    t.add_argument("--resume", nargs="?", const="", metavar="auto|PATH",
                   help="continue exactly from a checkpoint: bare = the latest in output_dir, auto = the same or a "
                        "new run when there is none, PATH = a checkpoint or run folder")
    t.add_argument("--init-weights", dest="init_weights", metavar="NAME|PATH",
                   help="start a new run from a checkpoint's weights (fine-tuning with this run's config: sizes, "
                        "batch, schedule and data may differ; the model config must match, or add only "
                        "model.image_guidance=true)")
    t.add_argument("--output-dir", dest="output_dir", help="run folder (config key output_dir)")
    t.add_argument("--max-steps", dest="max_steps", type=int, help="stop after this many steps in all")
    t.add_argument("--max-minutes", dest="max_minutes", type=float, help="stop (with a checkpoint) after this long")
    t.add_argument("--device", help="auto, cpu, cuda, cuda:1 (torchrun: cuda:LOCAL_RANK)")
    t.add_argument("--use-reference", action="store_true",
                   help="run every op on its pure-PyTorch reference (as POINTFUSION_USE_REFERENCE=1)")
    # The deprecated torch.distributed.launch passes --local-rank / --local_rank; accept it (LOCAL_RANK wins).
    t.add_argument("--local-rank", "--local_rank", dest="local_rank", type=int, help=argparse.SUPPRESS)
    t.set_defaults(func=_train)


def _train(args) -> int:
    import pointfusion
    from . import checkpoint as ckpt
    from .training import TrainConfig, Trainer, apply_overrides, config_from_dict, load_config

    if args.device is not None and args.device != "auto":
        _device_arg(args.device, "train")
    if args.use_reference:
        pointfusion.set_use_reference(True)
    if args.local_rank is not None:
        os.environ.setdefault("LOCAL_RANK", str(args.local_rank))
    overrides = list(args.set or [])
    for flag, key in (("output_dir", "output_dir"), ("max_steps", "max_steps"), ("max_minutes", "max_minutes"),
                      ("device", "device")):
        if getattr(args, flag) is not None:
            overrides.append(f"{key}={getattr(args, flag)}")
    resume = None
    if args.resume is not None:
        if args.resume == "auto" or args.resume == "":
            base = apply_overrides(load_config(args.config) if args.config else TrainConfig(), overrides)
            resume = ckpt.read_latest(Path(base.output_dir) / "checkpoints")
            if resume is None and args.resume == "":
                raise FileNotFoundError(f"pointfusion train --resume: no checkpoint in {base.output_dir}/checkpoints "
                                        "(use --resume auto to start a new run when there is none)")
        else:
            resume = ckpt.resolve_checkpoint(args.resume)
    if args.config:
        cfg = load_config(args.config)
    elif resume is not None:  # continue with the run's own config
        cfg = config_from_dict(json.loads((Path(resume) / "config.json").read_text()),
                               source=f"{resume}/config.json")
    else:
        cfg = TrainConfig()
    cfg = apply_overrides(cfg, overrides)
    init = None
    if args.init_weights:
        from .inference import checkpoint_path
        try:
            init = checkpoint_path(args.init_weights)  # a shipped name (pointfusion-small) or a path
        except (FileNotFoundError, ckpt.CheckpointError) as e:
            raise type(e)(f"pointfusion train --init-weights {args.init_weights}: {e}") from None
    with Trainer(cfg, resume=resume, init_weights=init) as trainer:
        if trainer.info.is_main:
            what = (f"resuming {resume} at step {trainer.step}" if resume is not None else
                    f"new run from the weights of {args.init_weights}" if args.init_weights else "new run")
            n = sum(p.numel() for p in trainer.model.parameters())
            print(f"pointfusion train: {what}; {n:,} parameters on {trainer.device} x {trainer.info.world_size}, "
                  f"global batch {trainer.global_batch}, {trainer.total_steps} steps in all; "
                  f"output {cfg.output_dir}", flush=True)
        summary = trainer.fit()
        if trainer.info.is_main:
            val = "; ".join(f"val rmse@{c} pts {m['rmse']:.4f} m" for c, m in summary["val"].items())
            print(f"pointfusion train: {summary['stopped']} at step {summary['step']} ({summary['samples_seen']} "
                  f"samples, epoch {summary['epoch']}), loss {summary['last_loss']:.4f}"
                  f"{'; ' + val if val else ''}; checkpoint {summary['checkpoint']}", flush=True)
        if summary["stopped"] == "signal":  # Ctrl-C (SIGINT) or SIGTERM: stopped with a checkpoint, not done
            sig = trainer._stop_signal
            return 128 + int(sig) if sig is not None else EXIT_INTERRUPTED
    return 0

