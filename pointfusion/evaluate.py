"""Sparsity sweep: depth quality vs number of input points, for the model and every baseline (``pointfusion eval``).

For every frame, point pattern and count, the same points go to every method: the model, and each baseline of
:data:`pointfusion.baselines.BASELINES` (nearest, linear, ipbasic; "n/a" where a baseline has no answer, e.g. with
0 points). Points are drawn from the frame's ground-truth depth with a seed fixed per (frame, pattern, count)
(:func:`pointfusion.data.draw_points`: ``uniform`` = the paper's random points, ``sfm``, ``lidar``), or
for KITTI from the frame's own LiDAR scan (pattern ``scan``: a uniform subset of the projected scan). Metrics are
those of :mod:`pointfusion.metrics` on the GT's valid pixels, mean over frames: the NYU protocol (metres) or, for
KITTI, the devkit's (RMSE/MAE in mm).

Data sources (``--data``): ``synthetic`` (the synthetic ``test`` split: seeds never used in training;
``synthetic:indoor`` / ``synthetic:outdoor`` for one kind), ``rgbd:FOLDER`` (:class:`pointfusion.data.RGBDFolder`:
RGB + depth PNGs + intrinsics, e.g. the real frames of docs/data.md), ``nyu:PATH`` (sparse-to-dense h5, the
228 x 304 crop), ``kitti:FOLDER`` (depth-completion layout), ``kitti-lidar:FOLDER`` (KITTI frames with a scan but no
dense ground truth: 20% of the projected scan held out as ground truth, :class:`KittiLidarHoldout`).
Outputs: ``results.json``, ``results.md`` (RMSE and delta1 tables) and ``rmse_vs_points.png`` (RMSE vs points,
one curve per method, as the paper's Fig. 7c; needs matplotlib, skipped with a message without it).
"""
from __future__ import annotations

import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from . import data
from .baselines import BASELINES
from .checkpoint import atomic_write_text
from .inference import run_model, working_sides
from .metrics import MetricAccumulator
from .resolution import DEFAULT_SIDES
from .training.config import DataConfig
from .training.data import SyntheticFrames

__all__ = ["DEFAULT_COUNTS", "DEFAULT_PATTERNS", "open_frames", "evaluate", "markdown_report", "plot_rmse",
           "write_report", "KittiLidarHoldout"]

DEFAULT_COUNTS = (0, 2, 32, 200, 500)
DEFAULT_PATTERNS = ("uniform", "sfm", "lidar")
_SUMMARY = ("rmse", "mae", "rel", "delta1")


