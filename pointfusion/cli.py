"""``pointfusion`` command line: ``train``, ``eval``, ``predict``, ``bench``, ``info``.

Also ``python -m pointfusion ...`` (which ``torchrun -m pointfusion train ...`` uses). Run ``pointfusion CMD -h``
for each command's options. Errors in the inputs print one line naming the command, the argument and the value,
and exit with status 2 (``POINTFUSION_DEBUG=1`` shows the traceback instead).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

__all__ = ["main", "build_parser"]


# ---- train -----------------------------------------------------------------------------------------------------
def _train(args) -> int:
    import pointfusion
    from . import checkpoint as ckpt
    from .training import TrainConfig, Trainer, apply_overrides, config_from_dict, load_config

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
    return 0


# ---- eval ------------------------------------------------------------------------------------------------------
def _eval(args) -> int:
    from .evaluate import DEFAULT_PATTERNS, evaluate, open_frames, parse_counts, write_report
    from .inference import _resolve, load_model

    intrinsics = _intrinsics_arg(args.intrinsics, "eval") if args.intrinsics else None
    frames, protocol = open_frames(args.data, samples=args.samples, depth_scale=args.depth_scale,
                                   intrinsics=intrinsics, image_size=_size_arg(args.image_size, "eval"),
                                   rgb_glob=args.rgb_glob, depth_glob=args.depth_glob)
    model, ckpt_path = None, None
    if not args.no_model:
        ckpt_path = _resolve(args.checkpoint)
        model = load_model(ckpt_path, device=args.device)
    patterns = _list_arg(args.patterns) if args.patterns else (["scan"] if protocol == "kitti"
                                                               else list(DEFAULT_PATTERNS))
    baselines = [] if args.no_baselines else (_list_arg(args.baselines) if args.baselines else None)
    results = evaluate(model, frames, counts=parse_counts(args.counts), patterns=patterns, baselines=baselines,
                       protocol=protocol, seed=args.seed, progress=args.progress)
    results.update(data=args.data, checkpoint=str(ckpt_path) if ckpt_path else None)
    paths = write_report(results, args.out, title=f"Sparsity sweep on {args.data}")
    print(Path(paths["markdown"]).read_text())
    print(f"pointfusion eval: wrote {', '.join(str(p) for p in paths.values() if p is not None)}")
    return 0


# ---- predict ---------------------------------------------------------------------------------------------------
def _numbers(text: str) -> Optional[List[float]]:
    try:
        return [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        return None


def _intrinsics_arg(text: str, cmd: str) -> np.ndarray:
    """``fx,fy,cx,cy``, 9 numbers (row-major 3x3) or a file -> [3, 3]."""
    nums = _numbers(text)
    if nums is None or not nums:
        p = Path(text)
        if not p.is_file():
            raise FileNotFoundError(f"pointfusion {cmd}: --intrinsics {text}: neither numbers nor an existing file")
        from .data import read_intrinsics
        return np.asarray(read_intrinsics(p), dtype=np.float64)
    if len(nums) == 4:
        fx, fy, cx, cy = nums
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    elif len(nums) == 9:
        K = np.array(nums, dtype=np.float64).reshape(3, 3)
    else:
        raise ValueError(f"pointfusion {cmd}: --intrinsics {text!r}: expected 4 numbers (fx,fy,cx,cy), 9 (a 3x3 "
                         f"matrix, row-major) or a file; got {len(nums)} numbers")
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])):
        raise ValueError(f"pointfusion {cmd}: --intrinsics {text!r}: not a pinhole matrix [[fx, s, cx], "
                         f"[0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return K


def _size_arg(text: str, cmd: str):
    nums = _numbers(text)
    if not nums or len(nums) != 2 or min(nums) < 8 or any(n != int(n) for n in nums):
        raise ValueError(f"pointfusion {cmd}: --image-size must be H,W (integers >= 8), got {text!r}")
    return int(nums[0]), int(nums[1])


def _list_arg(text: str) -> List[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _is_colmap_dir(p: Path) -> bool:
    return p.is_dir() and any((p / f"cameras{ext}").is_file() for ext in (".bin", ".txt"))


def _load_points(args, image_hw, K: Optional[np.ndarray]):
    """(points [N, 3] float32 camera frame, K [3, 3]) from --points; K from the file's camera where it has one."""
    import torch

    from . import data

    path = Path(args.points)
    if not path.exists():
        raise FileNotFoundError(f"pointfusion predict: --points {path}: no such file or directory")
    H, W = image_hw
    suffix = path.suffix.lower()
    if _is_colmap_dir(path) or (path.is_dir() and _is_colmap_dir(path / "sparse" / "0")):
        root = path if _is_colmap_dir(path) else path / "sparse" / "0"
        model = data.read_colmap_model(root)
        name = args.colmap_image or Path(args.image).name
        try:
            view = data.colmap_image_points(model, name)
        except KeyError as e:
            raise ValueError(f"pointfusion predict: --points {root}: {e.args[0]} (choose one with --colmap-image)") \
                from e
        if tuple(view.size) != (H, W):
            raise ValueError(f"pointfusion predict: --points {root}: COLMAP's camera of {name} is "
                             f"{view.size[1]}x{view.size[0]} but --image is {W}x{H} (W x H); pass the image COLMAP "
                             "reconstructed (undistorted), or matching --intrinsics")
        return view.points, (K if K is not None else view.intrinsics)
    if path.is_dir():
        raise ValueError(f"pointfusion predict: --points {path}: a folder but not a COLMAP model (no cameras.bin or "
                         "cameras.txt in it or in sparse/0)")
    if suffix == ".bin":
        if not args.calib:
            raise ValueError(f"pointfusion predict: --points {path.name}: a KITTI velodyne scan needs --calib "
                             "(the KITTI calibration file with P2, R0_rect, Tr_velo_to_cam)")
        calib = data.read_kitti_calib(args.calib)
        pts = data.velodyne_to_camera(data.read_velodyne_bin(path), calib)
        return pts[pts[:, 2] > 0], (K if K is not None else data.kitti_camera(calib, 2)[0])
    if K is None:
        raise ValueError(f"pointfusion predict: --points {path.name}: give --intrinsics (fx,fy,cx,cy, 9 numbers or "
                         "a file); only a COLMAP model or a KITTI scan with --calib carries its own")
    if suffix == ".ply":
        return data.read_ply(path).points, K
    if suffix == ".npy":
        try:
            a = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - numpy raises several types for a broken file
            raise ValueError(f"pointfusion predict: --points {path}: not a readable .npy file ({e})") from e
        if a.ndim == 2 and a.shape[1] == 3 and (a.shape[0] != H or a.shape[1] != W):
            return a.astype(np.float32), K
        depth = data.read_depth(path, 1.0)  # an [H, W] sparse depth map in metres
    elif suffix in (".png", ".pgm", ".tif", ".tiff"):
        scale = args.depth_scale if args.depth_scale is not None else (256.0 if args.kitti else 1000.0)
        depth = data.read_depth(path, scale)
    else:
        raise ValueError(f"pointfusion predict: --points {path.name}: unknown format {suffix!r} (use .ply, .npy "
                         "[N,3] points or an [H,W] depth map in metres, a sparse depth .png, a KITTI .bin, or a "
                         "COLMAP model folder)")
    if depth.shape != (H, W):
        raise ValueError(f"pointfusion predict: --points {path.name}: sparse depth is {depth.shape[1]}x"
                         f"{depth.shape[0]} but --image is {W}x{H} (W x H)")
    pts = data.depth_to_points(torch.from_numpy(depth), torch.from_numpy(K).float())
    return pts.numpy().astype(np.float32), K


