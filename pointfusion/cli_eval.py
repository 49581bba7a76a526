"""``pointfusion eval``: its options and the command (the sparsity sweep of :mod:`pointfusion.evaluate`)."""
from __future__ import annotations

from pathlib import Path

from .cli_args import (DataError, UsageError, _about, _depth_options, _depth_rule, _device_arg, _intrinsics_arg,
                       _list_arg, _load_checkpoint, _max_side_arg, _out_dir_arg, _size_arg)


def add_eval_parser(sub) -> None:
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
    e.add_argument("--draws", type=int, default=1,
                   help="independent point draws per frame, pattern and count (default 1; more on sets of a few "
                        "frames, where one draw decides a cell)")
    e.add_argument("--device", help="model device (default CUDA when available)")
    e.add_argument("--out", default="eval_out", help="output folder (default eval_out)")
    e.add_argument("--progress", action="store_true", help="one line per frame on stderr")
    e.add_argument("--max-side", dest="max_side", type=_max_side_arg, default="auto,640",
                   help="the model's working resolution(s), as for predict (default auto,640: the side the "
                        "checkpoint was trained at and 640 px, averaged; auto alone; 0 or full = full size)")
    e.set_defaults(func=_eval)


def _eval(args) -> int:
    from .evaluate import DEFAULT_PATTERNS, evaluate, open_frames, parse_counts, write_report

    counts = parse_counts(args.counts)
    out = _out_dir_arg(args.out, "eval")
    device = _device_arg(args.device, "eval") if args.device else None
    if args.samples is not None and args.samples < 1:
        raise UsageError(f"pointfusion eval: --samples {args.samples}: must be >= 1")
    if args.draws < 1:
        raise UsageError(f"pointfusion eval: --draws {args.draws}: must be >= 1")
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
                           protocol=protocol, seed=args.seed, progress=args.progress,
                           max_side=args.max_side or None, draws=args.draws)
    results.update(data=args.data, checkpoint=str(ckpt_path) if ckpt_path else None)
    paths = write_report(results, out, title=f"Sparsity sweep on {args.data}")
    print(Path(paths["markdown"]).read_text())
    print(f"pointfusion eval: wrote {', '.join(str(p) for p in paths.values() if p is not None)}")
    return 0

