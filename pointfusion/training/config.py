"""Training configuration: dataclasses with the paper recipe as defaults, config files, ``key=value`` overrides.

Config files: **JSON** (``.json``, always available), **TOML** (``.toml``; Python >= 3.11's ``tomllib``, or the
``tomli`` package on older Pythons) and **YAML** (``.yaml``/``.yml``, only when PyYAML is installed). The keys are
those of :class:`TrainConfig`, sections as nested tables/objects; a file may give any subset. The resolved config
is always saved as JSON (``config.json`` beside every checkpoint), which any of these loaders reads back.

Overrides are ``dotted.key=value`` strings (``pointfusion train --set optim.lr=3e-4 --set data.image_size=96,128``):
the value is parsed as JSON when it parses (numbers, ``true``/``false``, ``[96, 128]``, ``{"uniform": 1}``),
otherwise taken as a string; comma-separated values fill tuple fields. Sections are reached with dots
(``model.width=0.25``), and keys into dict fields may go one level deeper (``data.patterns.sfm=0``). An unknown
key is an error that lists the valid ones.

Words: *validation* is the evaluation on the validation frames (the ``validate`` key turns it on,
:meth:`pointfusion.training.Trainer.validate` runs it); settings are *checked* (:meth:`TrainConfig.check`).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Sequence, Tuple

from ..models.config import ModelConfig

__all__ = ["TrainConfig", "DataConfig", "OptimConfig", "LossConfig", "CheckpointConfig", "load_config",
           "config_from_dict", "config_to_dict", "apply_overrides", "RUN_LENGTH_KEYS"]

# One dataclass per config section; their alike runs of `name: type = default` lines are data, not repeated logic.


@dataclass
class DataConfig:
    """Training and validation data (synthetic scenes of :mod:`pointfusion.data`).

    Attributes:
        kind: ``"indoor"``, ``"outdoor"`` or ``"mixed"`` (each scene indoor or outdoor by its index).
        outdoor_fraction: share of outdoor scenes when ``kind="mixed"``.
        image_size: (H, W) of the training images, pixels.
        train_scenes: number of distinct training scenes, reshuffled every pass; 0 renders a new scene for every
            sample (the generator is procedural, so data never repeats).
        points_min, points_max: range of the number of input points per sample (drawn log-uniformly in
            ``[max(points_min, 1), points_max]``, so few-point cases are common).
        points_focus, points_focus_fraction: with probability ``points_focus_fraction`` the count is drawn
            log-uniformly in ``points_focus`` = (lo, hi) instead (the counts users have most often: SfM, SLAM and
            AR give hundreds to a few thousand points).
        zero_points_fraction: share of samples with no point at all (monocular depth).
        patterns: point pattern -> weight; names of :data:`pointfusion.training.data.PATTERNS`.
        augment: the paper's augmentation (rotation, flip, window drop, colour jitter) on training samples.
        shadows: shadow rays in the renderer (about 2x slower on the CPU).
        doorways: share of indoor scenes that open onto a deeper space (:class:`pointfusion.data.SyntheticScenes`);
            0 renders the scenes of earlier versions.
        num_workers: DataLoader worker processes rendering training samples (0: in the training process).
        render_device: ``"cpu"`` (in the workers), or ``"train"``: render on the training device in the main
            process (fast on a GPU; then ``num_workers`` must be 0).
        val_samples: validation scenes (a fixed set of the ``val`` split, never trained on).
        val_points: point counts of the validation runs; each validation scene is evaluated at each count.
        val_pattern: point pattern of the validation runs.
    """

    kind: str = "mixed"
    outdoor_fraction: float = 0.25
    image_size: Tuple[int, int] = (228, 304)
    train_scenes: int = 0
    points_min: int = 0
    points_max: int = 1000
    points_focus: Tuple[int, int] = (100, 2000)
    points_focus_fraction: float = 0.0
    zero_points_fraction: float = 0.05
    patterns: Dict[str, float] = field(default_factory=lambda: {"uniform": 0.4, "sfm": 0.4, "lidar": 0.2})
    augment: bool = True
    shadows: bool = True
    doorways: float = 0.0
    num_workers: int = 2
    render_device: str = "cpu"
    val_samples: int = 64
    val_points: Tuple[int, ...] = (0, 32, 200)
    val_pattern: str = "uniform"


@dataclass
class OptimConfig:
    """Adam and the learning-rate schedule (paper §4: Adam 0.9/0.999/1e-8, lr 1.2e-4, x0.94 every 5 epochs from
    epoch 10).

    Attributes:
        lr: initial learning rate.
        betas, eps, weight_decay: Adam's.
        lr_decay: factor applied every ``lr_decay_every`` epochs, the first time at epoch ``lr_decay_start``
            (0-based): epochs 0-9 use ``lr``, 10-14 ``0.94 lr``, 15-19 ``0.94^2 lr``...
        grad_clip: clip the global gradient norm to this (0: no clipping).
        schedule: ``"paper"`` (the step decay above, per epoch) or ``"cosine"``: linear warm-up over
            ``warmup_samples``, then cosine from ``lr`` down to ``min_lr_ratio x lr`` at ``horizon_samples`` (made
            for short budgets). The cosine starts at sample ``schedule_start`` (a warm restart when a run is
            resumed with a new horizon); it is a function of the samples seen, so a resumed run continues it.
        warmup_samples, horizon_samples, min_lr_ratio, schedule_start: the cosine schedule's settings
            (``horizon_samples`` 0: the run's length, ``epochs x epoch_samples`` or ``max_steps`` batches).
        horizon_minutes: > 0: the cosine also reaches its floor after this many minutes of training (the run's
            ``train_seconds``, kept across ``--resume``), whichever of the two horizons comes first. For time-boxed
            runs on a machine whose samples per second are not known beforehand (a GPU call of a few minutes): set
            it a little below ``max_minutes``, which also counts checkpoint time. Not with ``schedule_start``.
    """

    lr: float = 1.2e-4
    betas: Tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    weight_decay: float = 0.0
    lr_decay: float = 0.94
    lr_decay_every: int = 5
    lr_decay_start: int = 10
    grad_clip: float = 0.0
    schedule: str = "paper"
    warmup_samples: int = 2000
    horizon_samples: int = 0
    min_lr_ratio: float = 0.05
    schedule_start: int = 0
    horizon_minutes: float = 0.0


@dataclass
class LossConfig:
    """The multi-scale Hu et al. loss (:func:`pointfusion.losses.multiscale_loss`).

    Attributes:
        gammas: per-scale weights, finest first; empty: the paper's (1, 0.75, 0.5, 0.25, 0.125), halved further for
            a sixth scale and cut for fewer.
        alpha, lam, mu: log offset, gradient-term and normal-term weights (0.5, 1, 1 as Hu et al.).
        l1: weight of the log-L1 term (:func:`pointfusion.losses.log_l1_loss`) beside the Hu loss (0: the paper).
        l2: weight of the depth-scaled L2 term (:func:`pointfusion.losses.scaled_l2_loss`), RMSE's own (0: the paper).
    """

    gammas: Tuple[float, ...] = ()
    alpha: float = 0.5
    lam: float = 1.0
    mu: float = 1.0
    l1: float = 0.0
    l2: float = 0.0


@dataclass
class CheckpointConfig:
    """What a checkpoint holds and when it is written (see :mod:`pointfusion.checkpoint`).

    Attributes:
        every_steps: also write a checkpoint every this many steps (0: only at the end of each epoch and when the
            run stops).
        keep_last: checkpoint directories kept (older ones are deleted; 0 keeps all).
        shard_mib: split weight files into shards below this many MiB (0: one file each); e.g. 15 for transfers
            limited to 16 MiB per file.
        weights_dtype: ``"float32"`` or ``"bfloat16"`` for the model weight files (bf16 halves them; the float32
            weights are then kept in the training state, so resuming stays exact).
        training_state: save the optimizer, scheduler, RNG states and float32 weights for an exact ``--resume``
            (without it, a resume restarts the optimizer from the saved weights and data position).
    """

    every_steps: int = 0
    keep_last: int = 3
    shard_mib: float = 0.0
    weights_dtype: str = "float32"
    training_state: bool = True


@dataclass
class TrainConfig:
    """Everything a training run needs; defaults are the paper's recipe on the synthetic scenes.

    Attributes:
        output_dir: run folder: ``checkpoints/``, ``train_log.csv``, ``val_log.csv``, ``config.json``,
            ``tensorboard/``.
        seed: seeds the model initialisation and every data draw (sample ``i`` of the stream is a function of
            ``seed`` and ``i`` only).
        model: the network (:class:`pointfusion.models.ModelConfig`: ``preset`` and
            :class:`pointfusion.models.PointFusionConfig` fields), e.g. ``{width = 0.25}`` (the small CPU model).
        batch_size: samples per step **per process**; the global batch is ``batch_size x world_size``.
        epochs: epochs to train (the paper: 150).
        epoch_samples: samples per epoch (the paper: 60,000, NYU's training set size).
        max_steps: stop after this many optimizer steps in total (0: no limit).
        max_minutes: stop (with a checkpoint) after this many minutes of this process (0: no limit).
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"``; under torchrun each process takes
            ``cuda:LOCAL_RANK``.
        amp: ``"auto"`` (bf16 autocast on CUDA, off on the CPU), ``"bf16"`` or ``"off"``.
        log_every: write a row of ``train_log.csv`` (and TensorBoard) every this many steps.
        progress: tqdm progress bar when tqdm is installed.
        tensorboard: TensorBoard scalars when ``torch.utils.tensorboard`` works (needs the tensorboard package).
        validate: run the validation (metrics on the validation frames) at the end of every epoch.
        find_unused_parameters: DDP's option (not needed for Point-Fusion: a batch always has at least one point
            slot, so every parameter takes part in every step).
    """

    output_dir: str = "runs/pointfusion"
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    batch_size: int = 32
    epochs: int = 150
    epoch_samples: int = 60000
    max_steps: int = 0
    max_minutes: float = 0.0
    device: str = "auto"
    amp: str = "auto"
    log_every: int = 10
    progress: bool = True
    tensorboard: bool = True
    validate: bool = True
    find_unused_parameters: bool = False

    def check(self) -> None:
        """Raises ValueError naming the first setting out of range."""
        _check_config(self)


RUN_LENGTH_KEYS = ("output_dir", "epochs", "max_steps", "max_minutes", "progress", "tensorboard", "log_every",
                   "device", "validate", "find_unused_parameters", "data.num_workers", "data.val_samples",
                   "data.val_points", "data.val_pattern", "checkpoint.every_steps", "checkpoint.keep_last",
                   "checkpoint.shard_mib", "checkpoint.weights_dtype", "checkpoint.training_state",
                   "optim.horizon_samples", "optim.schedule_start", "optim.horizon_minutes")
"""Keys that may differ between a run and its ``--resume`` without changing the trained weights (run length,
logging, validation, checkpoint format)."""


# ---- dict <-> dataclass ----------------------------------------------------------------------------------------
def config_to_dict(cfg: TrainConfig) -> dict:
    """The config as plain JSON types (tuples become lists; the ``model`` section holds the given fields only)."""
    d = dataclasses.asdict(cfg)
    d["model"] = cfg.model.to_dict()
    return json.loads(json.dumps(d))


def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    """``value`` converted to the annotated type ``tp``; errors name ``key`` and ``source``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    def bad(expected: str):
        return ValueError(f"{source}: {key} must be {expected}, got {value!r}")

    if origin is typing.Union:  # Optional[X]
        if value is None:
            return None
        return _coerce(value, next(a for a in args if a is not type(None)), key, source)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise bad("true or false")
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise bad("an integer")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise bad("a string")
        return value
    if origin is tuple:
        if isinstance(value, str):
            value = [v for v in value.replace(" ", "").split(",") if v]
            value = [json.loads(v) if _is_json(v) else v for v in value]
        if not isinstance(value, (list, tuple)):
            raise bad("a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]", source) for i, v in enumerate(value))
        if len(value) != len(args):
            raise bad(f"a list of {len(args)} values")
        return tuple(_coerce(v, a, f"{key}[{i}]", source) for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise bad("a table/object of key = value")
        vtype = args[1] if args else Any
        return {str(k): (v if vtype is Any else _coerce(v, vtype, f"{key}.{k}", source)) for k, v in value.items()}
    return value


def _is_json(s: str) -> bool:
    try:
        json.loads(s)
        return True
    except ValueError:
        return False


def _from_dict(cls, d: dict, prefix: str, source: str):
    if not isinstance(d, dict):
        raise ValueError(f"{source}: {prefix.rstrip('.') or 'the config'} must be a table/object, got {d!r}")
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for k, v in d.items():
        if k not in names:
            raise ValueError(f"{source}: unknown key {prefix + k!r}; valid keys here: {', '.join(names)}")
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            kwargs[k] = _from_dict(tp, v, f"{prefix}{k}.", source)
        else:
            kwargs[k] = _coerce(v, tp, prefix + k, source)
    return cls(**kwargs)


def config_from_dict(d: dict, *, source: str = "config") -> TrainConfig:
    """Builds a :class:`TrainConfig` from a (partial) nested dict; missing keys keep their defaults.

    Raises:
        ValueError: an unknown key or a value of the wrong type, naming the dotted key and ``source``.
    """
    cfg = _from_dict(TrainConfig, d, "", source)
    _check_config(cfg, source)
    return cfg


def load_config(path) -> TrainConfig:
    """Reads a config file (.json, .toml, .yaml/.yml; see the module docstring).

    Raises:
        FileNotFoundError: no such file. ValueError: unknown extension, a parse error or a bad key/value.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pointfusion train: --config {path}: no such file")
    suffix = path.suffix.lower()
    text = path.read_text()
    try:
        if suffix == ".json":
            data = json.loads(text)
        elif suffix == ".toml":
            data = _toml().loads(text)
        elif suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError as e:
                raise ValueError(f"pointfusion train: --config {path}: YAML needs PyYAML (pip install pyyaml); "
                                 "or use a .json or .toml config") from e
            data = yaml.safe_load(text) or {}
        else:
            raise ValueError(f"pointfusion train: --config {path}: unknown config format {suffix!r} "
                             "(use .json, .toml, .yaml or .yml)")
    except ValueError:
        raise
    except Exception as e:  # the parsers' own error classes (TOMLDecodeError is a ValueError; YAMLError is not)
        raise ValueError(f"pointfusion train: --config {path}: cannot parse: {e}") from e
    return config_from_dict(data, source=f"config file {path}")


def _toml():
    if sys.version_info >= (3, 11):
        import tomllib
        return tomllib
    try:
        import tomli
    except ImportError as e:
        raise ValueError("TOML config files need Python >= 3.11 or the tomli package (pip install tomli); "
                         "or use a .json config") from e
    return tomli


def apply_overrides(cfg: TrainConfig, overrides: Sequence[str], *, source: str = "--set") -> TrainConfig:
    """Returns a copy of ``cfg`` with ``dotted.key=value`` overrides applied (see the module docstring).

    Raises:
        ValueError: a malformed override, an unknown key or a bad value, naming the override.
    """
    d = config_to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"{source} {item!r}: expected key=value, e.g. optim.lr=1e-4")
        key, raw = item.split("=", 1)
        key = key.strip()
        value = json.loads(raw) if _is_json(raw) else raw
        parts = key.split(".")
        node, cls = d, TrainConfig
        for depth, part in enumerate(parts[:-1]):
            names = [f.name for f in dataclasses.fields(cls)] if cls is not None else None
            if names is not None and part not in names:
                raise ValueError(f"{source} {item!r}: unknown key {'.'.join(parts[:depth + 1])!r}; valid keys: "
                                 f"{', '.join(names)}")
            if not isinstance(node.get(part), dict):
                raise ValueError(f"{source} {item!r}: {'.'.join(parts[:depth + 1])!r} is not a section")
            tp = _hints(cls)[part] if cls is not None else None
            cls = tp if tp is not None and dataclasses.is_dataclass(tp) else None
            node = node[part]
        if cls is not None and parts[-1] not in [f.name for f in dataclasses.fields(cls)]:
            raise ValueError(f"{source} {item!r}: unknown key {key!r}; valid keys: "
                             f"{', '.join(f.name for f in dataclasses.fields(cls))}")
        node[parts[-1]] = value
    return config_from_dict(d, source=source)


def config_diff(a: TrainConfig, b: TrainConfig) -> Dict[str, Tuple[Any, Any]]:
    """``{dotted key: (value in a, value in b)}`` for every leaf that differs."""
    out = {}

    def walk(x, y, prefix):
        for k in sorted(set(x) | set(y)):
            vx, vy = x.get(k), y.get(k)
            if isinstance(vx, dict) and isinstance(vy, dict) and k != "model" and k != "patterns":
                walk(vx, vy, f"{prefix}{k}.")
            elif vx != vy:
                out[prefix + k] = (vx, vy)

    walk(config_to_dict(a), config_to_dict(b), "")
    return out


def _check_config(cfg: TrainConfig, source: str = "config") -> None:
    d, o, c = cfg.data, cfg.optim, cfg.checkpoint

    def need(cond: bool, key: str, what: str, value):
        if not cond:
            raise ValueError(f"{source}: {key} must be {what}, got {value!r}")

    need(d.kind in ("indoor", "outdoor", "mixed"), "data.kind", "'indoor', 'outdoor' or 'mixed'", d.kind)
    need(0.0 <= d.outdoor_fraction <= 1.0, "data.outdoor_fraction", "in [0, 1]", d.outdoor_fraction)
    need(all(s >= 8 for s in d.image_size), "data.image_size", "(H, W) with both >= 8", d.image_size)
    need(d.train_scenes >= 0, "data.train_scenes", ">= 0", d.train_scenes)
    need(0.0 <= d.doorways <= 1.0, "data.doorways", "in [0, 1]", d.doorways)
    need(0 <= d.points_min <= d.points_max, "data.points_min/points_max", "0 <= min <= max",
         (d.points_min, d.points_max))
    need(0.0 <= d.zero_points_fraction <= 1.0, "data.zero_points_fraction", "in [0, 1]", d.zero_points_fraction)
    need(bool(d.patterns) and all(w >= 0 for w in d.patterns.values()) and sum(d.patterns.values()) > 0,
         "data.patterns", "a non-empty {pattern: weight >= 0} with a positive sum", d.patterns)
    need(d.num_workers >= 0, "data.num_workers", ">= 0", d.num_workers)
    need(d.render_device in ("cpu", "train"), "data.render_device", "'cpu' or 'train'", d.render_device)
    need(d.render_device == "cpu" or d.num_workers == 0, "data.num_workers",
         "0 when data.render_device='train' (rendering happens in the training process)", d.num_workers)
    need(d.val_samples >= 0, "data.val_samples", ">= 0", d.val_samples)
    need(all(n >= 0 for n in d.val_points), "data.val_points", "counts >= 0", d.val_points)
    need(o.lr > 0, "optim.lr", "> 0", o.lr)
    need(all(0 <= b < 1 for b in o.betas), "optim.betas", "two values in [0, 1)", o.betas)
    need(o.eps > 0, "optim.eps", "> 0", o.eps)
    need(0 < o.lr_decay <= 1, "optim.lr_decay", "in (0, 1]", o.lr_decay)
    need(o.lr_decay_every >= 1, "optim.lr_decay_every", ">= 1", o.lr_decay_every)
    need(o.lr_decay_start >= 0, "optim.lr_decay_start", ">= 0", o.lr_decay_start)
    need(o.grad_clip >= 0, "optim.grad_clip", ">= 0", o.grad_clip)
    need(o.schedule in ("paper", "cosine"), "optim.schedule", "'paper' or 'cosine'", o.schedule)
    need(o.warmup_samples >= 0, "optim.warmup_samples", ">= 0", o.warmup_samples)
    need(o.horizon_samples >= 0, "optim.horizon_samples", ">= 0", o.horizon_samples)
    need(0 <= o.min_lr_ratio <= 1, "optim.min_lr_ratio", "in [0, 1]", o.min_lr_ratio)
    need(o.schedule_start >= 0, "optim.schedule_start", ">= 0", o.schedule_start)
    need(o.horizon_minutes >= 0, "optim.horizon_minutes", ">= 0", o.horizon_minutes)
    need(o.horizon_minutes == 0 or o.schedule_start == 0, "optim.horizon_minutes",
         "0 when optim.schedule_start is set (the clock counts from the run's first step)", o.horizon_minutes)
    need(cfg.loss.l1 >= 0, "loss.l1", ">= 0", cfg.loss.l1)
    need(cfg.loss.l2 >= 0, "loss.l2", ">= 0", cfg.loss.l2)
    need(1 <= d.points_focus[0] <= d.points_focus[1], "data.points_focus", "(lo, hi) with 1 <= lo <= hi",
         d.points_focus)
    need(0 <= d.points_focus_fraction <= 1, "data.points_focus_fraction", "in [0, 1]", d.points_focus_fraction)
    need(cfg.loss.alpha > 0, "loss.alpha", "> 0", cfg.loss.alpha)
    need(c.every_steps >= 0, "checkpoint.every_steps", ">= 0", c.every_steps)
    need(c.keep_last >= 0, "checkpoint.keep_last", ">= 0", c.keep_last)
    need(c.shard_mib >= 0, "checkpoint.shard_mib", ">= 0 (0: no sharding)", c.shard_mib)
    need(c.weights_dtype in ("float32", "bfloat16"), "checkpoint.weights_dtype", "'float32' or 'bfloat16'",
         c.weights_dtype)
    need(cfg.batch_size >= 1, "batch_size", ">= 1", cfg.batch_size)
    need(cfg.epochs >= 1, "epochs", ">= 1", cfg.epochs)
    need(cfg.epoch_samples >= 1, "epoch_samples", ">= 1", cfg.epoch_samples)
    need(cfg.max_steps >= 0, "max_steps", ">= 0", cfg.max_steps)
    need(cfg.max_minutes >= 0, "max_minutes", ">= 0", cfg.max_minutes)
    need(cfg.amp in ("auto", "bf16", "off"), "amp", "'auto', 'bf16' or 'off'", cfg.amp)
    need(cfg.log_every >= 1, "log_every", ">= 1", cfg.log_every)
    need(cfg.device == "auto" or cfg.device == "cpu" or cfg.device.startswith("cuda"), "device",
         "'auto', 'cpu' or 'cuda[:i]'", cfg.device)
