"""Dense fill benchmark: pointfusion.ops.densify_uv vs its pure-PyTorch reference, scipy griddata (linear and
nearest) and IP-Basic (pointfusion.baselines.ipbasic_fill), in one process. Prints a table and writes
benchmarks/results/densify_<dev>.json.

    python benchmarks/bench_densify.py --device cpu|cuda [--quick] [--out DIR]

Shapes (issue 12): a 228x304 image (NYU crop) with 32 / 200 / 500 / 2000 / 20000 uniformly spread points, batch 1
and 32; 100k points (a LiDAR scan / AR depth map), batch 1; and the five model scales (228x304 down to 15x19, each
the stride-2 ceil of the one before) with 500 points, batch 1. On the CPU the op runs with 1 thread and with all
threads (T1 / Tn in the case name); the baselines are single-threaded numpy/scipy and run once, on batch 1 only
(per image: multiply by B for a batch). The reference is O(B H W N) and runs only where that is small.
"""
from __future__ import annotations

import numpy as np
import torch

from common import Row, free_cached, measure, op_main, report, scales

from pointfusion import reference
from pointfusion.baselines import ipbasic_fill
from pointfusion.ops import densify_uv


# (name, B, N, H, W)
CASES = [(f"B{b} N{n} 228x304", b, n, 228, 304) for b in (1, 32) for n in (32, 200, 500, 2000, 20000)]
CASES += [("B1 N100k 228x304", 1, 100000, 228, 304)]
CASES += [(f"B1 N500 s{i} {h}x{w}", 1, 500, h, w) for i, (h, w) in enumerate(scales(228, 304)) if i > 0]
QUICK = {"B1 N500 228x304", "B32 N500 228x304", "B1 N20000 228x304", "B1 N500 s4 15x19"}
REFERENCE_LIMIT = 2e8  # B * H * W * N pairs


def make_inputs(B, N, H, W, device):
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(B, N, 2, generator=g) * torch.tensor([float(W), float(H)]) - 0.5
    z = torch.rand(B, N, generator=g) * 4 + 1
    return uv.to(device), z.to(device)


def baselines(uv, z, H, W):
    """(name, fn) of the CPU baselines on the first cloud."""
    import scipy.interpolate

    pts, val = uv[0].cpu().double().numpy(), z[0].cpu().double().numpy()
    vv, uu = np.mgrid[0:H, 0:W]
    uvz = np.column_stack([pts, val])
    kw = {"max_depth": max(100.0, 1.25 * float(val.max()))}
    return [("griddata linear", lambda: scipy.interpolate.griddata(pts, val, (uu, vv), method="linear")),
            ("griddata nearest", lambda: scipy.interpolate.griddata(pts, val, (uu, vv), method="nearest")),
            ("ipbasic", lambda: ipbasic_fill(uvz, shape=(H, W), **kw))]


def run(device: str, quick: bool, out_dir):
    rows: list[Row] = []
    all_threads = torch.get_num_threads()
    threads = [1, all_threads] if device == "cpu" and all_threads > 1 else [all_threads]
    for name, B, N, H, W in CASES:
        if quick and name not in QUICK:
            continue
        uv, z = make_inputs(B, N, H, W, device)
        shape = dict(B=B, N=N, H=H, W=W, sectors=4, power=2.0)
        for t in threads:
            torch.set_num_threads(t)
            case = f"{name} T{t}" if device == "cpu" else name
            row = Row(case=case, method="pointfusion", shape=dict(shape, threads=t))
            measure(row, lambda: densify_uv(uv, z, (H, W)), device, min_run_time=0.2)
            rows.append(row)
            if t != threads[0]:
                continue
            row = Row(case=case, method="reference", shape=dict(shape, threads=t))
            if B * H * W * N <= REFERENCE_LIMIT:
                measure(row, lambda: reference.densify(uv, z, (H, W)), device, B * 4096 * N * 4 * 12,
                        min_run_time=0.2)
            else:
                row.note = "skipped: O(B H W N) too large"
            rows.append(row)
            if B == 1:
                for method, fn in baselines(uv, z, H, W):
                    row = Row(case=case, method=method, shape=dict(shape, threads=1), note="CPU, numpy/scipy")
                    measure(row, fn, "cpu", min_run_time=0.2)
                    rows.append(row)
        torch.set_num_threads(all_threads)
        free_cached(device)
    report(rows, "densify", device, out_dir, "densify")


if __name__ == "__main__":
    op_main(__doc__, run)
