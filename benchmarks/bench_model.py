"""PointFusion model benchmark: forward (eval) and forward+backward (train) time and peak memory, float32 and
bf16 autocast, for a few input sizes and point counts. Prints a table, writes benchmarks/results/model_<dev>.json.

    python benchmarks/bench_model.py --device cuda [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse

import torch

from common import Row, median_ms, peak_mem_mb, print_table, write_json

from pointfusion.losses import multiscale_loss
from pointfusion.models import PointFusion, PointFusionConfig


def make_batch(B, H, W, N, device):
    g = torch.Generator().manual_seed(0)
    f = 0.8 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]]).expand(B, 3, 3).contiguous()
    u, v = torch.rand(B, N, generator=g) * (W - 1), torch.rand(B, N, generator=g) * (H - 1)
    z = 1 + 4 * torch.rand(B, N, generator=g)
    pts = torch.stack([(u - K[:, 0, 2:3]) / f * z, (v - K[:, 1, 2:3]) / f * z, z], -1)
    rgb = torch.rand(B, 3, H, W, generator=g)
    gt = 1 + 4 * torch.rand(B, 1, H, W, generator=g)
    return rgb.to(device), pts.to(device), K.to(device), gt.to(device)


def run(device, quick, out_dir):
    width = 1.0 if device == "cuda" else 0.25
    cases = [(1, 228, 304, 500), (8, 228, 304, 500), (8, 228, 304, 0), (32, 228, 304, 500), (1, 352, 1216, 5000)]
    if quick or device == "cpu":
        cases = [(1, 228, 304, 500), (8, 228, 304, 500)]
    rows = []
    for B, H, W, N in cases:
        rgb, pts, K, gt = make_batch(B, H, W, N, device)
        model = PointFusion(PointFusionConfig(width=width)).to(device)
        n_params = sum(p.numel() for p in model.parameters())
        for dtype in (torch.float32, torch.bfloat16):
            shape = dict(B=B, H=H, W=W, N=N, width=width, params=n_params, dtype=str(dtype).split(".")[-1])
            amp = dict(device_type=device, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16)

            def fwd():
                model.eval()
                with torch.no_grad(), torch.autocast(**amp):
                    return model(rgb, pts, K)["depth"]

            def train_step():
                model.train()
                with torch.autocast(**amp):
                    out = model(rgb, pts, K)
                    loss = multiscale_loss(out["multiscale"], gt)
                loss.backward()
                model.zero_grad(set_to_none=True)
                return loss.detach()

            for mode, fn in (("forward (eval)", fwd), ("forward+backward", train_step)):
                if mode == "forward+backward" and B == 1 and H > 300:
                    continue
                row = Row(case=f"B{B} {H}x{W} N{N} {shape['dtype']}", method=mode, shape=shape)
                try:
                    row.median_ms = median_ms(fn, device, min_run_time=0.5)
                    row.peak_mem_mb = peak_mem_mb(fn, device)
                    row.extra["images_per_s"] = B / (row.median_ms * 1e-3)
                except RuntimeError as err:
                    row.note = f"failed: {str(err).splitlines()[0][:90]}"
                rows.append(row)
        del model
        if device == "cuda":
            torch.cuda.empty_cache()
    print_table(rows, f"PointFusion (width {width}) on {device} "
                      f"({torch.cuda.get_device_name(0) if device == 'cuda' else 'CPU'}, torch {torch.__version__})")
    write_json("model", device, rows, out_dir)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    run(args.device, args.quick, args.out)
