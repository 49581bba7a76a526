"""RMSE of the fill model's depth with its correction scaled: fill * exp(a * log(depth / fill)) for a grid of
gains a, on ``pointfusion eval``'s exact point draws (a = 1 is eval's model row). Measured in docs/results.md,
session 11 (not kept: no single a helps every set).

    python scripts/correction_gain_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 24 --draws 1 \\
        [--counts 32,200,500,2000] [--patterns uniform,sfm] [--kitti] [--out study.json]
"""
from __future__ import annotations

import argparse
import itertools
import json

import torch

import pointfusion
from pointfusion.evaluate import _draw_seed, _points
from pointfusion.inference import run_model
from pointfusion.metrics import MetricAccumulator
from model_checks import add_data_args, add_sweep_args, open_data  # scripts/: the same data flags

GAINS = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1)


def gained(fill: torch.Tensor, depth: torch.Tensor, g: float) -> torch.Tensor:
    """The fill model's depth with its correction scaled by ``g``: fill * exp(g * log(depth / fill)) where there
    is a fill (> 0), else ``depth``; any shape."""
    corr = torch.where(fill > 0, depth.clamp_min(1e-12).log() - fill.clamp_min(1e-12).log(), 0.0)
    return torch.where(fill > 0, fill * torch.exp(g * corr), depth)


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--kitti", action="store_true", help="the KITTI protocol (mm)")
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")
    new = MetricAccumulator.kitti if a.kitti else MetricAccumulator.nyu
    patterns, counts = a.patterns.split(","), [int(c) for c in a.counts.split(",")]
    acc = {(p, n, g): new() for p in patterns for n in counts for g in GAINS}
    for i in range(len(frames)):
        fr = frames[i]
        gt, K = fr["depth"].float(), fr["intrinsics"].float()
        for pi, p in enumerate(patterns):
            for n, d in itertools.product(counts, range(a.draws)):
                pts = _points(p, fr, n, _draw_seed(0, i, pi, n, d))  # pointfusion eval's draw (seed 0)
                out = run_model(model, fr["rgb"][None], pts[None], K[None])
                depth, fill = out["depth"].float(), out["fill"].float()
                for g in GAINS:
                    acc[(p, n, g)].update(gained(fill, depth, g), gt[None])
        print(f"frame {i + 1}/{len(frames)}", flush=True)
    rmse = {f"{p}/{n}/{g}": float(acc[(p, n, g)].mean_over_images()["rmse"])
            for p in patterns for n in counts for g in GAINS}
    print("| cell | " + " | ".join(f"a = {g:g}" for g in GAINS) + " |")
    print("|---|" + "---|" * len(GAINS))
    for p, n in itertools.product(patterns, counts):
        base = rmse[f"{p}/{n}/1.0"]
        print(f"| {p} {n} | " + " | ".join(f"{rmse[f'{p}/{n}/{g}'] / base - 1:+.1%}" for g in GAINS) + " |")
    if a.out:
        from pointfusion.checkpoint import atomic_write_text
        atomic_write_text(a.out, json.dumps({"data": a.data, "frames": len(frames), "draws": a.draws,
                                             "checkpoint": a.checkpoint, "rmse": rmse}, indent=1) + "\n")


if __name__ == "__main__":
    main()
