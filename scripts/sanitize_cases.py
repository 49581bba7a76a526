"""Small CUDA cases that exercise every kernel path of the ops, for compute-sanitizer (memcheck, racecheck).

Run by scripts/gpu_check.sh as `compute-sanitizer --tool memcheck python scripts/sanitize_cases.py`. Each case
is also compared with the CPU kernel, so a wrong result fails here too. Exits non-zero on any mismatch.
"""
from __future__ import annotations

import sys

import torch

import pointfusion
from pointfusion.ops import knn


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


def main() -> int:
    failures = 0
    for name, (q, p, k, ql, pl) in knn_cases():
        cpu = knn(q, p, k, queries_lengths=ql, points_lengths=pl)
        gpu = knn(q.cuda(), p.cuda(), k, queries_lengths=ql.cuda(), points_lengths=pl.cuda())
        torch.cuda.synchronize()
        ok = torch.equal(gpu.idx.cpu(), cpu.idx) and torch.allclose(gpu.dist.cpu(), cpu.dist, equal_nan=True)
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
        failures += not ok
    qq = torch.rand(2, 300, 3, device="cuda", requires_grad=True)
    knn(qq, qq, 16).dist.sum().backward()
    torch.cuda.synchronize()
    print(f"ok   knn backward, info: {pointfusion.info()['backends']}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
