"""The fill with gross outliers rejected first: each point is dropped when its log depth is more than
max(tau, c * 1.4826 * MAD) from the median of its k nearest image-plane neighbours (a statistical outlier test, as
point-cloud tools apply), then ``densify``. Scored beside linear and the plain fill on ``pointfusion eval``'s exact
point draws (the variants run as extra baselines of :func:`pointfusion.evaluate.evaluate`). Measured in
docs/results.md, session 12 (not kept: it drops more real structure than outliers, worse in every cell).

    python scripts/outlier_rejection_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 24 --draws 1 \\
        [--counts 32,200,500,2000] [--patterns uniform,sfm] [--out study.json]
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from pointfusion import baselines, ops
from pointfusion.evaluate import evaluate
from model_checks import add_data_args, add_sweep_args, open_data  # scripts/: the same data flags

# name -> (k neighbours, tau = the smallest log-depth deviation rejected, c = its multiple of the robust sigma)
VARIANTS = {"reject_k6_t1.2_c3": (6, math.log(1.2), 3.0), "reject_k8_t1.2_c3": (8, math.log(1.2), 3.0),
            "reject_k6_t1.3_c3": (6, math.log(1.3), 3.0), "reject_k6_t1.2_c2": (6, math.log(1.2), 2.0)}


def rejected(uv: torch.Tensor, logz: torch.Tensor, k: int, tau: float, c: float) -> torch.Tensor:
    """[N] bool: the points that fail the test (uv [N, 2], logz [N], float64; N > k)."""
    nn = ops.knn(uv[None], uv[None], k + 1).idx[0, :, 1:]  # the first neighbour is the point itself
    nb = logz[nn]
    med = nb.median(1).values
    mad = (nb - med[:, None]).abs().median(1).values
    return (logz - med).abs() > torch.clamp(c * 1.4826 * mad, min=tau)


def rejecting_fill(k: int, tau: float, c: float):
    def fill(sparse, shape=None):
        uvz = np.asarray(sparse, np.float64)
        if len(uvz) > k:
            t = torch.from_numpy(uvz)
            uvz = uvz[~rejected(t[:, :2], torch.log(t[:, 2]), k, tau, c).numpy()]
        return baselines.densify_fill(uvz, shape=shape)
    return fill


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--out")
    a = ap.parse_args()
    for name, args in VARIANTS.items():
        baselines.BASELINES[name] = rejecting_fill(*args)
    r = evaluate(None, open_data(a), counts=[int(n) for n in a.counts.split(",")], patterns=a.patterns.split(","),
                 baselines=["linear", "fill", *VARIANTS], draws=a.draws)
    for p in r["patterns"]:
        for m in r["methods"]:
            cells = " ".join(f"{r['metrics'][p][m][str(n)]['rmse']:.4f}" for n in r["counts"])
            print(f"{p:8s} {m:18s} {cells}")
    if a.out:
        from pointfusion.checkpoint import atomic_write_text
        r["note"] = f"scripts/outlier_rejection_study.py --data {a.data} --samples {a.samples} --draws {a.draws}"
        atomic_write_text(a.out, json.dumps(r, indent=1))


if __name__ == "__main__":
    main()
