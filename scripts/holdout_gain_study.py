"""Can a frame's own points tell how far to trust the model's correction? Per frame-draw, the gain a of
depth = fill * exp(a * log(model / fill)) is chosen by k-fold cross-validation on the input points alone (each fold's
points held out, the model run on the rest, the error measured at the held-out points' pixels against their own
depths: no ground truth is used), and the result compared with the model (a = 1), the fill (a = 0), linear
interpolation and the oracle gain (chosen with the ground truth: the bound). Same draws as ``pointfusion eval``.

    python scripts/holdout_gain_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 8 \\
        [--counts 200,500] [--patterns uniform,sfm] [--folds 4] [--out study.json]
"""
from __future__ import annotations

import argparse
import itertools
import json

import numpy as np
import torch

import pointfusion
from pointfusion import ops
from pointfusion.baselines import linear_fill
from pointfusion.evaluate import _draw_seed, _points, _uvz
from pointfusion.inference import run_model
from correction_gain_study import gained  # scripts/: the same scaled correction
from model_checks import add_data_args, add_sweep_args, open_data  # scripts/: the same data flags

GAINS = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25)


def _rmse(pred: torch.Tensor, gt: torch.Tensor) -> float:
    m = gt > 0
    return float((pred[m] - gt[m]).pow(2).mean().sqrt())


@torch.no_grad()
def holdout_errors(model, rgb, pts, K, folds: int, seed: int) -> np.ndarray:
    """Squared depth error summed over the held-out points for each gain of :data:`GAINS` (and linear, last):
    float64 [len(GAINS) + 1]. ``pts`` [N, 3]; points outside the image or not in front are never held out."""
    H, W = rgb.shape[-2:]
    proj = ops.project_points(pts[None].float(), K[None].float(), (H, W))
    uv, ok = proj.uv[0], proj.pix[0] >= 0
    idx = torch.nonzero(ok).flatten()
    idx = idx[torch.randperm(len(idx), generator=torch.Generator().manual_seed(seed))]
    err = np.zeros(len(GAINS) + 1)
    for f in range(folds):
        out_i = idx[f::folds]
        keep = torch.ones(len(pts), dtype=torch.bool)
        keep[out_i] = False
        res = run_model(model, rgb[None], pts[keep][None], K[None])
        u = uv[out_i, 0].round().long().clamp(0, W - 1)
        v = uv[out_i, 1].round().long().clamp(0, H - 1)
        z = pts[out_i, 2].double()
        depth, fill = res["depth"][0, 0].float(), res["fill"][0, 0].float()
        for gi, g in enumerate(GAINS):
            err[gi] += float((gained(fill, depth, g)[v, u].double() - z).pow(2).sum())
        lin = linear_fill(_uvz(pts[keep], K), shape=(H, W))
        err[-1] += float((torch.from_numpy(np.asarray(lin))[v, u].double() - z).pow(2).sum())
    return err


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--folds", type=int, default=4)
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")
    patterns, counts = a.patterns.split(","), [int(c) for c in a.counts.split(",")]
    rows = []
    for i in range(len(frames)):
        fr = frames[i]
        gt, K, rgb = fr["depth"].float(), fr["intrinsics"].float(), fr["rgb"]
        H, W = gt.shape[-2:]
        for pi, p in enumerate(patterns):
            for n, d in itertools.product(counts, range(a.draws)):
                seed = _draw_seed(0, i, pi, n, d)
                pts = _points(p, fr, n, seed)  # pointfusion eval's draw (seed 0)
                with torch.no_grad():
                    out = run_model(model, rgb[None], pts[None], K[None])
                depth, fill = out["depth"][0, 0].float(), out["fill"][0, 0].float()
                g2 = gt.reshape(H, W)
                per_gain = [_rmse(gained(fill, depth, g), g2) for g in GAINS]
                lin = torch.from_numpy(np.asarray(linear_fill(_uvz(pts, K), shape=(H, W)), np.float32))
                cv = holdout_errors(model, rgb, pts, K, a.folds, seed)
                pick = int(np.argmin(cv[:-1]))
                rows.append({"frame": i, "pattern": p, "count": n, "draw": d, "rmse_gain": per_gain,
                             "rmse_linear": _rmse(lin, g2), "cv_sq_err": cv.tolist(), "cv_gain": GAINS[pick],
                             "rmse_cv": per_gain[pick],
                             "rmse_cv_or_linear": _rmse(lin, g2) if cv[-1] < cv[pick] else per_gain[pick]})
        print(f"frame {i + 1}/{len(frames)}", flush=True)
    g1 = GAINS.index(1.0)
    print("| cell | model | fill | oracle gain | cv gain | cv gain or linear | linear | mean cv gain |")
    print("|---|---|---|---|---|---|---|---|")
    for p, n in itertools.product(patterns, counts):
        rs = [r for r in rows if r["pattern"] == p and r["count"] == n]
        mean = lambda f: float(np.mean([f(r) for r in rs]))  # noqa: E731  mean over frame-draws, as eval
        lin = mean(lambda r: r["rmse_linear"])
        cells = [mean(lambda r: r["rmse_gain"][g1]), mean(lambda r: r["rmse_gain"][0]),
                 mean(lambda r: min(r["rmse_gain"])), mean(lambda r: r["rmse_cv"]),
                 mean(lambda r: r["rmse_cv_or_linear"])]
        print(f"| {p} {n} | " + " | ".join(f"{c:.4f} ({c / lin - 1:+.1%})" for c in cells)
              + f" | {lin:.4f} | {mean(lambda r: r['cv_gain']):.2f} |", flush=True)
    if a.out:
        from pointfusion.checkpoint import atomic_write_text
        atomic_write_text(a.out, json.dumps({"data": a.data, "frames": len(frames), "draws": a.draws,
                                             "folds": a.folds, "gains": GAINS, "checkpoint": a.checkpoint,
                                             "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
