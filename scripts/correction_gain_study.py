"""RMSE of the fill model's depth with its correction scaled: fill * exp(a * log(depth / fill)) for a grid of
gains a, on ``pointfusion eval``'s exact point draws (a = 1 is eval's model row). Measured in docs/results.md,
session 11 (not kept: no single a helps every set).

    python scripts/correction_gain_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 24 --draws 1 \\
        [--counts 32,200,500,2000] [--patterns uniform,sfm] [--kitti] [--out study.json]
"""
from __future__ import annotations

import argparse

import torch

import pointfusion
from pointfusion.inference import run_model
from model_checks import add_data_args, add_sweep_args, open_data, report_variants, sweep_variants  # scripts/

GAINS = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1)


def gained(fill: torch.Tensor, depth: torch.Tensor, g: float) -> torch.Tensor:
    """The fill model's depth with its correction scaled by ``g``: fill * exp(g * log(depth / fill)) where there
    is a fill (> 0), else ``depth``; any shape."""
    corr = torch.where(fill > 0, depth.clamp_min(1e-12).log() - fill.clamp_min(1e-12).log(), 0.0)
    return torch.where(fill > 0, fill * torch.exp(g * corr), depth)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--kitti", action="store_true", help="the KITTI protocol (mm)")
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")

    def predict(fr, pts, K):
        out = run_model(model, fr["rgb"][None], pts[None], K[None])
        depth, fill = out["depth"].float(), out["fill"].float()
        return {g: gained(fill, depth, g) for g in GAINS}

    rmse = sweep_variants(a, frames, GAINS, predict)
    report_variants(a, frames, rmse, GAINS, 1.0, "a")


if __name__ == "__main__":
    main()
