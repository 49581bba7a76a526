"""Where the model's gain over the fill lies: mean and RMS of log(depth / ground truth) of the model (what
``predict`` gives, :func:`pointfusion.inference.run_model`) and of the fill, per bin of log(fill / the median point
depth), uniform points, on ``pointfusion eval``'s draws. Measured in docs/results.md, session 12.

    python scripts/depth_bin_study.py --checkpoint pointfusion-small --data rgbd:FOLDER --depth-scale 5000 \\
        --samples 12 [--counts 32,200,500] [--draws 2]
"""
from __future__ import annotations

import argparse
import math

import numpy as np
import torch

import pointfusion
from pointfusion.evaluate import _draw_seed, _points
from pointfusion.inference import run_model
from model_checks import add_data_args, open_data  # scripts/: the same data flags

EDGES = np.array([-math.inf, -0.6, -0.3, -0.1, 0.1, 0.3, 0.6, 0.9, math.inf])


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    ap.add_argument("--counts", default="32,200,500")
    ap.add_argument("--draws", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(1)
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint or "pointfusion-small", device="cpu")
    bins = len(EDGES) - 1
    for n in (int(c) for c in a.counts.split(",")):
        sums = {k: np.zeros(bins) for k in ("count", "model", "fill", "model2", "fill2")}
        for i in range(len(frames)):
            f = frames[i]
            for d in range(a.draws):
                pts = _points("uniform", f, n, _draw_seed(0, i, 0, n, d))
                out = run_model(model, f["rgb"][None], pts[None], f["intrinsics"].float()[None])
                gt = f["depth"].float()[0]
                ok = gt > 0
                z = pts[:, 2]
                median = z[torch.isfinite(z) & (z > 0)].median()
                fill, depth = out["fill"][0, 0], out["depth"][0, 0]
                b = np.clip(np.digitize(torch.log(fill / median)[ok].numpy(), EDGES) - 1, 0, bins - 1)
                em, ef = torch.log(depth / gt)[ok].numpy(), torch.log(fill / gt)[ok].numpy()
                for key, v in (("count", np.ones_like(em)), ("model", em), ("fill", ef), ("model2", em ** 2),
                               ("fill2", ef ** 2)):
                    sums[key] += np.bincount(b, v, bins)
        c = np.maximum(sums["count"], 1)
        print(f"{n} points: bin of log(fill / median), share of pixels, mean log error model / fill, RMS model / "
              "fill (change)")
        for j in range(bins):
            if sums["count"][j] == 0:
                print(f"  [{EDGES[j]:5.1f}, {EDGES[j + 1]:5.1f})  no pixel")
                continue
            rm, rf = math.sqrt(sums["model2"][j] / c[j]), math.sqrt(sums["fill2"][j] / c[j])
            print(f"  [{EDGES[j]:5.1f}, {EDGES[j + 1]:5.1f})  {sums['count'][j] / sums['count'].sum():.3f}  "
                  f"{sums['model'][j] / c[j]:+.3f} / {sums['fill'][j] / c[j]:+.3f}  {rm:.3f} / {rf:.3f} "
                  f"({rm / max(rf, 1e-12) - 1:+.0%})")


if __name__ == "__main__":
    main()
