"""kNN benchmark: pointfusion.ops.knn vs the pure-PyTorch reference, cdist+topk, and installed peers
(pykeops on CUDA, faiss-cpu on the CPU), in one process. Prints a table and writes benchmarks/results/knn_<dev>.json.

    python benchmarks/bench_knn.py --device cuda [--quick] [--out DIR]
"""
from __future__ import annotations

import importlib.util

import torch

from common import Row, floor_ms, free_cached, measure, op_main, report

from pointfusion import reference
from pointfusion.ops import knn

# (name, B, M, N, k, ragged, backward)
CASES = [
    ("B1 N2 k2", 1, 2, 2, 2, False, False),
    ("B32 N256 k16", 32, 256, 256, 16, False, False),
    ("B32 N2048 k8", 32, 2048, 2048, 8, False, False),
    ("B32 N2048 k16", 32, 2048, 2048, 16, False, False),
    ("B32 N2048 k32", 32, 2048, 2048, 32, False, False),
    ("B32 M512 N2048 k16", 32, 512, 2048, 16, False, False),
    ("B8 N8192 k16", 8, 8192, 8192, 16, False, False),
    ("B1 N20000 k16", 1, 20000, 20000, 16, False, False),
    ("ragged32 2..20000 k16", 32, 20000, 20000, 16, True, False),
    ("B32 N2048 k16 fwd+bwd", 32, 2048, 2048, 16, False, True),
]
QUICK = {"B1 N2 k2", "B32 N256 k16", "B32 N2048 k16", "B32 N2048 k16 fwd+bwd"}


def cdist_topk(q, p, k):
    """What most code does: a dense distance matrix (matmul mode) and topk. No lengths support."""
    d = torch.cdist(q, p) ** 2
    return torch.topk(d, min(k, p.shape[1]), dim=-1, largest=False)


def make_inputs(B, M, N, ragged, device):
    g = torch.Generator().manual_seed(0)
    if ragged:
        pts = torch.rand(B, N, 3, generator=g)
        lengths = torch.randint(2, N + 1, (B,), generator=g)
        lengths[0], lengths[1] = 2, N
        return pts.to(device), pts.to(device), lengths.to(device)
    q = torch.rand(B, M, 3, generator=g)
    p = q if M == N else torch.rand(B, N, 3, generator=g)
    return q.to(device), p.to(device), None


def run(device: str, quick: bool, out_dir):
    rows: list[Row] = []
    have_keops = device == "cuda" and importlib.util.find_spec("pykeops") is not None
    have_faiss = device == "cpu" and importlib.util.find_spec("faiss") is not None
    for name, B, M, N, k, ragged, backward in CASES:
        if quick and name not in QUICK:
            continue
        q, p, lengths = make_inputs(B, M, N, ragged, device)
        shape = dict(B=B, M=M, N=N, D=3, k=k, ragged=ragged, backward=backward)
        flops = B * M * N * 9.0 * (2 if backward else 1)
        bytes_moved = 4.0 * B * (M + N) * 3 + 12.0 * B * M * k
        flo = floor_ms(device, bytes_moved, flops)
        kw = dict(queries_lengths=lengths, points_lengths=lengths)

        def ours():
            if backward:
                qq = q.detach().requires_grad_()
                knn(qq, qq, k).dist.sum().backward()
                return qq.grad
            return knn(q, p, k, **kw)

        def ref():
            if backward:
                qq = q.detach().requires_grad_()
                d, _ = reference.knn(qq, qq, k)
                d.sum().backward()
                return qq.grad
            return reference.knn(q, p, k, **kw)

        def dense():
            if backward:
                qq = q.detach().requires_grad_()
                cdist_topk(qq, qq, k).values.sum().backward()
                return qq.grad
            return cdist_topk(q, p, k)

        methods = [("pointfusion", ours, 0.0, True)]
        methods.append(("reference", ref, 4.0 * B * M * N * 3 * (3 if backward else 1.5), True))
        methods.append(("cdist+topk", dense, 4.0 * B * M * N * (3 if backward else 1.5), not ragged))
        if have_keops and not backward:
            methods.append(("pykeops", lambda: keops_knn(q, p, k), 0.0, not ragged))
        if have_faiss and not backward:
            methods.append(("faiss-cpu", lambda: faiss_knn(q, p, k), 0.0, not ragged))
        for method, fn, scratch, applicable in methods:
            row = Row(case=name, method=method, shape=shape, floor_ms=flo if method == "pointfusion" else None)
            if not applicable:
                row.note = "no lengths support: n/a for ragged batches"
            else:
                measure(row, fn, device, scratch)
            rows.append(row)
        q = p = None  # free the case's inputs before the next one (the closures above are done with them)
        free_cached(device)
    report(rows, "knn", device, out_dir, "kNN")


def keops_knn(q, p, k):
    from pykeops.torch import LazyTensor

    X = LazyTensor(q[:, :, None, :])
    Y = LazyTensor(p[:, None, :, :])
    return ((X - Y) ** 2).sum(-1).Kmin_argKmin(k, dim=2)


def faiss_knn(q, p, k):
    import faiss

    out = []
    for b in range(q.shape[0]):
        index = faiss.IndexFlatL2(q.shape[2])
        index.add(p[b].numpy())
        out.append(index.search(q[b].numpy(), k))
    return out


if __name__ == "__main__":
    op_main(__doc__, run)
