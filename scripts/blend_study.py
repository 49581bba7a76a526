"""RMSE of the fill model's depth blended with an interpolation of the same points: w * model + (1 - w) *
partner for a grid of weights w (w = 1 is eval's model row, w = 0 the partner's), on ``pointfusion eval``'s exact
point draws. Asks whether the two answers' errors are independent enough that a fixed mix beats both, i.e. whether
the partner is worth an input of the model. Partners: ``linear`` and ``ipbasic`` (pointfusion.baselines), or
``densify:SECTORS:POWER`` (the fill op with other settings). Measured in docs/results.md, session 15.

    python scripts/blend_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 24 --draws 1 \\
        [--partner linear] [--counts 32,200,500] [--patterns uniform,sfm] [--kitti] [--out study.json]
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

import pointfusion
from pointfusion.baselines import densify_fill, ipbasic_fill, linear_fill
from pointfusion.evaluate import _run_baseline, _uvz
from pointfusion.inference import run_model
from model_checks import add_data_args, add_sweep_args, open_data, report_variants, sweep_variants  # scripts/

WEIGHTS = (0.0, 0.25, 0.4, 0.5, 0.6, 0.75, 1.0)


def partner_fill(spec: str):
    """The partner's fill function ``(uvz [N, 3], shape) -> [H, W] or None`` named by ``--partner``."""
    if spec in ("linear", "ipbasic"):
        fill = linear_fill if spec == "linear" else ipbasic_fill
        return lambda uvz, shape: _run_baseline(spec, fill, uvz, shape)  # eval's call (IP-Basic's max_depth)
    kind, _, rest = spec.partition(":")
    if kind != "densify" or rest.count(":") != 1:
        raise SystemExit(f"blend_study: --partner must be linear, ipbasic or densify:SECTORS:POWER, "
                         f"got {spec!r}")
    sectors, power = rest.split(":")
    return lambda uvz, shape: densify_fill(uvz, shape=shape, sectors=int(sectors), power=float(power)) \
        if len(uvz) else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--kitti", action="store_true", help="the KITTI protocol (mm)")
    ap.add_argument("--partner", default="linear", help="linear, ipbasic or densify:SECTORS:POWER")
    ap.add_argument("--out")
    a = ap.parse_args()
    partner = partner_fill(a.partner)
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")

    def predict(fr, pts, K):
        depth = run_model(model, fr["rgb"][None], pts[None], K[None])["depth"].float()
        other = partner(_uvz(pts, K), tuple(fr["depth"].shape[-2:]))
        if other is None:
            return None
        other = torch.from_numpy(np.asarray(other, np.float32)).view_as(depth)
        return {w: w * depth + (1 - w) * other for w in WEIGHTS}

    rmse = sweep_variants(a, frames, WEIGHTS, predict)
    report_variants(a, frames, rmse, WEIGHTS, 0.0, "w", partner=a.partner)


if __name__ == "__main__":
    main()
