"""Behaviour checks of a checkpoint that RMSE tables do not show (issue 12's stability and confidence targets).

On frames of a data set (``pointfusion eval``'s ``--data`` specs), with uniform points drawn as ``pointfusion eval``
draws them, it measures:

- ``shift_1um``: largest relative change of any pixel when every point moves by 1 um (along +x);
- ``duplicate``: largest relative change when every point is given twice;
- ``outlier``: relative change from one gross outlier (a point at 3x its depth) near it (within 8 px) and far
  from it (beyond 32 px), largest over pixels; ``outlier_far_fill`` the same of the fill the model starts from
  (the part of the change the fill's rules make); ``outlier_far_share`` the share of the pixels beyond 32 px that
  change by more than 1%;
- ``confidence``: RMSE of the most confident half of the valid pixels / RMSE of the least confident half;
- ``out_of_range``: share of pixels outside [0.5x, 2x] of the fill's depth range (min..max of the fill);
- ``gray_image_rmse_ratio``: RMSE with a uniform gray image (same points) / RMSE with the real image: 1 when the
  model ignores the image.

    python scripts/model_checks.py --checkpoint RUN --data rgbd:FOLDER --depth-scale 5000 --samples 8 --points 200
"""
from __future__ import annotations

import argparse
import itertools
import json

import torch

import pointfusion
from pointfusion.checkpoint import atomic_write_text
from pointfusion.cli_args import _intrinsics_arg, _max_side_arg
from pointfusion.evaluate import _draw_seed, _points, open_frames
from pointfusion.inference import DEFAULT_SIDES, run_model
from pointfusion.metrics import MetricAccumulator
from pointfusion.data import mix_seed


def half_ratio(err: torch.Tensor, conf: torch.Tensor) -> float:
    """RMSE of the more confident half of the pixels / RMSE of the other half (ties: argsort's order)."""
    order = conf.argsort(stable=True)
    half = conf.numel() // 2
    lo, hi = err[order[:half]], err[order[half:]]
    return float(hi.pow(2).mean().sqrt() / lo.pow(2).mean().sqrt().clamp_min(1e-12))


def add_data_args(ap: argparse.ArgumentParser) -> None:
    """The checkpoint and data flags, as for ``pointfusion eval`` (see :func:`open_data`)."""
    ap.add_argument("--checkpoint")
    ap.add_argument("--data", default="synthetic")
    ap.add_argument("--depth-scale", type=float)
    ap.add_argument("--intrinsics", help="fx,fy,cx,cy, 9 numbers or a file")
    ap.add_argument("--rgb-glob")
    ap.add_argument("--depth-glob")
    ap.add_argument("--samples", type=int, default=8)


def add_sweep_args(ap: argparse.ArgumentParser) -> None:
    """The sweep flags of the studies that score ``pointfusion eval``'s exact draws: --counts, --patterns, --draws."""
    ap.add_argument("--counts", default="32,200,500,2000")
    ap.add_argument("--patterns", default="uniform,sfm")
    ap.add_argument("--draws", type=int, default=1, help="as pointfusion eval --draws")


@torch.no_grad()
def sweep_variants(a: argparse.Namespace, frames, variants, predict) -> dict:
    """RMSE of every variant of a study in every cell, on ``pointfusion eval``'s exact point draws (seed 0).

    ``predict(frame, points [N, 3], K [3, 3])`` returns ``{variant: depth [1, 1, H, W]}`` for the ``variants``, or
    None to leave that frame-draw out. ``a`` carries :func:`add_sweep_args`' flags and ``kitti`` (the KITTI
    protocol). Returns ``{"pattern/count/variant": mean per-frame RMSE}``; prints each frame's progress."""
    new = MetricAccumulator.kitti if a.kitti else MetricAccumulator.nyu
    patterns, counts = a.patterns.split(","), [int(c) for c in a.counts.split(",")]
    acc = {(p, n, v): new() for p in patterns for n in counts for v in variants}
    for i in range(len(frames)):
        fr = frames[i]
        gt, K = fr["depth"].float(), fr["intrinsics"].float()
        for pi, p in enumerate(patterns):
            for n, d in itertools.product(counts, range(a.draws)):
                out = predict(fr, _points(p, fr, n, _draw_seed(0, i, pi, n, d)), K)
                for v, depth in (out or {}).items():
                    acc[(p, n, v)].update(depth, gt[None])
        print(f"frame {i + 1}/{len(frames)}", flush=True)
    return {f"{p}/{n}/{v}": float(acc[(p, n, v)].mean_over_images()["rmse"])
            for p in patterns for n in counts for v in variants}


