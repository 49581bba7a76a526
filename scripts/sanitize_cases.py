"""Small CUDA cases that exercise every kernel path of the ops, for compute-sanitizer (memcheck, racecheck).

Run by scripts/gpu_check.sh as `compute-sanitizer --tool memcheck python scripts/sanitize_cases.py`. Each case
is also compared with the CPU kernel, so a wrong result fails here too. Exits non-zero on any mismatch.
"""
from __future__ import annotations

import sys

import torch

import pointfusion
from pointfusion.ops import knn
from pointfusion.ops import gather_from_image, project_points, scatter_to_image, sparse_depth


def knn_cases():
    g = torch.Generator().manual_seed(0)
    for B, M, N, D, k in [(2, 130, 300, 3, 1), (2, 70, 260, 3, 8), (3, 129, 257, 3, 16), (1, 40, 300, 3, 32),
                          (1, 33, 150, 3, 64), (1, 20, 100, 3, 100), (2, 50, 90, 5, 12), (1, 200, 3000, 3, 16),
                          (2, 0, 10, 3, 4), (2, 10, 0, 3, 4)]:
        q = torch.rand(B, M, D, generator=g)
        p = torch.rand(B, N, D, generator=g)
        if N > 5:
            p[0, 3, 0] = float("nan")
        ql = torch.randint(0, M + 1, (B,), generator=g)
        pl = torch.randint(0, N + 1, (B,), generator=g)
        yield f"knn B{B} M{M} N{N} D{D} k{k}", (q, p, k, ql, pl)


