"""``pointfusion`` command line: ``train``, ``eval``, ``predict``, ``bench``, ``info``.

Also ``python -m pointfusion ...`` (which ``torchrun -m pointfusion train ...`` uses). Run ``pointfusion CMD -h``
for each command's options. A failure prints one line, ``pointfusion CMD: error: --ARG VALUE: what is wrong``, and
exits with status 2 for a usage error (a bad or missing argument, a path that is not there), 1 for a data error
(a corrupt or inconsistent file, a checkpoint that does not load) and 130 after Ctrl-C (``POINTFUSION_DEBUG=1``
shows the traceback instead). Arguments are checked before any expensive work (loading the model, inference).

Imports are lazy: torch, numpy and the model load only in the command that needs them.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import List, Optional

__all__ = ["main", "build_parser", "UsageError", "DataError"]

EXIT_USAGE, EXIT_DATA, EXIT_INTERRUPTED = 2, 1, 130


class UsageError(ValueError):
    """A bad argument: exit status 2."""


class DataError(ValueError):
    """Inputs that are there but unusable (corrupt, inconsistent): exit status 1."""


@contextlib.contextmanager
def _about(flag: str, value):
    """Re-raise a file's DataFormatError as a DataError naming the argument and its value."""
    from .data import DataFormatError

    try:
        yield
    except DataFormatError as e:
        inner = "" if Path(e.path) == Path(str(value)) else f"{e.path}: "
        raise DataError(f"{flag} {value}: {inner}{e.problem}") from e


# ---- train -----------------------------------------------------------------------------------------------------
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
    with Trainer(cfg, resume=resume) as trainer:
        if trainer.info.is_main:
            what = f"resuming {resume} at step {trainer.step}" if resume is not None else "new run"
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


