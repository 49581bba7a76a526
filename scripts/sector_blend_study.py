"""A robust blend of the fill's sector depths: each sector's inverse-distance weight divided by
1 + ((log z_s - m_s) / tau)^2, m_s the weighted mean log depth of the other sectors, so that one sector far from
the others' consensus counts less. Computed with the reference's rules (all pixel-point pairs, 4 sectors) at half
the frames' resolution (every other pixel of the ground truth), for a grid of tau (None: the plain fill).
Measured in docs/results.md, session 12 (not kept: +-2% RMSE, and an outlier's reach hardly shrinks).

    python scripts/sector_blend_study.py --data rgbd:FOLDER --depth-scale 5000 --samples 8 [--mode quality|outlier]
"""
from __future__ import annotations

import argparse
import math

import torch

from pointfusion import ops
from pointfusion.evaluate import _draw_seed, _points
from pointfusion.metrics import MetricAccumulator
from pointfusion.reference.densify import BAND_DELTA, BAND_TAU, SECTOR_ORIGIN
from model_checks import add_data_args, open_data  # scripts/: the same data flags

TAUS = (None, 0.5, 0.3, 0.2, 0.1)


def sector_depths(uv: torch.Tensor, z: torch.Tensor, H: int, W: int, chunk: int = 8192):
    """(d1 [4, H * W], z_s [4, H * W]) of one cloud (uv [N, 2], z [N] float64), the reference's sector rules."""
    u, v = uv[:, 0], uv[:, 1]
    gi, gj = torch.meshgrid(torch.arange(H, dtype=uv.dtype), torch.arange(W, dtype=uv.dtype), indexing="ij")
    gj, gi = gj.reshape(-1), gi.reshape(-1)
    D = torch.full((4, H * W), math.inf, dtype=uv.dtype)
    Z = torch.zeros(4, H * W, dtype=uv.dtype)
    for c0 in range(0, H * W, chunk):
        qj, qi = gj[c0:c0 + chunk, None], gi[c0:c0 + chunk, None]
        d2 = (u - qj) ** 2 + (v - qi) ** 2
        sec = (u - (qj + SECTOR_ORIGIN[0]) < 0).long() + 2 * (v - (qi + SECTOR_ORIGIN[1]) < 0).long()
        for s in range(4):
            ds = torch.where(sec == s, d2, math.inf)
            m = ds.amin(-1)
            g = (1 - (ds - m[:, None]) / (m[:, None] * BAND_TAU + BAND_DELTA)).clamp(0, 1)
            g = torch.where((sec == s) & torch.isfinite(m)[:, None], g, 0.0)
            gs = g.sum(-1)
            D[s, c0:c0 + chunk] = m
            Z[s, c0:c0 + chunk] = torch.where(gs > 0, (g * z).sum(-1) / gs.clamp_min(1e-30), 0.0)
    return D, Z


def blend(D: torch.Tensor, Z: torch.Tensor, tau) -> torch.Tensor:
    """[H * W] fill from the sector depths: inverse squared distance weights, robust when tau is a number."""
    found = torch.isfinite(D)
    w = torch.where(found, (D.amin(0) + 1e-12) / (D + 1e-12), 0.0)
    if tau is not None:
        lz = torch.where(found, torch.log(Z.clamp_min(1e-12)), 0.0)
        others = w.sum(0) - w
        m = ((w * lz).sum(0) - w * lz) / others.clamp_min(1e-30)
        dev = torch.where(found & (others > 0), (lz - m) / tau, 0.0)
        w = w / (1 + dev * dev)
    return (w * Z).sum(0) / w.sum(0)


def half_res_cloud(frame, pts):
    """(uv [N, 2] on the half grid, z [N], (h, w)) of the valid points: pixel (i, j) there is (2i, 2j) here."""
    H, W = frame["depth"].shape[-2:]
    pr = ops.project_points(pts[None].double(), frame["intrinsics"].double()[None], (H, W))
    ok = pr.pix[0] >= 0
    return pr.uv[0][ok] / 2, pr.depth[0][ok], (H // 2, W // 2)


def quality(frames, draws: int) -> None:
    for pi, pattern in enumerate(("uniform", "sfm")):
        for n in (32, 200, 500):
            acc = {t: MetricAccumulator.nyu() for t in TAUS}
            for i in range(len(frames)):
                f = frames[i]
                gt = f["depth"].float()[:, ::2, ::2]
                for d in range(draws):
                    uv, z, (h, w) = half_res_cloud(f, _points(pattern, f, n, _draw_seed(0, i, pi, n, d)))
                    D, Z = sector_depths(uv, z, h, w)
                    for t in TAUS:
                        acc[t].update(blend(D, Z, t).view(1, 1, h, w).float(), gt[None])
            rmse = {t: acc[t].mean_over_images()["rmse"] for t in TAUS}
            print(f"{pattern} {n}: " + " ".join(f"tau {t}: {r:.4f} ({r / rmse[None] - 1:+.1%})"
                                                  for t, r in rmse.items()), flush=True)


def outlier(frames) -> None:
    """One point at 3x its depth: the fill's largest relative change beyond 32 px (full-resolution pixels) and the
    share of those pixels changed by more than 1%, as scripts/model_checks.py's outlier_far_fill / _share, beside
    the share of those pixels whose nearest point is the outlier."""
    for n in (32, 200, 500):
        big, share = {t: [] for t in TAUS}, {t: [] for t in TAUS}
        nearest = [0.0] * len(frames)
        for i in range(len(frames)):
            f = frames[i]
            uv, z, (h, w) = half_res_cloud(f, _points("uniform", f, n, 100 + i))
            z1 = z.clone()
            z1[0] *= 3
            (D0, Z0), (D1, Z1) = sector_depths(uv, z, h, w), sector_depths(uv, z1, h, w)
            gi, gj = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
            d2 = ((gj - uv[0, 0]) ** 2 + (gi - uv[0, 1]) ** 2).reshape(-1)
            far = d2.sqrt() * 2 > 32
            nearest[i] = float((d2[far] <= D0.amin(0)[far]).double().mean())  # the outlier is the nearest point
            for t in TAUS:
                f0 = blend(D0, Z0, t)
                change = ((blend(D1, Z1, t) - f0).abs() / f0)[far]
                big[t].append(float(change.max()))
                share[t].append(float((change > 0.01).double().mean()))
        print(f"{n} points: the outlier is the nearest point of {sum(nearest) / len(nearest):.3f} of the pixels "
              "beyond 32 px; " + " ".join(f"tau {t}: largest {sum(big[t]) / len(big[t]):.2f} share "
                                         f"{sum(share[t]) / len(share[t]):.3f}" for t in TAUS), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_data_args(ap)
    ap.add_argument("--mode", choices=("quality", "outlier"), default="quality")
    ap.add_argument("--draws", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(1)
    frames = open_data(a)
    if a.mode == "quality":
        quality(frames, a.draws)
    else:
        outlier(frames)


if __name__ == "__main__":
    main()