def _colormap(x: np.ndarray) -> np.ndarray:
    """[H, W] in [0, 1] -> uint8 [H, W, 3] with matplotlib's 'turbo' when installed, else a built-in ramp through
    plasma's key colours (plasma is CC0)."""
    try:
        from matplotlib import colormaps
        return (colormaps["turbo"](x)[..., :3] * 255).round().astype(np.uint8)
    except ImportError:
        keys = np.array([[13, 8, 135], [126, 3, 168], [204, 71, 120], [248, 149, 64], [240, 249, 33]], np.float64)
        pos = x * (len(keys) - 1)
        i = np.clip(pos.astype(int), 0, len(keys) - 2)
        f = (pos - i)[..., None]
        return np.clip((1 - f) * keys[i] + f * keys[i + 1], 0, 255).round().astype(np.uint8)


def _colour_depth(depth: np.ndarray) -> np.ndarray:
    """Inverse depth, 2nd-98th percentile range -> colours (near = warm/bright)."""
    inv = 1.0 / np.maximum(depth, 1e-6)
    lo, hi = np.percentile(inv, [2, 98])
    return _colormap(np.clip((inv - lo) / max(hi - lo, 1e-12), 0, 1))


def _predict(args) -> int:
    import torch

    from . import data
    from .inference import _resolve, predict

    image = Path(args.image)
    rgb = data.read_rgb(image)
    H, W = rgb.shape[:2]
    K = _intrinsics_arg(args.intrinsics, "predict") if args.intrinsics else None
    points, K = _load_points(args, (H, W), K)
    ckpt_dir = _resolve(args.checkpoint)
    pred = predict(rgb, points, K, checkpoint=ckpt_dir, device=args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = image.stem
    scale = 256.0 if args.kitti else 1000.0
    files = {}
    files["depth_png"] = out / f"{stem}_depth.png"
    data.write_depth_png(files["depth_png"], pred.depth, scale)
    files["depth_npy"] = out / f"{stem}_depth.npy"
    np.save(files["depth_npy"], pred.depth.astype(np.float32))
    files["depth_color"] = out / f"{stem}_depth_color.png"
    data.write_rgb(files["depth_color"], _colour_depth(pred.depth))
    files["confidence"] = out / f"{stem}_confidence.png"
    conf_rgb = np.repeat(np.clip(np.rint(pred.confidence * 255), 0, 255).astype(np.uint8)[..., None], 3, -1)
    data.write_rgb(files["confidence"], conf_rgb)
    files["ply"] = out / f"{stem}.ply"
    Kt = torch.from_numpy(np.asarray(K, np.float32))
    cloud = data.depth_to_points(torch.from_numpy(pred.depth), Kt)
    data.write_ply(files["ply"], cloud, colors=rgb.reshape(-1, 3), properties={"confidence": pred.confidence})
    clipped = float((pred.depth * scale > 65535).mean())
    unit = "metres x 256 (KITTI)" if args.kitti else "millimetres"
    print(f"pointfusion predict: {image.name} {W}x{H}, {len(points)} points, checkpoint {ckpt_dir}")
    print(f"  depth {pred.depth.min():.3f}-{pred.depth.max():.3f} (points' unit, metres for metric points), "
          f"median {np.median(pred.depth):.3f}")
    print(f"  {files['depth_png']}: uint16 PNG, {unit}, 0 = invalid"
          + (f" ({clipped:.1%} of pixels clipped at {65535 / scale:.1f} m)" if clipped else ""))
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
                   help="synthetic[:indoor|:outdoor] (test split), rgbd:FOLDER, nyu:PATH, kitti:FOLDER, "
                        "kitti-lidar:FOLDER (scan-only KITTI frames, 20%% of the scan held out as ground truth)")
    e.add_argument("--checkpoint", help="model checkpoint (default: the shipped one)")
    e.add_argument("--no-model", action="store_true", help="baselines only")
    e.add_argument("--counts", default="0,2,32,200,500", help="point counts (default 0,2,32,200,500)")
    e.add_argument("--patterns", help="uniform,sfm,lidar (default all; scan for kitti)")
    e.add_argument("--baselines", help="subset of nearest,linear,ipbasic (default all)")
    e.add_argument("--no-baselines", action="store_true", help="model only")
    e.add_argument("--samples", type=int, help="frames (synthetic default 100; others: all)")
    e.add_argument("--depth-scale", dest="depth_scale", type=float,
                   help="rgbd: stored depth units per metre (1000 mm, 5000 TUM)")
    e.add_argument("--intrinsics", help="rgbd: fx,fy,cx,cy, 9 numbers or a file, when the folder has none")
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
                   help="sparse depth PNG: stored units per metre (default 1000; 256 with --kitti)")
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


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of the ``pointfusion`` script; returns the exit status."""
    from .checkpoint import CheckpointError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and args.command != "bench":  # only bench passes options through (to the benchmark scripts)
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    args.extra = extra
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, CheckpointError, ImportError) as e:
        if os.environ.get("POINTFUSION_DEBUG"):
            raise
        msg = str(e)
        own = f"pointfusion {args.command}: "
        print(f"{own}error: {msg[len(own):] if msg.startswith(own) else msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