def open_frames(spec: str, *, samples: Optional[int] = None, depth_scale: Optional[float] = None,
                intrinsics=None, image_size: Sequence[int] = (228, 304), rgb_glob: Optional[str] = None,
                depth_glob: Optional[str] = None, max_depth: Optional[float] = None,
                invalid: Sequence[int] = (65535,), depth_intrinsics=None):
    """Opens a data source by its ``--data`` spec (see the module docstring).

    Args:
        spec: ``synthetic[:indoor|:outdoor]``, ``rgbd:FOLDER``, ``nyu:PATH``, ``kitti:FOLDER``,
            ``kitti-lidar:FOLDER``.
        samples: number of synthetic frames (default 100); for the others, None = all frames.
        depth_scale: stored depth units per metre for ``rgbd`` (e.g. 1000 for mm, 5000 for TUM).
        intrinsics: [3, 3] array or a file, for ``rgbd`` when the folder has no intrinsics file.
        image_size: (H, W) of synthetic frames.
        rgb_glob, depth_glob: for ``rgbd``, globs of the colour and depth images relative to the folder, when the
            automatic pairing (``rgb/`` + ``depth/`` folders, or colour/depth affixes in the names) does not apply.
        max_depth, invalid: the depth images' invalid-value rule (:func:`pointfusion.data.read_depth`).
        depth_intrinsics: for ``rgbd``/``tum``, the depth camera's [3, 3] (or a file) when it differs.

    ``rgbd:FOLDER`` reads a TUM RGB-D sequence (associations file or rgb.txt + depth.txt,
    :class:`pointfusion.data.TUMRGBD`) or a ScanNet export (:class:`pointfusion.data.ScanNetFolder`) when the
    folder is one (``tum:`` / ``scannet:`` force it), else :class:`pointfusion.data.RGBDFolder`.

    Returns:
        (dataset, protocol): a map-style dataset whose items have ``rgb`` [3, H, W], ``depth`` [1, H, W] metres
        (0 = invalid), ``intrinsics`` [3, 3], ``name`` (and ``points`` for KITTI); protocol ``"nyu"`` or
        ``"kitti"``.

    Raises:
        ValueError: an unknown spec. FileNotFoundError / DataFormatError: from the loaders.
    """
    kind, _, arg = spec.partition(":")
    if kind == "synthetic":
        if arg not in ("", "indoor", "outdoor", "mixed"):
            raise ValueError(f"pointfusion eval: --data {spec}: synthetic kind must be indoor, outdoor or mixed")
        cfg = DataConfig(kind=arg or "mixed", image_size=tuple(image_size))
        return SyntheticFrames(cfg, split="test", num=100 if samples is None else samples), "nyu"
    if not arg:
        raise ValueError(f"pointfusion eval: --data {spec!r}: expected synthetic, rgbd:FOLDER, nyu:PATH or "
                         "kitti:FOLDER")
    rule = {"max_depth": max_depth, "invalid": tuple(invalid)}
    if kind == "tum" or (kind == "rgbd" and not (rgb_glob or depth_glob) and data.is_tum_folder(arg)):
        ds = data.TUMRGBD(arg, depth_scale=depth_scale, intrinsics=intrinsics, depth_intrinsics=depth_intrinsics,
                          **rule)
        return _Subset(ds, samples), "nyu"
    if kind == "scannet" or (kind == "rgbd" and not (rgb_glob or depth_glob) and data.is_scannet_folder(arg)):
        return _Subset(data.ScanNetFolder(arg, depth_scale=depth_scale, **rule), samples), "nyu"
    if kind == "rgbd":
        ds = data.RGBDFolder(arg, depth_scale=depth_scale, intrinsics=intrinsics, rgb_pattern=rgb_glob,
                             depth_pattern=depth_glob, depth_intrinsics=depth_intrinsics, **rule)
        return _Subset(ds, samples), "nyu"
    if kind == "nyu":
        return _Subset(data.NYUv2H5(arg), samples), "nyu"
    if kind == "kitti":
        return _Subset(data.KittiDepthCompletion(arg), samples), "kitti"
    if kind == "kitti-lidar":
        return _Subset(KittiLidarHoldout(arg), samples), "kitti"
    raise ValueError(f"pointfusion eval: --data {spec!r}: unknown source {kind!r} (synthetic, rgbd, tum, scannet, "
                     "nyu, kitti, kitti-lidar)")


