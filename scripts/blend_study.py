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
import itertools
import json

import numpy as np
import torch

import pointfusion
from pointfusion.baselines import densify_fill, ipbasic_fill, linear_fill
from pointfusion.evaluate import _draw_seed, _points, _run_baseline, _uvz
from pointfusion.inference import run_model
from pointfusion.metrics import MetricAccumulator
from model_checks import add_data_args, add_sweep_args, open_data  # scripts/: the same data flags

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


@torch.no_grad()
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
    new = MetricAccumulator.kitti if a.kitti else MetricAccumulator.nyu
    patterns, counts = a.patterns.split(","), [int(c) for c in a.counts.split(",")]
    acc = {(p, n, w): new() for p in patterns for n in counts for w in WEIGHTS}
    for i in range(len(frames)):
        fr = frames[i]
        gt, K = fr["depth"].float(), fr["intrinsics"].float()
        for pi, p in enumerate(patterns):
            for n, d in itertools.product(counts, range(a.draws)):
                pts = _points(p, fr, n, _draw_seed(0, i, pi, n, d))  # pointfusion eval's draw (seed 0)
                depth = run_model(model, fr["rgb"][None], pts[None], K[None])["depth"].float()
                lin = partner(_uvz(pts, K), tuple(gt.shape[-2:]))
                if lin is None:
                    continue
                lin = torch.from_numpy(np.asarray(lin, np.float32)).view_as(depth)
                for w in WEIGHTS:
                    acc[(p, n, w)].update(w * depth + (1 - w) * lin, gt[None])
        print(f"frame {i + 1}/{len(frames)}", flush=True)
    rmse = {f"{p}/{n}/{w}": float(acc[(p, n, w)].mean_over_images()["rmse"])
            for p in patterns for n in counts for w in WEIGHTS}
    print("| cell | " + " | ".join(f"w = {w:g}" for w in WEIGHTS) + " |")
    print("|---|" + "---|" * len(WEIGHTS))
    for p, n in itertools.product(patterns, counts):
        base = rmse[f"{p}/{n}/0.0"]
        print(f"| {p} {n} | " + " | ".join(f"{rmse[f'{p}/{n}/{w}'] / base - 1:+.1%}" for w in WEIGHTS) + " |")
    if a.out:
        from pointfusion.checkpoint import atomic_write_text
        atomic_write_text(a.out, json.dumps({"data": a.data, "frames": len(frames), "draws": a.draws,
                                             "partner": a.partner, "checkpoint": a.checkpoint, "rmse": rmse},
                                            indent=1) + "\n")


if __name__ == "__main__":
    main()