def projection_cases():
    """(name, fn) pairs: fn(device) runs one path of the projection / sparse-depth / scatter / gather kernels,
    forward and backward, and returns tensors to compare between the CPU and CUDA."""
    g = torch.Generator().manual_seed(1)
    for B, N, H, W in [(2, 500, 7, 9), (1, 3000, 4, 5), (3, 40, 16, 1), (2, 0, 3, 4), (0, 6, 3, 4)]:
        pts = torch.randn(B, N, 3, generator=g) * 2
        pts[..., 2] += 3
        if B > 0 and N > 3:
            pts[0, 1, 0] = float("nan")
            pts[0, 2, 2] = 0.0
        K = torch.tensor([[W * 0.6, 0.1, (W - 1) / 2], [0, H * 0.6, (H - 1) / 2], [0, 0, 1]]).expand(B, 3, 3)
        E = torch.eye(4)
        E[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
        L = torch.randint(0, N + 1, (B,), generator=g)
        feats = torch.randn(B, 10, N, generator=g)
        img = torch.randn(B, 10, H, W, generator=g)

        def proj(dev, pts=pts, K=K, E=E, L=L, H=H, W=W):
            out = project_points(pts.to(dev), K.to(dev), (H, W), lengths=L.to(dev), extrinsics=E.to(dev))
            res = list(out)
            for reduce in ("min", "mean"):
                res += list(sparse_depth(out.pix, out.depth, (H, W), reduce=reduce))
            return res

        def scatter(dev, pts=pts, K=K, feats=feats, img=img, H=H, W=W):
            pix = project_points(pts.to(dev), K.to(dev), (H, W)).pix
            res = []
            for dtype in (torch.float32, torch.bfloat16):
                for reduce in ("sum", "mean", "max"):
                    f = feats.to(dev, dtype).detach().requires_grad_()
                    out = scatter_to_image(f, pix, (H, W), reduce=reduce)
                    out.sum().backward()
                    res += [out.float(), f.grad.float()]
                for layout in (torch.contiguous_format, torch.channels_last):
                    i = img.to(dev, dtype).contiguous(memory_format=layout).detach().requires_grad_()
                    out = gather_from_image(i, pix)
                    (out * 2).sum().backward()
                    res += [out.float(), i.grad.float()]
            return res

        yield f"project+sparse_depth B{B} N{N} {H}x{W}", proj
        yield f"scatter+gather B{B} N{N} {H}x{W}", scatter
def fkaconv_cases():
    """(name, check) pairs over every fkaconv kernel path: K below/at/above the warp size (several entries per
    lane, fewer warps per block), Cin below and not a multiple of 32, rows without a valid neighbour, an index
    past N with validation off (must stay in bounds), float64; forward, backward and grad_x, compared with the CPU."""
    from pointfusion import reference
    from pointfusion.ops import fkaconv

    g = torch.Generator().manual_seed(0)
    for B, N, M, K, Cin, dtype in [(2, 40, 33, 16, 5, torch.float32), (1, 90, 70, 32, 40, torch.float32),
                                   (2, 60, 17, 70, 33, torch.float32), (1, 30, 9, 7, 64, torch.float64),
                                   (3, 20, 40, 1, 1, torch.float32)]:
        def check(B=B, N=N, M=M, K=K, Cin=Cin, dtype=dtype):
            x = torch.randn(B, Cin, N, generator=g, dtype=dtype)
            pos = torch.rand(B, 3, N, generator=g, dtype=dtype)
            support = torch.rand(B, 3, M, generator=g, dtype=dtype)
            idx = torch.randint(-1, N, (B, M, K), generator=g)
            idx[0, 0] = -1
            lengths = torch.randint(1, N + 1, (B,), generator=g)
            torch.manual_seed(0)
            layer = reference.LCPFKAConv(Cin, 4, 16, bias=True).to(dtype)
            outs = []
            for dev in ("cpu", "cuda"):
                module = layer.to(dev)
                leaves = [t.to(dev).requires_grad_() for t in (x, pos, support)]
                out, _ = fkaconv(*leaves, idx.to(dev), reference.lcp_weights(module), lengths=lengths.to(dev),
                                 training=True)
                trainable = [p for p in module.parameters() if p.requires_grad][:1]
                grads = torch.autograd.grad(out.square().sum(), leaves + trainable)
                outs.append([t.detach().cpu() for t in (out, *grads)])
            tol = 1e-9 if dtype == torch.float64 else 1e-3
            ok = all(torch.allclose(a, b, rtol=tol, atol=tol) for a, b in zip(*outs))
            bad = idx.clone()
            bad[-1, -1, -1] = N + 5  # out of range: treated as missing, never read
            with pointfusion.value_checks(False):
                out, _ = fkaconv(x.cuda(), pos.cuda(), support.cuda(), bad.cuda(), reference.lcp_weights(module))
            # the raw ops with the bad index: the kernels must not read past x
            c = dict(device="cuda", dtype=dtype)
            u, w = torch.randn(B, M, K, 3, **c), torch.rand(B, M, K, **c)
            fc1, fc2, fc3 = torch.randn(16, 3, **c), torch.randn(16, 32, **c), torch.randn(16, 32, **c)
            norm = torch.stack([torch.zeros(B, 16, **c), torch.ones(B, 16, **c), torch.zeros(B, 16, **c)], 1)
            xr = torch.randn(B, N, Cin, **c)
            args = (xr, u, w, bad.cuda(), fc1, norm, fc2, norm, fc3)
            feat = torch.ops.pointfusion.fkaconv_aggregate(*args)
            grads = torch.ops.pointfusion._fkaconv_aggregate_backward(torch.ones_like(feat), *args)
            torch.cuda.synchronize()
            return ok and bool(torch.isfinite(out).all()) and all(bool(torch.isfinite(t).all()) for t in grads)

        yield f"fkaconv B{B} N{N} M{M} K{K} Cin{Cin} {str(dtype)[6:]}", check


def densify_cases():
    """(name, check) pairs over the densify kernel paths: sectors 1/4/8, float32/64, ragged and out-of-range
    lengths (validation off: clamped), empty clouds, 1x1 and 1xW grids, many points per cell, points outside the
    image and non-finite; compared with the CPU kernel (the same points chosen: equal distances)."""
    from pointfusion.ops import densify_uv

    g = torch.Generator().manual_seed(2)
    for B, N, H, W, sectors, dtype in [(2, 300, 23, 31, 4, torch.float32), (1, 50, 1, 40, 8, torch.float32),
                                       (3, 9, 1, 1, 1, torch.float64), (2, 5000, 12, 17, 8, torch.float64),
                                       (2, 0, 4, 5, 4, torch.float32), (1, 40, 57, 76, 1, torch.float32)]:
        def check(B=B, N=N, H=H, W=W, sectors=sectors, dtype=dtype):
            uv = (torch.rand(B, N, 2, generator=g, dtype=dtype) * torch.tensor([W + 2.0, H + 2.0], dtype=dtype)
                  - 1.5)
            z = torch.rand(B, N, generator=g, dtype=dtype) + 0.5
            if N > 3:
                uv[0, 1, 0] = float("nan")
                z[0, 2] = -1.0
            L = torch.randint(0, N + 1, (B,), generator=g)
            cpu = densify_uv(uv, z, (H, W), lengths=L, sectors=sectors, power=1.5)
            gpu = densify_uv(uv.cuda(), z.cuda(), (H, W), lengths=L.cuda(), sectors=sectors, power=1.5)
            with pointfusion.value_checks(False):  # lengths past N and below 0: clamped by the kernel
                bad = torch.full((B,), N + 7, dtype=torch.int64)
                if B > 1:
                    bad[1] = -4
                clamped = densify_uv(uv.cuda(), z.cuda(), (H, W), lengths=bad.cuda(), sectors=sectors)
            want = densify_uv(uv, z, (H, W), lengths=bad.clamp(0, N), sectors=sectors)
            torch.cuda.synchronize()
            return (torch.equal(gpu.distance.cpu(), cpu.distance) and torch.equal(clamped.distance.cpu(), want.distance)
                    and torch.allclose(gpu.depth.cpu(), cpu.depth, rtol=1e-5, atol=1e-6))

        yield f"densify B{B} N{N} {H}x{W} sectors{sectors} {str(dtype)[6:]}", check


def main() -> int:
    failures = 0
    for name, (q, p, k, ql, pl) in knn_cases():
        cpu = knn(q, p, k, queries_lengths=ql, points_lengths=pl)
        gpu = knn(q.cuda(), p.cuda(), k, queries_lengths=ql.cuda(), points_lengths=pl.cuda())
        torch.cuda.synchronize()
        ok = torch.equal(gpu.idx.cpu(), cpu.idx) and torch.allclose(gpu.dist.cpu(), cpu.dist, equal_nan=True)
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
        failures += not ok
    for name, fn in projection_cases():
        cpu, gpu = fn("cpu"), fn("cuda")
        torch.cuda.synchronize()
        ok = all(torch.allclose(a, b.cpu(), rtol=1e-2, atol=1e-2, equal_nan=True) for a, b in zip(cpu, gpu))
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
        failures += not ok
    qq = torch.rand(2, 300, 3, device="cuda", requires_grad=True)
    knn(qq, qq, 16).dist.sum().backward()
    torch.cuda.synchronize()
    print(f"ok   knn backward, info: {pointfusion.info()['backends']}")
    for name, check in fkaconv_cases():
        ok = check()
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
        failures += not ok
    for name, check in densify_cases():
        ok = check()
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
        failures += not ok
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
