"""RMSE of the fill model's depth after an edge-preserving guided filter (He et al., ECCV 2010) of its log-depth,
with the frame's gray image as the guide, on ``pointfusion eval``'s exact point draws. Asks whether the image holds
depth edges that the model leaves unused (the shipped small model ignores the image: model_checks.py's
``gray_image_rmse_ratio``). The control ``box`` filters with a constant guide, i.e. plain smoothing of the same
radius: a gain that ``box`` also gets is variance removed, not the image used. Measured in docs/results.md,
session 16.

    python scripts/guided_filter_study.py --checkpoint CKPT --data rgbd:FOLDER --depth-scale 5000 --samples 24 \\
        [--counts 32,200,500] [--patterns uniform,sfm] [--kitti] [--out study.json]
"""
from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F

import pointfusion
from pointfusion.inference import run_model
from model_checks import add_data_args, add_sweep_args, open_data, report_variants, sweep_variants  # scripts/

# variant -> (radius in pixels of the frame, eps on the guide's variance (gray in [0, 1]), constant guide)
VARIANTS = {"model": None, "guided r2": (2, 1e-3, False), "guided r4": (4, 1e-3, False),
            "guided r8": (8, 1e-3, False), "box r4": (4, 1e-3, True)}


def box(x: torch.Tensor, r: int) -> torch.Tensor:
    """Mean over the (2r + 1)^2 window, edges replicated; [B, 1, H, W] -> same."""
    return F.avg_pool2d(F.pad(x, (r, r, r, r), mode="replicate"), 2 * r + 1, stride=1)


def guided_filter(guide: torch.Tensor, x: torch.Tensor, r: int, eps: float) -> torch.Tensor:
    """He et al.'s gray-guide filter: locally ``x ~ a * guide + b`` in each window; [B, 1, H, W] each."""
    mean_g, mean_x = box(guide, r), box(x, r)
    a = (box(guide * x, r) - mean_g * mean_x) / (box(guide * guide, r) - mean_g * mean_g + eps)
    b = mean_x - a * mean_g
    return box(a, r) * guide + box(b, r)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    add_sweep_args(ap)
    ap.add_argument("--kitti", action="store_true", help="the KITTI protocol (mm)")
    ap.add_argument("--out")
    a = ap.parse_args()
    frames = open_data(a)
    model = pointfusion.load_model(a.checkpoint, device="cpu")
    names = list(VARIANTS)

    def predict(fr, pts, K):
        depth = run_model(model, fr["rgb"][None], pts[None], K[None])["depth"].float()  # [1, 1, H, W]
        gray = fr["rgb"].float().mean(0)[None, None]  # eval's frames are float in [0, 1]
        log_depth = depth.clamp_min(1e-6).log()
        out = {}
        for i, name in enumerate(names):
            spec = VARIANTS[name]
            if spec is None:
                out[i] = depth
                continue
            r, eps, flat = spec
            out[i] = guided_filter(torch.zeros_like(gray) if flat else gray, log_depth, r, eps).exp()
        return out

    rmse = sweep_variants(a, frames, range(len(names)), predict)
    print("variants:", ", ".join(f"{i} = {n}" for i, n in enumerate(names)))
    report_variants(a, frames, rmse, range(len(names)), 0, "variant", names=names)


if __name__ == "__main__":
    main()