def report_variants(a: argparse.Namespace, frames, rmse: dict, variants, base, label: str, **fields) -> None:
    """A study's table (each variant's RMSE relative to variant ``base`` per cell; columns "``label`` = v") and,
    with ``--out``, its JSON: data, frames, draws, checkpoint, ``fields`` and ``rmse``."""
    print("| cell | " + " | ".join(f"{label} = {v:g}" for v in variants) + " |")
    print("|---|" + "---|" * len(variants))
    for p, n in itertools.product(a.patterns.split(","), a.counts.split(",")):
        ref = rmse[f"{p}/{n}/{base}"]
        print(f"| {p} {n} | " + " | ".join(f"{rmse[f'{p}/{n}/{v}'] / ref - 1:+.1%}" for v in variants) + " |")
    if a.out:
        atomic_write_text(a.out, json.dumps({"data": a.data, "frames": len(frames), "draws": a.draws, **fields,
                                             "checkpoint": a.checkpoint, "rmse": rmse}, indent=1) + "\n")


def open_data(a: argparse.Namespace):
    """The frames of :func:`add_data_args`' flags (``pointfusion.evaluate.open_frames``)."""
    K = _intrinsics_arg(a.intrinsics, "model_checks") if a.intrinsics else None
    frames, _ = open_frames(a.data, samples=a.samples, depth_scale=a.depth_scale, intrinsics=K,
                            rgb_glob=a.rgb_glob, depth_glob=a.depth_glob)
    return frames


@torch.no_grad()
def checks(model, frame, pts: torch.Tensor, device, max_side=DEFAULT_SIDES) -> dict:
    rgb = frame["rgb"][None].to(device)
    K = frame["intrinsics"].float()[None].to(device)
    gt = frame["depth"].float()[None].to(device)
    p = pts[None].to(device)

    def run(q):  # what predict gives: the model at its working resolution (pointfusion.inference.run_model)
        return {k: v.to(device) for k, v in run_model(model, rgb, q, K, max_side=max_side).items()}

    base = run(p)
    d = base["depth"]
    rel = lambda a: float(((a - d).abs() / d).max())                              # noqa: E731
    out = {"shift_1um": rel(run(p + torch.tensor([1e-6, 0, 0], device=device))["depth"]),
           "duplicate": rel(run(torch.cat([p, p], 1))["depth"])}
    # one outlier: the first point moved to 3x its depth along its ray
    q = p.clone()
    q[0, 0] *= 3.0
    moved = run(q)
    change = ((moved["depth"] - d).abs() / d)[0, 0]
    uv = K[0] @ p[0, 0] / p[0, 0, 2]
    H, W = d.shape[-2:]
    yy, xx = torch.meshgrid(torch.arange(H, device=device), torch.arange(W, device=device), indexing="ij")
    r = ((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2).sqrt()
    far_px = r > 32
    out["outlier_near"] = float(change[r <= 8].max()) if (r <= 8).any() else None
    out["outlier_far"] = float(change[far_px].max()) if far_px.any() else None
    out["outlier_far_share"] = float((change[far_px] > 0.01).float().mean()) if far_px.any() else None
    fill = base.get("fill")
    if fill is not None:
        f0, f1 = fill[0, 0], moved["fill"][0, 0]
        far = far_px & (f0 > 0)
        out["outlier_far_fill"] = float(((f1 - f0).abs() / f0)[far].max()) if far.any() else None
    valid = gt > 0
    # does the model use the image? its RMSE with a uniform gray image over its RMSE with the real one (1 = the
    # image changes nothing: the model is a pure interpolator of the points)
    rmse = lambda a: float((a - gt)[valid].pow(2).mean().sqrt())                   # noqa: E731
    if valid.any():
        gray = {k: v.to(device) for k, v in run_model(model, torch.full_like(rgb, 0.5), p, K,
                                                       max_side=max_side).items()}
        out["gray_image_rmse_ratio"] = rmse(gray["depth"]) / max(rmse(d), 1e-12)
    conf = base["confidence"][valid]
    if conf.numel() >= 2:
        out["confidence"] = half_ratio((d - gt).abs()[valid], conf)
    if fill is not None and (fill > 0).any():
        f = fill[fill > 0]
        lo, hi = float(f.min()) * 0.5, float(f.max()) * 2.0
        out["out_of_range"] = float(((d < lo) | (d > hi)).float().mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--max-side", default="auto,640", type=_max_side_arg,
                    help="the model's working resolution(s), as for pointfusion eval (default auto,640)")
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device=a.device)
    rows = []
    for i in range(len(frames)):
        f = frames[i]
        pts = _points("uniform", f, a.points, mix_seed(0, i, 0, a.points))
        rows.append(checks(model, f, pts, a.device, a.max_side or None))
    keys = sorted({k for r in rows for k in r})
    summary = {}
    for k in keys:
        vals = [r[k] for r in rows if r.get(k) is not None]
        summary[k] = {"max": max(vals), "mean": sum(vals) / len(vals)} if vals else None
    result = {"data": a.data, "frames": len(rows), "points": a.points, "checkpoint": a.checkpoint,
              "max_side": a.max_side, "summary": summary}
    print(json.dumps(result, indent=1))
    if a.out:
        atomic_write_text(a.out, json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
