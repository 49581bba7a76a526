"""``pointfusion predict``: its options and the command (depth, confidence and a coloured cloud for one image and
its points)."""
from __future__ import annotations

from pathlib import Path

from .cli_args import (DataError, UsageError, _about, _depth_options, _depth_rule, _device_arg, _file_arg,
                       _intrinsics_arg, _load_checkpoint, _max_side_arg, _note, _out_dir_arg)

_DEFAULT_MAX_SIDE = 320  # = pointfusion.inference.DEFAULT_MAX_SIDE (not imported: --help must not load torch)


def add_predict_parser(sub) -> None:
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
    p.add_argument("--max-side", dest="max_side", type=_max_side_arg, default="auto,640",
                   help="the model runs with the image's longer side at most this many pixels and the result is "
                        "upsampled back edge-preserving; a comma-separated list runs it at each and averages the "
                        "depths in log; auto: the side the checkpoint was trained at "
                        f"(else {_DEFAULT_MAX_SIDE}); 0 or full = full size; default auto,640")
    p.add_argument("--colmap-image", dest="colmap_image", help="image name in the COLMAP model (default: --image's "
                                                               "file name)")
    p.add_argument("--calib", help="KITTI calibration file for a velodyne .bin (its P2 gives the intrinsics)")
    p.add_argument("--kitti", action="store_true", help="write the depth PNG as metres x 256 (KITTI) instead of mm")
    p.add_argument("--out", default="predict_out", help="output folder (default predict_out)")
    p.add_argument("--device", help="default CUDA when available")
    p.set_defaults(func=_predict)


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

