"""Projection / sparse depth / scatter / gather benchmark: each pointfusion op vs its pure-PyTorch reference, in
one process. Prints a table and writes benchmarks/results/projection_<dev>.json.

    python benchmarks/bench_projection.py --device cuda [--quick] [--out DIR]

Shapes (issue 3): B=32 clouds of 20,000 points into 256x256 with C=64 channels; B=8 KITTI-sized scans (20,000
points) into 376x1241, C=64; and the five scales of a 228x304 (NYU crop) image with 500 points, B=8, C=64, each
scale the stride-2 (ceil) downsampling of the one before. The floor of a row is max(bytes that must move /
measured bandwidth, an empty op's launch time); the bytes counted are the inputs read once and the outputs
written once (for a gather: only the pixels that are read).
"""
from __future__ import annotations

import torch

from common import Row, floor_ms, free_cached, measure, op_main, report, scales
from samples import camera, scene_points

from pointfusion import reference
from pointfusion.ops import gather_from_image, project_points, scale_intrinsics, scatter_to_image, sparse_depth


# (name, B, N, H, W, C, src size for the intrinsics)
CASES = [("B32 N20k 256x256", 32, 20000, 256, 256, 64, (256, 256)),
         ("KITTI B8 N20k", 8, 20000, 376, 1241, 64, (376, 1241))]
CASES += [(f"NYU N500 s{i} {h}x{w}", 8, 500, h, w, 64, (228, 304)) for i, (h, w) in enumerate(scales(228, 304))]
QUICK = {CASES[0][0], CASES[2][0], CASES[-1][0]}
OPS = ["project", "depth min", "depth mean", "scat sum", "scat mean", "scat max", "gather", "scat mean f+b",
       "gather f+b"]


def make_inputs(B, N, H, W, C, src, device):
    g = torch.Generator().manual_seed(0)
    pts = scene_points(B, N, generator=g, behind=0.05, spread=0.8).to(device)
    K = scale_intrinsics(camera(*src, B=B, generator=g), src, (H, W), mode="stride").to(device)
    pix, _, depth = project_points(pts, K, (H, W))
    feats = torch.randn(B, C, N, generator=g).to(device)
    img = torch.randn(B, C, H, W, generator=g).to(device)
    return pts, K, pix, depth, feats, img


def op_fns(op, B, N, H, W, C, inputs):
    """(ours, reference, bytes that must move, reference scratch bytes) for one op."""
    pts, K, pix, depth, feats, img = inputs
    P = H * W
    if op == "project":
        return (lambda: project_points(pts, K, (H, W)), lambda: reference.project_points(pts, K, (H, W)),
                B * N * (12 + 8 + 8 + 4), B * N * 4 * 40)
    if op.startswith("depth"):
        r = op.split()[1]
        return (lambda: sparse_depth(pix, depth, (H, W), reduce=r),
                lambda: reference.sparse_depth(pix, depth, (H, W), reduce=r), B * N * 12 + B * P * 5, B * P * 24)
    scatter_bytes = B * C * N * 4 + B * N * 8 + B * C * P * 4
    gather_bytes = B * N * 8 + 2 * B * C * N * 4
    ref_scratch = B * C * (P + 1) * 4 * 2 + B * C * N * 8
    if op in ("scat sum", "scat mean", "scat max"):
        r = op.split()[1]
        return (lambda: scatter_to_image(feats, pix, (H, W), reduce=r),
                lambda: reference.scatter_to_image(feats, pix, (H, W), reduce=r), scatter_bytes, ref_scratch)
    if op == "gather":
        return (lambda: gather_from_image(img, pix), lambda: reference.gather_from_image(img, pix), gather_bytes,
                ref_scratch)
    if op == "scat mean f+b":
        grad = torch.randn_like(img)  # a dense gradient, as from a real loss

        def scatter_step(fn):
            f = feats.detach().requires_grad_()
            fn(f, pix, (H, W), reduce="mean").backward(grad)
            return f.grad
        return (lambda: scatter_step(scatter_to_image), lambda: scatter_step(reference.scatter_to_image),
                scatter_bytes + 2 * B * C * N * 4 + B * N * 8, 3 * ref_scratch)
    if op == "gather f+b":
        grad = torch.randn_like(feats)

        def gather_step(fn):
            i = img.detach().requires_grad_()
            fn(i, pix).backward(grad)
            return i.grad
        return (lambda: gather_step(gather_from_image), lambda: gather_step(reference.gather_from_image),
                gather_bytes + B * C * N * 4 + B * C * P * 4, 3 * ref_scratch)
    raise ValueError(op)


def run(device: str, quick: bool, out_dir):
    rows: list[Row] = []
    for name, B, N, H, W, C, src in CASES:
        if quick and name not in QUICK:
            continue
        inputs = make_inputs(B, N, H, W, C, src, device)
        placed = int((inputs[2] >= 0).sum())
        for op in OPS:
            ours, ref, bytes_moved, ref_scratch = op_fns(op, B, N, H, W, C, inputs)
            case = f"{name} {op}"
            shape = dict(B=B, N=N, H=H, W=W, C=C, op=op, placed_points=placed)
            for method, fn, scratch in (("pointfusion", ours, 0), ("reference", ref, ref_scratch)):
                row = Row(case=case, method=method, shape=shape,
                          floor_ms=floor_ms(device, bytes_moved, 0.0) if method == "pointfusion" else None)
                measure(row, fn, device, scratch)
                rows.append(row)
        del inputs
        free_cached(device)
    report(rows, "projection", device, out_dir, "projection / scatter / gather")


if __name__ == "__main__":
    op_main(__doc__, run)