# ---- shared argument checks ------------------------------------------------------------------------------------
def _device_arg(text: str, cmd: str):
    """A torch.device that exists here, else a UsageError naming --device."""
    import torch

    try:
        dev = torch.device(text)
    except (RuntimeError, ValueError) as e:
        raise UsageError(f"pointfusion {cmd}: --device {text}: not a device (cpu, cuda, cuda:1, ...): {e}") from e
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = ("this torch has no CUDA support" if torch.version.cuda is None
                   else f"torch.cuda.is_available() is False (torch built for CUDA {torch.version.cuda})")
            raise UsageError(f"pointfusion {cmd}: --device {text}: no CUDA device here ({why}); use --device cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise UsageError(f"pointfusion {cmd}: --device {text}: only {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps" and not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
        raise UsageError(f"pointfusion {cmd}: --device {text}: MPS is not available here; use --device cpu")
    return dev


def _out_dir_arg(text: str, cmd: str) -> Path:
    """Creates --out (and its parents) and checks that a file can be written there, before any real work."""
    import tempfile

    out = Path(text)
    if out.exists() and not out.is_dir():
        raise UsageError(f"pointfusion {cmd}: --out {text}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise UsageError(f"pointfusion {cmd}: --out {text}: cannot write there ({e.strerror or e})") from e
    return out


def _file_arg(text: str, flag: str, cmd: str, *, folder_ok: bool = False) -> Path:
    p = Path(text)
    if not p.exists():
        raise UsageError(f"pointfusion {cmd}: {flag} {text}: no such file or directory")
    if p.is_dir() and not folder_ok:
        raise UsageError(f"pointfusion {cmd}: {flag} {text}: is a folder, not a file")
    return p


def _positive(value: Optional[float], flag: str, cmd: str, *, minimum: float = 0.0) -> Optional[float]:
    import math

    if value is not None and not (math.isfinite(value) and value > minimum):
        raise UsageError(f"pointfusion {cmd}: {flag} {value:g}: must be a finite number > {minimum:g}")
    return value


def _invalid_arg(text: Optional[str], cmd: str):
    if text is None:
        return (65535,)
    if text.strip().lower() in ("", "none"):
        return ()
    try:
        vals = tuple(int(t) for t in text.replace(",", " ").split())
    except ValueError:
        vals = None
    if not vals or any(not 0 < v <= 65535 for v in vals):
        raise UsageError(f"pointfusion {cmd}: --depth-invalid {text!r}: expected stored values 1..65535, comma-"
                         "separated, or 'none' (0 is always invalid)")
    return vals


def _depth_rule(args, cmd: str) -> dict:
    """depth_scale, max_depth and invalid from --sensor, --depth-scale, --max-depth and --depth-invalid."""
    from .data import depth_convention

    conv = {}
    if getattr(args, "sensor", None):
        try:
            conv = depth_convention(args.sensor)
        except ValueError as e:
            raise UsageError(f"pointfusion {cmd}: --sensor {args.sensor}: {e}") from e
    scale = _positive(args.depth_scale, "--depth-scale", cmd)
    max_depth = _positive(args.max_depth, "--max-depth", cmd)
    return {"depth_scale": scale if scale is not None else conv.get("scale"),
            "max_depth": max_depth if max_depth is not None else conv.get("max_depth"),
            "invalid": _invalid_arg(args.depth_invalid, cmd) if args.depth_invalid is not None
            else tuple(conv.get("invalid", (65535,)))}


def _load_checkpoint(args, cmd: str, device):
    """(model, checkpoint folder); a checkpoint that is there but does not load is a DataError."""
    import pickle

    from .checkpoint import CheckpointError
    from .inference import _cached_model, _resolve

    try:
        ckpt_dir = _resolve(args.checkpoint)
    except FileNotFoundError as e:
        raise UsageError(f"pointfusion {cmd}: --checkpoint {args.checkpoint or '(default)'}: {e}") from e
    try:
        return _cached_model(ckpt_dir, device), ckpt_dir
    except (CheckpointError, pickle.UnpicklingError, EOFError) as e:
        raise DataError(f"pointfusion {cmd}: --checkpoint {args.checkpoint or ckpt_dir}: {e}") from e


# ---- eval ------------------------------------------------------------------------------------------------------
def _eval(args) -> int:
    from .evaluate import DEFAULT_PATTERNS, evaluate, open_frames, parse_counts, write_report

    counts = parse_counts(args.counts)
    out = _out_dir_arg(args.out, "eval")
    device = _device_arg(args.device, "eval") if args.device else None
    if args.samples is not None and args.samples < 1:
        raise UsageError(f"pointfusion eval: --samples {args.samples}: must be >= 1")
    intrinsics = _intrinsics_arg(args.intrinsics, "eval") if args.intrinsics else None
    depth_K = _intrinsics_arg(args.depth_intrinsics, "eval", "--depth-intrinsics") if args.depth_intrinsics else None
    rule = _depth_rule(args, "eval")
    kind, _, folder = args.data.partition(":")
    if kind in ("rgbd", "tum", "scannet", "nyu", "kitti", "kitti-lidar") and folder and not Path(folder).exists():
        raise UsageError(f"pointfusion eval: --data {args.data}: {folder}: no such file or directory")
    with _about("--data", args.data):
        frames, protocol = open_frames(args.data, samples=args.samples, depth_scale=rule["depth_scale"],
                                       intrinsics=intrinsics, image_size=_size_arg(args.image_size, "eval"),
                                       rgb_glob=args.rgb_glob, depth_glob=args.depth_glob,
                                       max_depth=rule["max_depth"], invalid=rule["invalid"],
                                       depth_intrinsics=depth_K)
        if len(frames) == 0:
            raise DataError(f"pointfusion eval: --data {args.data}: no frames")
        frames[0]  # noqa: B018 - read one frame now: a broken folder fails before the model loads
    model, ckpt_path = None, None
    if not args.no_model:
        import torch

        model, ckpt_path = _load_checkpoint(args, "eval", device or torch.device(
            "cuda" if torch.cuda.is_available() else "cpu"))
    patterns = _list_arg(args.patterns) if args.patterns else (["scan"] if protocol == "kitti"
                                                               else list(DEFAULT_PATTERNS))
    baselines = [] if args.no_baselines else (_list_arg(args.baselines) if args.baselines else None)
    with _about("--data", args.data):
        results = evaluate(model, frames, counts=counts, patterns=patterns, baselines=baselines,
                           protocol=protocol, seed=args.seed, progress=args.progress)
    results.update(data=args.data, checkpoint=str(ckpt_path) if ckpt_path else None)
    paths = write_report(results, out, title=f"Sparsity sweep on {args.data}")
    print(Path(paths["markdown"]).read_text())
    print(f"pointfusion eval: wrote {', '.join(str(p) for p in paths.values() if p is not None)}")
    return 0


# ---- predict ---------------------------------------------------------------------------------------------------
def _numbers(text: str) -> Optional[List[float]]:
    try:
        return [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        return None


def _intrinsics_arg(text: str, cmd: str, flag: str = "--intrinsics"):
    """``fx,fy,cx,cy``, 9 numbers (row-major 3x3) or a file -> [3, 3]."""
    import numpy as np

    nums = _numbers(text)
    if nums is None or not nums:
        p = Path(text)
        if not p.is_file():
            raise UsageError(f"pointfusion {cmd}: {flag} {text}: neither numbers (fx,fy,cx,cy) nor an existing file")
        from .data import read_intrinsics
        with _about(flag, text):
            return np.asarray(read_intrinsics(p), dtype=np.float64)
    if len(nums) == 4:
        fx, fy, cx, cy = nums
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    elif len(nums) == 9:
        K = np.array(nums, dtype=np.float64).reshape(3, 3)
    else:
        raise UsageError(f"pointfusion {cmd}: {flag} {text!r}: expected 4 numbers (fx,fy,cx,cy), 9 (a 3x3 "
                         f"matrix, row-major) or a file; got {len(nums)} numbers")
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise UsageError(f"pointfusion {cmd}: {flag} {text!r}: not a pinhole matrix [[fx, s, cx], "
                         f"[0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return K


def _size_arg(text: str, cmd: str):
    nums = _numbers(text)
    if not nums or len(nums) != 2 or min(nums) < 8 or any(n != int(n) for n in nums):
        raise UsageError(f"pointfusion {cmd}: --image-size must be H,W (integers >= 8), got {text!r}")
    return int(nums[0]), int(nums[1])


def _list_arg(text: str) -> List[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _load_points(args, image_hw, K):
    """(points [N, 3] float32 camera frame, K [3, 3], where K came from) from --points."""
    from .data.point_files import PointFileError, load_point_file

    _file_arg(args.points, "--points", "predict", folder_ok=True)
    try:  # the depth options are checked only where the file's format uses them
        return load_point_file(
            args.points, image_hw, K, image_name=args.colmap_image or Path(args.image).name, calib=args.calib,
            kitti=args.kitti, depth_rule=lambda: _depth_rule(args, "predict"),
            depth_intrinsics=lambda: _intrinsics_arg(args.depth_intrinsics, "predict", "--depth-intrinsics")
            if args.depth_intrinsics else None)
    except PointFileError as e:
        raise (UsageError if e.usage else DataError)(f"pointfusion predict: {e}") from e


def _colormap(x):
    """[H, W] in [0, 1] -> uint8 [H, W, 3] with matplotlib's 'turbo' when installed, else a built-in ramp through
    plasma's key colours (plasma is CC0)."""
    import numpy as np

    try:
        from matplotlib import colormaps
        return (colormaps["turbo"](x)[..., :3] * 255).round().astype(np.uint8)
    except ImportError:
        keys = np.array([[13, 8, 135], [126, 3, 168], [204, 71, 120], [248, 149, 64], [240, 249, 33]], np.float64)
        pos = x * (len(keys) - 1)
        i = np.clip(pos.astype(int), 0, len(keys) - 2)
        f = (pos - i)[..., None]
        return np.clip((1 - f) * keys[i] + f * keys[i + 1], 0, 255).round().astype(np.uint8)


def _colour_depth(depth):
    """Inverse depth, 2nd-98th percentile range -> colours (near = warm/bright)."""
    import numpy as np

    inv = 1.0 / np.maximum(depth, 1e-6)
    lo, hi = np.percentile(inv, [2, 98])
    return _colormap(np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1))


def _note(cmd: str):
    def note(msg: str) -> None:
        print(f"pointfusion {cmd}: {msg}", file=sys.stderr, flush=True)
    return note


def _predict(args) -> int:
    import time

    import numpy as np
    import torch

    from . import data
    from .data._common import atomic_write
    from .inference import check_intrinsics, predict

    t_start = time.perf_counter()
    # every argument first: nothing below this block may fail on an argument after the model has run
    image = _file_arg(args.image, "--image", "predict")
    out = _out_dir_arg(args.out, "predict")
    device = _device_arg(args.device, "predict") if args.device else \
        torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if args.max_side is not None and args.max_side != 0 and args.max_side < 8:
        raise UsageError(f"pointfusion predict: --max-side {args.max_side}: must be >= 8 (0 = full size)")
    K = _intrinsics_arg(args.intrinsics, "predict") if args.intrinsics else None
    with _about("--image", args.image):
        rgb = data.read_rgb(image)
    H, W = rgb.shape[:2]
    points, K, K_from = _load_points(args, (H, W), K)
    problem = check_intrinsics(K, (H, W), K_from)
    if problem:
        raise UsageError(f"pointfusion predict: {problem}")
    if len(points) == 0:
        _note("predict")(f"warning: --points {args.points} holds no points (in front of the camera): the depth "
                         "comes from the image alone, in the scale the model learnt")
    model, ckpt_dir = _load_checkpoint(args, "predict", device)
    import warnings

    from .inference import InputWarning

    with warnings.catch_warnings():
        if len(points) == 0:
            warnings.simplefilter("ignore", InputWarning)  # said above
        pred = predict(rgb, points, K, checkpoint=ckpt_dir, device=device, max_side=args.max_side or None,
                       progress=_note("predict"))
    stem = image.stem
    scale = 256.0 if args.kitti else 1000.0
    files = {"depth_png": out / f"{stem}_depth.png", "depth_npy": out / f"{stem}_depth.npy",
             "depth_color": out / f"{stem}_depth_color.png", "confidence": out / f"{stem}_confidence.png",
             "ply": out / f"{stem}.ply"}
    data.write_depth_png(files["depth_png"], pred.depth, scale)
    with atomic_write(files["depth_npy"]) as f:
        np.save(f, pred.depth.astype(np.float32))
    data.write_rgb(files["depth_color"], _colour_depth(pred.depth))
    conf_rgb = np.repeat(np.clip(np.rint(pred.confidence * 255), 0, 255).astype(np.uint8)[..., None], 3, -1)
    data.write_rgb(files["confidence"], conf_rgb)
    Kt = torch.from_numpy(np.asarray(K, np.float32))
    cloud = data.depth_to_points(torch.from_numpy(pred.depth), Kt)
    data.write_ply(files["ply"], cloud, colors=rgb.reshape(-1, 3), properties={"confidence": pred.confidence})
    clipped = float((pred.depth * scale > 65534).mean())
    unit = "metres x 256 (KITTI)" if args.kitti else "millimetres"
    print(f"pointfusion predict: {image.name} {W}x{H}, {len(points)} points, checkpoint {ckpt_dir}, "
          f"{time.perf_counter() - t_start:.1f} s")
    print(f"  depth {pred.depth.min():.3f}-{pred.depth.max():.3f} (points' unit, metres for metric points), "
          f"median {np.median(pred.depth):.3f}")
    print(f"  {files['depth_png']}: uint16 PNG, {unit}, 0 = invalid"
          + (f" ({clipped:.1%} of pixels clipped at {65534 / scale:.1f} m)" if clipped else ""))
    print(f"  {files['depth_npy']}: float32 [H, W] depth")
    print(f"  {files['depth_color']}: colour-mapped inverse depth (near = bright)")
    print(f"  {files['confidence']}: confidence x 255")
    print(f"  {files['ply']}: {len(cloud)} coloured points (camera frame, binary PLY with a confidence property)")
    return 0


# ---- bench / info ----------------------------------------------------------------------------------------------
def _bench(args) -> int:
    root = Path(__file__).resolve().parent.parent / "benchmarks"
    if not root.is_dir():
        raise FileNotFoundError(f"pointfusion bench: {root} not found: the benchmarks are part of the source tree "
                                "(git clone), not of the installed package")
    scripts = sorted(root.glob("bench_*.py"))
    available = [s.stem[len("bench_"):] for s in scripts]
    names = args.names or available
    unknown = sorted(set(names) - set(available))
    if unknown:
        raise ValueError(f"pointfusion bench: unknown benchmark(s) {unknown}; available: {available}")
    extra = args.extra
    status = 0
    for name in names:
        cmd = [sys.executable, str(root / f"bench_{name}.py")] + extra
        print(f"pointfusion bench: {' '.join(cmd)}", flush=True)
        status = subprocess.call(cmd, cwd=root) or status
    return status


def _info(args) -> int:
    import pointfusion
    print(json.dumps(pointfusion.info(), indent=1))
    return 0


# ---- parser ----------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pointfusion", description="Dense metric depth from one RGB image and sparse "
                                 "3D points (Point-Fusion, ICCV 2021).")
    ap.add_argument("--version", action="version", version=f"pointfusion {_version()}")
    sub = ap.add_subparsers(dest="command", required=True)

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
    t.add_argument("--output-dir", dest="output_dir", help="run folder (config key output_dir)")
    t.add_argument("--max-steps", dest="max_steps", type=int, help="stop after this many steps in all")
    t.add_argument("--max-minutes", dest="max_minutes", type=float, help="stop (with a checkpoint) after this long")
    t.add_argument("--device", help="auto, cpu, cuda, cuda:1 (torchrun: cuda:LOCAL_RANK)")
    t.add_argument("--use-reference", action="store_true",
                   help="run every op on its pure-PyTorch reference (as POINTFUSION_USE_REFERENCE=1)")
    # The deprecated torch.distributed.launch passes --local-rank / --local_rank; accept it (LOCAL_RANK wins).
    t.add_argument("--local-rank", "--local_rank", dest="local_rank", type=int, help=argparse.SUPPRESS)
    t.set_defaults(func=_train)

    e = sub.add_parser("eval", help="sparsity sweep: model vs baselines at 0-500 points",
                       description="RMSE etc. at several point counts and patterns for the model and the baselines "
                                   "(nearest, linear, ipbasic); writes results.json, results.md, rmse_vs_points.png.")
    e.add_argument("--data", default="synthetic",
                   help="synthetic[:indoor|:outdoor] (test split), rgbd:FOLDER (also reads TUM RGB-D sequences and "
                        "ScanNet exports; tum:FOLDER, scannet:FOLDER force those), nyu:PATH, kitti:FOLDER, "
                        "kitti-lidar:FOLDER (scan-only KITTI frames, 20%% of the scan held out as ground truth)")
    e.add_argument("--checkpoint", help="model checkpoint (default: the shipped one)")
    e.add_argument("--no-model", action="store_true", help="baselines only")
    e.add_argument("--counts", default="0,2,32,200,500", help="point counts (default 0,2,32,200,500)")
    e.add_argument("--patterns", help="uniform,sfm,lidar (default all; scan for kitti)")
    e.add_argument("--baselines", help="subset of nearest,linear,ipbasic (default all)")
    e.add_argument("--no-baselines", action="store_true", help="model only")
    e.add_argument("--samples", type=int, help="frames (synthetic default 100; others: all)")
    e.add_argument("--depth-scale", dest="depth_scale", type=float,
                   help="rgbd: stored depth units per metre (1000 mm, 5000 TUM; default from --sensor or the "
                        "folder's intrinsics JSON)")
    _depth_options(e)
    e.add_argument("--intrinsics", help="rgbd: fx,fy,cx,cy, 9 numbers or a file, when the folder has none")
    e.add_argument("--depth-intrinsics", dest="depth_intrinsics",
                   help="rgbd: the depth camera's intrinsics when its maps differ from the colour images in field of "
                        "view (another size alone is scaled automatically); frames then come at the depth size")
    e.add_argument("--rgb-glob", dest="rgb_glob", help="rgbd: colour images, a glob relative to the folder (e.g. "
                                                       "'[0-9].png'), when their names carry no colour/rgb affix")
    e.add_argument("--depth-glob", dest="depth_glob", help="rgbd: depth images, a glob (e.g. '*_depth.png')")
    e.add_argument("--image-size", dest="image_size", default="228,304", help="synthetic frames H,W")
    e.add_argument("--seed", type=int, default=0, help="seed of the point draws")
    e.add_argument("--device", help="model device (default CUDA when available)")
    e.add_argument("--out", default="eval_out", help="output folder (default eval_out)")
    e.add_argument("--progress", action="store_true", help="one line per frame on stderr")
    e.set_defaults(func=_eval)

    p = sub.add_parser("predict", help="depth for your own image and points",
                       description="Writes <stem>_depth.png (uint16 mm, or x256 with --kitti), <stem>_depth.npy "
                                   "(float32), <stem>_depth_color.png, <stem>_confidence.png and <stem>.ply.")
    p.add_argument("--image", required=True, help="RGB image (png, jpg, ...), any size")
    p.add_argument("--points", required=True,
                   help="camera-frame points: .ply, .npy ([N,3] points or an [H,W] depth map in metres), a sparse "
                        "depth .png (see --depth-scale), a KITTI velodyne .bin (with --calib), or a COLMAP model "
                        "folder (its camera gives the intrinsics)")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy, 9 numbers (row-major 3x3) or a file (json/txt); pixel "
                                        "centres at integer coordinates")
    p.add_argument("--checkpoint", help="checkpoint folder (default: the shipped one)")
    p.add_argument("--depth-scale", dest="depth_scale", type=float,
                   help="sparse depth PNG: stored units per metre (default 1000, or --sensor's; 256 with --kitti)")
    _depth_options(p)
    p.add_argument("--depth-intrinsics", dest="depth_intrinsics",
                   help="sparse depth map of another camera/resolution than --image (ARKit 256x192 beside "
                        "1920x1440): its intrinsics; by default --intrinsics scaled to its size (same aspect ratio)")
    p.add_argument("--max-side", dest="max_side", type=int, default=_DEFAULT_MAX_SIDE,
                   help=f"the model runs with the image's longer side at most this many pixels, the depth is "
                        f"upsampled back edge-preserving (default {_DEFAULT_MAX_SIDE}: ~4 s, 0.6 GB for 1920x1440 "
                        f"on 2 CPU cores; 0 = full size)")
    p.add_argument("--colmap-image", dest="colmap_image", help="image name in the COLMAP model (default: --image's "
                                                               "file name)")
    p.add_argument("--calib", help="KITTI calibration file for a velodyne .bin (its P2 gives the intrinsics)")
    p.add_argument("--kitti", action="store_true", help="write the depth PNG as metres x 256 (KITTI) instead of mm")
    p.add_argument("--out", default="predict_out", help="output folder (default predict_out)")
    p.add_argument("--device", help="default CUDA when available")
    p.set_defaults(func=_predict)

    b = sub.add_parser("bench", help="run the op benchmarks (benchmarks/bench_*.py)")
    b.add_argument("names", nargs="*", help="benchmarks to run, e.g. knn (default all); other options, e.g. "
                                            "--device cpu, are passed to the scripts")
    b.set_defaults(func=_bench)

    i = sub.add_parser("info", help="built backends, CUDA architectures, versions")
    i.set_defaults(func=_info)
    return ap


_DEFAULT_MAX_SIDE = 320  # = pointfusion.inference.DEFAULT_MAX_SIDE (not imported: --help must not load torch)
_VALUE_OPTIONS = ("--intrinsics", "--depth-intrinsics")


def _version() -> str:
    from . import __version__
    return __version__


def _depth_options(p) -> None:
    p.add_argument("--sensor", help="depth conventions of a sensor: kinect, 7scenes, tum, scannet, realsense, arkit, "
                                    "kitti (scale, invalid values, max depth; see the README's table)")
    p.add_argument("--max-depth", dest="max_depth", type=float,
                   help="metres; deeper depth pixels are invalid (default: --sensor's, else no limit)")
    p.add_argument("--depth-invalid", dest="depth_invalid",
                   help="stored depth values meaning 'no measurement' besides 0, comma-separated, or 'none' "
                        "(default 65535, Kinect's and 7-Scenes' code)")


def _join_negative_values(argv: List[str]) -> List[str]:
    """``--intrinsics -585,...`` -> ``--intrinsics=-585,...`` (argparse would take the value for an option)."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _VALUE_OPTIONS and i + 1 < len(argv) and re.match(r"^-[0-9.]", argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _one_line(msg: str, cmd: str) -> str:
    own = f"pointfusion {cmd}: "
    msg = msg[len(own):] if msg.startswith(own) else msg
    return " ".join(msg.split())


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``pointfusion`` script; returns the exit status (0 done, 1 data error, 2 usage error,
    130 interrupted)."""
    import warnings

    parser = build_parser()
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "bench":  # only bench passes options through (to the benchmark scripts)
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra = extra
    debug = bool(os.environ.get("POINTFUSION_DEBUG"))

    def show(message, category, filename, lineno, file=None, line=None):  # warnings as one line each
        print(f"pointfusion {args.command}: warning: {_one_line(str(message), args.command)}", file=sys.stderr)

    old_show = warnings.showwarning
    warnings.showwarning = show
    try:
        return args.func(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"pointfusion {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - classified below; anything else is a bug and keeps its traceback
        from .checkpoint import CheckpointError
        from .data import DataFormatError

        if debug:
            raise
        if isinstance(e, (DataError, DataFormatError, CheckpointError, ImportError)):
            code = EXIT_DATA
        elif isinstance(e, (UsageError, ValueError, FileNotFoundError)):
            code = EXIT_USAGE
        elif isinstance(e, (OSError, MemoryError)):
            code = EXIT_DATA
        else:
            raise
        print(f"pointfusion {args.command}: error: {_one_line(str(e), args.command)}", file=sys.stderr)
        return code
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":
    sys.exit(main())
