"""How well variants of ``pointfusion.inference.depth_confidence`` rank a checkpoint's errors (issue 12's
confidence target): for each frame, point count and pattern, the RMSE of the more confident half of the valid
pixels / the RMSE of the other half (as scripts/model_checks.py measures it), for every (floor, far power, depth
power), the model run once per case as ``pointfusion eval`` runs it (the same point draws).

    python scripts/confidence_study.py --data rgbd:FOLDER --depth-scale 1000 --samples 8 --counts 32,200,500 \\
        [--intrinsics fx,fy,cx,cy] [--rgb-glob G --depth-glob G] [--out study.json]

Prints one row per variant: mean / max over frames of the ratio at each pattern and count (lower is better;
the target is <= 0.6). The row ``floor 0, power 1, depth power 0`` is the formula before session 10.
"""
from __future__ import annotations

import argparse
import itertools
import json

import torch

import pointfusion
from pointfusion import ops
from pointfusion.data import mix_seed
from pointfusion.evaluate import _points
from pointfusion.inference import depth_confidence, run_model
from model_checks import add_data_args, half_ratio, open_data  # scripts/: the same metric and data flags

FLOORS = (0.0, 0.001, 0.003, 0.01)
POWERS = (1, 2, 3, 4)
DEPTH_POWERS = (0, 1, 2, 3)


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    ap.add_argument("--counts", default="32,200,500")
    ap.add_argument("--patterns", default="uniform,sfm")
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")
    counts = [int(c) for c in a.counts.split(",")]
    patterns = a.patterns.split(",")
    variants = list(itertools.product(FLOORS, POWERS, DEPTH_POWERS))
    ratios = {v: {} for v in variants}  # (floor, power, depth power) -> {"pattern/count": [per-frame ratio]}
    for i in range(len(frames)):
        fr = frames[i]
        rgb, K = fr["rgb"][None], fr["intrinsics"].float()[None]
        H, W = rgb.shape[-2:]
        gt = fr["depth"].float().reshape(1, 1, H, W)
        for pattern, n in itertools.product(patterns, counts):
            pts = _points(pattern, fr, n, mix_seed(0, i, 0, n))[None]  # pointfusion eval's draw (seed 0)
            depth = run_model(model, rgb, pts, K)["depth"]
            proj = ops.project_points(pts, K, (H, W))
            dense = ops.densify_uv(proj.uv, proj.depth, (H, W), sectors=model.config.fill_sectors)
            valid = gt > 0
            err = (depth - gt).abs()[valid]
            lengths = (proj.pix >= 0).sum(1)
            for f, p, q in variants:
                conf = depth_confidence(depth, dense.distance, lengths, floor=f, far_power=p, depth_power=q)[valid]
                ratios[(f, p, q)].setdefault(f"{pattern}/{n}", []).append(half_ratio(err, conf))
        print(f"frame {i + 1}/{len(frames)}", flush=True)
    keys = [f"{pattern}/{n}" for pattern in patterns for n in counts]
    print(f"{a.data}, {len(frames)} frames; confident half / other half, mean / max over frames")
    print("| floor | power | depth power | " + " | ".join(keys) + " |")
    print("|---|---|---|" + "---|" * len(keys))
    summary = []
    for (f, p, q), per in ratios.items():
        cells = {k: {"mean": sum(v) / len(v), "max": max(v)} for k, v in per.items()}
        summary.append({"floor": f, "far_power": p, "depth_power": q, "ratios": cells})
        row = " | ".join(f"{cells[k]['mean']:.2f} / {cells[k]['max']:.2f}" for k in keys)
        print(f"| {f:g} | {p} | {q} | {row} |")
    if a.out:
        from pointfusion.checkpoint import atomic_write_text
        atomic_write_text(a.out, json.dumps({"data": a.data, "frames": len(frames), "checkpoint": a.checkpoint,
                                             "variants": summary}, indent=1) + "\n")


if __name__ == "__main__":
    main()
