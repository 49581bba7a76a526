"""Quick CUDA check of pointfusion.ops.densify_uv on a GPU machine: CPU/CUDA parity on random clouds (ragged
lengths, invalid points, every sector count) and the time at 228x304 with 500 points, B=1 and B=32.
Exits non-zero when CUDA and CPU disagree."""
import sys
import time

import torch

from pointfusion import ops

torch.manual_seed(0)
bad = 0
for sectors in (1, 4, 8):
    for (B, N, H, W) in ((1, 1, 1, 1), (2, 37, 17, 23), (3, 500, 57, 76), (2, 5000, 114, 152), (1, 20000, 228, 304)):
        uv = torch.rand(B, N, 2) * torch.tensor([W + 2.0, H + 2.0]) - 1.0
        z = torch.rand(B, N) * 5 + 0.5
        if N > 3:
            z[0, :3] = torch.tensor([float("nan"), -1.0, 0.0])
        lengths = torch.randint(0, N + 1, (B,))
        a = ops.densify_uv(uv, z, (H, W), lengths=lengths, sectors=sectors)
        b = ops.densify_uv(uv.cuda(), z.cuda(), (H, W), lengths=lengths.cuda(), sectors=sectors)
        for name, x, y in (("depth", a.depth, b.depth.cpu()), ("distance", a.distance, b.distance.cpu())):
            fin = torch.isfinite(x)
            ok = torch.equal(fin, torch.isfinite(y)) and torch.allclose(x[fin], y[fin], rtol=1e-5, atol=1e-6)
            if not ok:
                bad += 1
                print(f"MISMATCH sectors={sectors} B={B} N={N} {H}x{W} {name}: max diff "
                      f"{(x[fin] - y[fin]).abs().max() if fin.any() else 'n/a'}")
print(f"parity: {'ok' if not bad else f'{bad} mismatches'}")
for B, N in ((1, 500), (32, 500), (32, 5000), (1, 100000)):
    uv = (torch.rand(B, N, 2) * torch.tensor([304.0, 228.0])).cuda()
    z = (torch.rand(B, N) + 1).cuda()
    for _ in range(3):
        ops.densify_uv(uv, z, (228, 304))
    torch.cuda.synchronize()
    ts = []
    for _ in range(20):
        t = time.perf_counter()
        ops.densify_uv(uv, z, (228, 304))
        torch.cuda.synchronize()
        ts.append(time.perf_counter() - t)
    print(f"densify_uv cuda B{B} N{N} 228x304: median {sorted(ts)[10] * 1e3:.3f} ms ({torch.cuda.get_device_name()})")
sys.exit(1 if bad else 0)