class KittiLidarHoldout(torch.utils.data.Dataset):
    """KITTI frames with a LiDAR scan but no dense ground truth (e.g. the 3D-object set): 20% of the scan's
    projected points, drawn with a fixed seed per frame, are held out as the ground truth; the other 80% are the
    input pool (pattern ``scan``).

    Args:
        root: a folder of ``<id>.png`` (left colour image), ``<id>.bin`` (velodyne scan) and ``<id>.txt`` (KITTI
            calibration with P2, R0_rect, Tr_velo_to_cam).
        holdout: fraction of the projected points held out as ground truth.

    Items: ``rgb``, ``depth`` (the held-out points splatted, nearest per pixel, 0 elsewhere), ``intrinsics`` (from
    P2), ``points`` (the remaining points inside the image), ``name``.
    """

    def __init__(self, root, holdout: float = 0.2):
        root = Path(root)
        self.ids = sorted(p.stem for p in root.glob("*.bin") if (root / f"{p.stem}.png").is_file()
                          and (root / f"{p.stem}.txt").is_file())
        if not self.ids:
            raise FileNotFoundError(f"pointfusion eval: kitti-lidar:{root}: no <id>.png + <id>.bin + <id>.txt "
                                    "frames there")
        self.root, self.holdout = root, float(holdout)

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> dict:
        fid = self.ids[i]
        rgb = torch.from_numpy(data.read_rgb(self.root / f"{fid}.png")).permute(2, 0, 1).float() / 255
        calib = data.read_kitti_calib(self.root / f"{fid}.txt")
        K = torch.from_numpy(np.asarray(data.kitti_camera(calib, 2)[0], np.float32))
        pts = torch.from_numpy(data.velodyne_to_camera(data.read_velodyne_bin(self.root / f"{fid}.bin"), calib))
        H, W = rgb.shape[-2:]
        uv, z = data.project(pts, K)
        pix = data.pixel_index(uv)
        inside = (z > 0) & (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
        pts = pts[inside]
        gen = torch.Generator().manual_seed(data.mix_seed(0x4B1, i))
        held = torch.rand(len(pts), generator=gen) < self.holdout
        return {"rgb": rgb, "depth": data.points_to_depth(pts[held], K, (H, W))[None], "intrinsics": K,
                "points": pts[~held], "name": fid}


class _Subset(torch.utils.data.Dataset):
    def __init__(self, ds, n: Optional[int]):
        self.ds, self.n = ds, len(ds) if n is None else min(n, len(ds))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        return self.ds[i]


def _points(pattern: str, frame: dict, n: int, seed: int) -> Tensor:
    gen = torch.Generator().manual_seed(seed)
    if pattern == "scan":
        if "points" not in frame:
            raise ValueError("pointfusion eval: pattern 'scan' needs frames with their own LiDAR scan (kitti:)")
        scan = frame["points"]
        if n >= scan.shape[0]:
            return scan.float()
        return scan[torch.randperm(scan.shape[0], generator=gen)[:n]].float()
    return data.draw_points(pattern, frame, n, torch.Generator().manual_seed(data.mix_seed(seed, 1))).float()


def _draw_seed(seed: int, frame: int, pattern: int, count: int, draw: int = 0) -> int:
    """The seed of :func:`evaluate`'s point draw ``draw`` of frame index ``frame``, pattern index ``pattern`` and
    ``count`` points (draw 0 is the seed of a one-draw sweep)."""
    return data.mix_seed(seed, frame, pattern, count, *((draw,) if draw else ()))


def _uvz(points: Tensor, K: Tensor) -> np.ndarray:
    """Camera-frame points -> (u, v, depth) rows for the baselines (pixel centres at integer coordinates)."""
    p = points.double()
    z = p[:, 2]
    ok = torch.isfinite(p).all(1) & (z > 0)
    p, z = p[ok], z[ok]
    K = K.double()
    u = K[0, 0] * p[:, 0] / z + K[0, 1] * p[:, 1] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    return torch.stack([u, v, z], 1).numpy()


@torch.no_grad()
def evaluate(model: Optional[nn.Module], frames, *, counts: Sequence[int] = DEFAULT_COUNTS,
             patterns: Sequence[str] = DEFAULT_PATTERNS, baselines: Optional[Sequence[str]] = None,
             protocol: str = "nyu", seed: int = 0, device: Optional[torch.device] = None,
             model_name: str = "pointfusion", progress: bool = False,
             max_side=DEFAULT_SIDES, draws: int = 1) -> dict:
    """Runs the sweep.

    Args:
        model: a depth model with PointFusion's forward (eval mode is set here), or None for baselines only.
        frames: dataset of frames as :func:`open_frames` returns.
        counts: numbers of input points.
        patterns: point patterns (``uniform``, ``sfm``, ``lidar``; ``scan`` for KITTI frames).
        baselines: names from :data:`pointfusion.baselines.BASELINES` (default all).
        protocol: ``"nyu"`` (metres) or ``"kitti"`` (RMSE/MAE in mm, iRMSE/iMAE in 1/km).
        seed: seeds the point draws (frame i, pattern p, count n always get the same points).
        draws: independent point draws per frame, pattern and count, each scored as an image of its own (the
            first is the draw of ``draws=1``). On sets of a few frames one draw decides a cell: on the two TUM
            fr2/desk frames at 200 uniform points the model's RMSE against linear's moved from +10% to -9% between
            seeds (docs/results.md, session 11).
        device: where the model runs (default: the model's device).
        model_name: the model's row name in the results.
        progress: print one line per frame to stderr.
        max_side: the model's working resolution(s), as :func:`pointfusion.predict` takes it (default
            :data:`pointfusion.resolution.DEFAULT_SIDES`, predict's, so that the sweep measures what ``predict``
            gives; ``"auto"``: the side the checkpoint was trained at; None: full size). See
            :func:`pointfusion.inference.run_model`.

    Returns:
        dict with ``protocol``, ``units``, ``frames``, ``draws``, ``counts``, ``patterns``, ``methods``, ``seconds``
        (per method, total), ``metrics[pattern][method][str(count)]`` = ``{rmse, mae, rel, delta1, n_images,
        n_na}`` (over frames x draws; metrics None when the method had no answer on any frame) and, with a model,
        ``paired[pattern][baseline][str(count)]`` = ``{n, wins, mean_rel_diff, se}``: over the n frame-draws both
        answered, how many the model's RMSE was the lower, and the mean of model RMSE / baseline RMSE - 1 with its
        standard error (None below 2 frame-draws); None without a model.
    """
    baselines, methods = _methods(model, baselines, protocol, model_name)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise ValueError(f"pointfusion eval: draws must be an integer >= 1, got {draws!r}")
    if model is not None:
        working_sides(model, max_side)  # a bad max_side fails before the sweep
        model.eval()
        device = device or next(model.parameters()).device
    new_acc = MetricAccumulator.kitti if protocol == "kitti" else MetricAccumulator.nyu
    acc = {p: {m: {n: new_acc() for n in counts} for m in methods} for p in patterns}
    n_na = {p: {m: {n: 0 for n in counts} for m in methods} for p in patterns}
    seconds = {m: 0.0 for m in methods}
    # per (pattern, baseline, count): (model RMSE, baseline RMSE) of every frame-draw both answered
    pairs = {p: {b: {n: [] for n in counts} for b in baselines} for p in patterns} if model is not None else None
    for i in range(len(frames)):
        frame = frames[i]
        if "depth" not in frame:
            raise ValueError(f"pointfusion eval: frame {frame.get('name', i)} has no ground-truth depth (a test "
                             "split without groundtruth?)")
        gt = frame["depth"].float()
        K = frame["intrinsics"].float()
        for pi, pattern in enumerate(patterns):
            for n, d in itertools.product(counts, range(draws)):
                pts = _points(pattern, frame, int(n), _draw_seed(seed, i, pi, int(n), d))
                runs = _predictions(model, model_name, [(b, BASELINES[b]) for b in baselines], frame, pts, K,
                                    tuple(gt.shape[-2:]), device, max_side)
                rmse = {}
                for method, pred, dt in runs:
                    seconds[method] += dt
                    if pred is None:
                        n_na[pattern][method][n] += 1
                    else:
                        r = float(acc[pattern][method][n].update(pred, gt[None])["rmse"][0])
                        if math.isfinite(r):
                            rmse[method] = r
                if pairs is not None and model_name in rmse:
                    for b in baselines:
                        if b in rmse:
                            pairs[pattern][b][n].append((rmse[model_name], rmse[b]))
        if progress:
            print(f"pointfusion eval: frame {i + 1}/{len(frames)} {frame.get('name', '')}", file=sys.stderr)
    return {"protocol": protocol, "units": "mm" if protocol == "kitti" else "m", "frames": len(frames),
            "draws": draws,
            "counts": [int(n) for n in counts], "patterns": list(patterns), "methods": methods,
            "seconds": {m: round(s, 3) for m, s in seconds.items()}, "metrics": _summary(acc, n_na),
            "paired": _paired(pairs), "max_side": max_side, "model_side": _model_side(model, max_side)}


def _methods(model: Optional[nn.Module], baselines: Optional[Sequence[str]], protocol: str,
             model_name: str) -> tuple:
    """The argument checks of :func:`evaluate` (ValueError); returns (baselines, methods): the baseline names and
    every method's row name, the model's first."""
    if protocol not in ("nyu", "kitti"):
        raise ValueError(f"evaluate: protocol must be 'nyu' or 'kitti', got {protocol!r}")
    baselines = list(BASELINES) if baselines is None else list(baselines)
    unknown = sorted(set(baselines) - set(BASELINES))
    if unknown:
        raise ValueError(f"pointfusion eval: unknown baseline(s) {unknown}; known: {list(BASELINES)}")
    methods = ([model_name] if model is not None else []) + baselines
    if not methods:
        raise ValueError("pointfusion eval: nothing to evaluate (no model and no baseline)")
    return baselines, methods


def _predictions(model: Optional[nn.Module], model_name: str, baselines: list, frame: dict, pts: Tensor, K: Tensor,
                 shape: tuple, device, max_side):
    """Every method's depth from one frame's points: yields (method, depth [1, 1, H, W] float32 on the CPU or None
    when the method has no answer, seconds it took), the model first (on ``frame["rgb"]``, ``pts`` [N, 3] and
    ``K`` [3, 3]), then each of ``baselines`` ((name, fill function) pairs) on the same points."""
    if model is not None:
        t0 = time.perf_counter()
        out = run_model(model, frame["rgb"][None].to(device), pts[None].to(device), K[None].to(device),
                        max_side=max_side)
        pred = out["depth"].float().cpu()
        yield model_name, pred, time.perf_counter() - t0
    uvz = _uvz(pts, K)
    for b, fill in baselines:
        t0 = time.perf_counter()
        dense = _run_baseline(b, fill, uvz, shape)
        dt = time.perf_counter() - t0
        yield b, None if dense is None else torch.from_numpy(np.asarray(dense, np.float32))[None, None], dt


def _model_side(model: Optional[nn.Module], max_side):
    """The results' ``model_side``: the working side (a list for a multi-resolution run), None without a model."""
    if model is None:
        return None
    sides = working_sides(model, max_side)
    return sides[0] if len(sides) == 1 else list(sides)


def _run_baseline(name: str, fill, uvz: np.ndarray, shape) -> Optional[np.ndarray]:
    """Baseline ``name`` (its function ``fill``, from :data:`pointfusion.baselines.BASELINES`) on the (u, v, depth)
    rows ``uvz``; None when it has no answer (no point)."""
    if not len(uvz):
        return None
    # IP-Basic's inversion offset must exceed every sample: its 100 m default (KITTI) is too small for the deepest
    # synthetic street scenes
    kw = {"max_depth": max(100.0, 1.25 * float(uvz[:, 2].max()))} if name == "ipbasic" else {}
    return fill(uvz, shape=shape, **kw)


def _per_cell(tree: dict, cell) -> Dict[str, dict]:
    """``{pattern: {name: {str(count): cell(pattern, name, count, value)}}}`` of a ``tree[pattern][name][count]``:
    the shape of :func:`evaluate`'s ``metrics`` and ``paired``."""
    return {p: {m: {str(n): cell(p, m, n, v) for n, v in per_count.items()} for m, per_count in per_name.items()}
            for p, per_name in tree.items()}


def _summary(acc: dict, n_na: dict) -> Dict[str, dict]:
    """``metrics[pattern][method][str(count)]`` of :func:`evaluate` from its accumulators (``acc``) and its counts
    of frames without an answer (``n_na``), both ``[pattern][method][count]``."""
    def cell(p, m, n, a):
        r = a.mean_over_images()
        vals = {k: (None if r["n_images"] == 0 or not math.isfinite(r[k]) else float(r[k])) for k in _SUMMARY}
        return dict(vals, n_images=r["n_images"], n_na=n_na[p][m][n])
    return _per_cell(acc, cell)


def _paired(pairs: Optional[dict]) -> Optional[Dict[str, dict]]:
    """``paired`` of :func:`evaluate` from its (model RMSE, baseline RMSE) lists ``pairs[pattern][baseline][count]``:
    the same draws for both, so the frames' own difficulty cancels."""
    def cell(p, b, n, rows):
        rows = [(m, base) for m, base in rows if base > 0]
        rel = [m / base - 1 for m, base in rows]
        k = len(rel)
        mean = sum(rel) / k if k else None
        se = math.sqrt(sum((x - mean) ** 2 for x in rel) / (k - 1) / k) if k >= 2 else None
        return {"n": k, "wins": sum(m < base for m, base in rows), "mean_rel_diff": mean, "se": se}
    return None if pairs is None else _per_cell(pairs, cell)


def _fmt(v: Optional[float], digits: int) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def markdown_report(results: dict, *, title: str = "Sparsity sweep") -> str:
    """RMSE and delta1 tables per pattern (methods as rows, point counts as columns; best per column in bold)."""
    units, counts = results["units"], results["counts"]
    n_draws = results.get("draws", 1)
    draws = f" x {n_draws} point draws each (each draw scored as a frame)" if n_draws > 1 else ""
    lines = [f"## {title}", "",
             f"{results['frames']} frames{draws}, {results['protocol']} protocol; metrics are means over frames of "
             f"the per-frame values. n/a: the method has no answer (e.g. interpolation from 0 points).", ""]
    for metric, label, best, digits in (("rmse", f"RMSE ({units}, lower is better)", min, 3 if units == "m" else 1),
                                        ("delta1", "delta1 (share within 1.25x, higher is better)", max, 3)):
        for p in results["patterns"]:
            lines += [f"### {label}, {p} points", "", "| method | " + " | ".join(str(n) for n in counts) + " |",
                      "|---|" + "---|" * len(counts)]
            table = results["metrics"][p]
            top = {}
            for n in counts:
                vals = [table[m][str(n)][metric] for m in results["methods"] if table[m][str(n)][metric] is not None]
                top[n] = best(vals) if vals else None
            for m in results["methods"]:
                cells = []
                for n in counts:
                    v = table[m][str(n)][metric]
                    s = _fmt(v, digits)
                    cells.append(f"**{s}**" if v is not None and v == top[n] and len(results["methods"]) > 1 else s)
                lines.append(f"| {m} | " + " | ".join(cells) + " |")
            lines.append("")
    for p, per_baseline in (results.get("paired") or {}).items():
        if not per_baseline:  # a model-only sweep
            continue
        lines += [f"### {results['methods'][0]} against each baseline, {p} points (the same draws)", "",
                  "frame-draws where its RMSE is the lower / frame-draws; mean per-frame RMSE difference +- its "
                  "standard error", "", "| baseline | " + " | ".join(str(n) for n in counts) + " |",
                  "|---|" + "---|" * len(counts)]
        for b, per_count in per_baseline.items():
            cells = []
            for n in counts:
                c = per_count[str(n)]
                if not c["n"]:
                    cells.append("n/a")
                    continue
                se = f" +- {100 * c['se']:.1f}%" if c["se"] is not None else ""
                cells.append(f"{c['wins']}/{c['n']}, {100 * c['mean_rel_diff']:+.1f}%{se}")
            lines.append(f"| {b} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot_rmse(results: dict, path: Path) -> bool:
    """RMSE vs number of points, one curve per method, one panel per pattern. False (with a message on stderr)
    when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("pointfusion eval: matplotlib is not installed, so no plot (pip install matplotlib, or "
              "pip install 'pointfusion[train]'); the JSON and markdown results are written", file=sys.stderr)
        return False
    pats = results["patterns"]
    fig, axes = plt.subplots(1, len(pats), figsize=(4.2 * len(pats), 3.4), squeeze=False)
    for ax, p in zip(axes[0], pats):
        for m in results["methods"]:
            xs = [n for n in results["counts"] if results["metrics"][p][m][str(n)]["rmse"] is not None]
            ys = [results["metrics"][p][m][str(n)]["rmse"] for n in xs]
            ax.plot(xs, ys, marker="o", label=m, linewidth=2 if m == results["methods"][0] else 1.2)
        ax.set_xscale("symlog", linthresh=2)
        ax.set_xticks(results["counts"])
        ax.set_xticklabels([str(n) for n in results["counts"]])
        ax.set_xlabel("number of points")
        ax.set_ylabel(f"RMSE ({results['units']})")
        ax.set_title(f"{p} points")
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def write_report(results: dict, out_dir, *, title: str = "Sparsity sweep") -> Dict[str, Optional[Path]]:
    """Writes ``results.json``, ``results.md`` and (with matplotlib) ``rmse_vs_points.png`` into ``out_dir``.

    Returns:
        ``{"json": path, "markdown": path, "plot": path or None}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "results.json", json.dumps(results, indent=1) + "\n")
    atomic_write_text(out / "results.md", markdown_report(results, title=title) + "\n")
    plot = out / "rmse_vs_points.png"
    return {"json": out / "results.json", "markdown": out / "results.md",
            "plot": plot if plot_rmse(results, plot) else None}


def parse_counts(text: str) -> List[int]:
    """``"0,2,32"`` -> [0, 2, 32]; errors name ``--counts``."""
    try:
        counts = [int(t) for t in text.split(",") if t.strip()]
    except ValueError as e:
        raise ValueError(f"pointfusion eval: --counts must be comma-separated integers, got {text!r}") from e
    if not counts or min(counts) < 0:
        raise ValueError(f"pointfusion eval: --counts must be integers >= 0, got {text!r}")
    return counts
