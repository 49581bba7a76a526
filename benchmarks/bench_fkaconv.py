"""FKAConv benchmark: pointfusion.nn.FKAConv (fused kernels) vs the pure-PyTorch masked reference
(pointfusion.reference.fkaconv) and LightConvPoint's own formulation (gather + LCPFKAConv), forward (eval) and
forward+backward (training, radius update included), in one process. Neighbourhoods are precomputed (the kNN is
benchmarked in bench_knn.py). Prints a table and writes benchmarks/results/fkaconv_<dev>.json.

    python benchmarks/bench_fkaconv.py --device cuda [--quick] [--out DIR] [--threads T]
    python benchmarks/bench_fkaconv.py --device cuda --count-ops    # ops per call (host overhead), no timing

Floor per row (docs/fkaconv.md#parameters-and-flops): max(bytes / bandwidth, FLOPs / FP32 peak, launch), with the
forward FLOPs
B M [K (8 S^2 + 2 D S + 18 S + 15) + 2 S Cin (K + Cout)], forward+backward counted as 3x the forward, and the
bytes of the inputs read and the output written once (x, pos, idx, out; twice that with the backward).
"""
from __future__ import annotations

import copy

import torch

from common import Row, floor_ms, free_cached, load_ops, measure, op_parser, report, sync

import pointfusion
from pointfusion import reference
from pointfusion.nn import FKAConv

S, D = 16, 3
# (name, B, N, M, K, Cin, Cout)
CASES = [
    ("B32 N=M=512 K16 64->64", 32, 512, 512, 16, 64, 64),
    ("B32 N=M=2048 K16 32->64", 32, 2048, 2048, 16, 32, 64),
    ("B32 M128/N512 K16 256->256", 32, 512, 128, 16, 256, 256),
    ("B1 N=M=20000 K16 64->64", 1, 20000, 20000, 16, 64, 64),
    # FKAConv's ModelNet encoder (docs/fkaconv.md#the-fkaconv-networks), batch 16: the input layer and the first
    # ResnetBlock convolutions
    ("model cv0 B16 N=M=2048 1->64", 16, 2048, 2048, 16, 1, 64),
    ("model blk B16 M512/N2048 32->32", 16, 2048, 512, 16, 32, 32),
    ("model blk B16 M128/N512 64->64", 16, 512, 128, 16, 64, 64),
    # Point-Fusion's sparse guidance: a few hundred SfM points per image
    ("sparse B8 N=M=500 K16 32->32", 8, 500, 500, 16, 32, 32),
]
QUICK = {"B32 N=M=512 K16 64->64", "sparse B8 N=M=500 K16 32->32"}


def fwd_flops(B, M, K, Cin, Cout):
    return B * M * (K * (8 * S * S + 2 * D * S + 18 * S + 15) + 2 * S * Cin * (K + Cout))


def make_inputs(B, N, M, K, Cin, device):
    g = torch.Generator().manual_seed(0)
    pos = torch.rand(B, 3, N, generator=g)
    x = torch.randn(B, Cin, N, generator=g)
    support = pos[:, :, :M].contiguous()  # support points are input points, as in LightConvPoint
    pos, x, support = pos.to(device), x.to(device), support.to(device)
    idx = pointfusion.ops.knn(support.transpose(1, 2), pos.transpose(1, 2), K).idx
    return x, pos, support, idx


def run(device: str, quick: bool, out_dir):
    rows: list[Row] = []
    for name, B, N, M, K, Cin, Cout in CASES:
        if quick and name not in QUICK:
            continue
        x, pos, support, idx = make_inputs(B, N, M, K, Cin, device)
        torch.manual_seed(0)
        ours = FKAConv(Cin, Cout, S, neighbors=K).to(device)
        lcp = reference.LCPFKAConv(Cin, Cout, S).to(device)
        lcp.load_state_dict(ours.state_dict())
        # the reference keeps ~15 S + Cin + 3 D + 3 values per neighbour for its backward (docs/fkaconv.md#memory)
        ref_bytes = 4.0 * B * M * K * (15 * S + 2 * Cin + 3 * D + 3) + 4.0 * B * M * Cin * S
        for backward in (False, True):
            shape = dict(B=B, N=N, M=M, K=K, S=S, Cin=Cin, Cout=Cout, backward=backward)
            flops = fwd_flops(B, M, K, Cin, Cout) * (3 if backward else 1)
            bytes_moved = (4.0 * B * N * (Cin + 3) + 8.0 * B * M * K + 4.0 * B * M * Cout) * (2 if backward else 1)
            case = f"{name} {'fwd+bwd' if backward else 'fwd'}"

            def step(forward):
                def fn():
                    if not backward:
                        with torch.no_grad():
                            return forward(x)
                    xx = x.detach().requires_grad_()
                    forward(xx).square().mean().backward()
                    return xx.grad
                return fn

            mods = {"pointfusion": copy.deepcopy(ours), "lightconvpoint": copy.deepcopy(lcp),
                    "reference": copy.deepcopy(lcp)}
            for m in mods.values():
                m.train(backward)
            methods = [
                ("pointfusion", step(lambda xx: mods["pointfusion"](xx, pos, support, idx)), 0.0),
                ("reference", step(lambda xx: reference.fkaconv(
                    xx, pos, support, idx, reference.lcp_weights(mods["reference"]), training=backward)[0]),
                 ref_bytes * 1.5),
                ("lightconvpoint", step(lambda xx: mods["lightconvpoint"](
                    reference.lcp_gather(xx, idx), reference.lcp_gather(pos, idx), support)), ref_bytes),
            ]
            for method, fn, scratch in methods:
                row = Row(case=case, method=method, shape=shape, floor_ms=None)
                if method == "pointfusion":
                    row.floor_ms = floor_ms(device, bytes_moved, flops)
                    row.extra = {"gflop": flops / 1e9}
                measure(row, fn, device, scratch)
                rows.append(row)
        x = pos = support = idx = None  # free the case's inputs before the next one
        free_cached(device)
    report(rows, "fkaconv", device, out_dir, "FKAConv", note="; 'vs ours' = time / ours")


_VIEWS = {"aten::" + n for n in ("reshape", "view", "unsqueeze", "squeeze", "transpose", "t", "permute", "expand",
                                  "detach", "select", "slice", "as_strided", "alias", "resolve_conj", "resolve_neg",
                                  "_unsafe_view", "expand_as", "view_as", "unbind", "split", "narrow", "lift_fresh",
                                  "_reshape_alias", "flatten", "unflatten")}
_NO_KERNEL = _VIEWS | {"aten::" + n for n in ("empty", "empty_strided", "empty_like", "new_empty", "new_empty_strided",
                                               "resize_", "set_", "item", "_local_scalar_dense")}


def count_ops(device: str) -> None:
    """ATen/custom ops per call at B32 N=M=512 64->64 K16 (CPU profiler): top-level calls that compute (views and
    no-op casts left out; what the Python side dispatches) and leaf ops that compute (about the kernels a GPU
    launches), for an eval forward and a training forward+backward, with validation on and off."""
    from torch.profiler import ProfilerActivity, profile

    def ours(e):
        return e.name.startswith(("aten::", "pointfusion::"))

    def copies(e):
        return any(c.name in ("aten::copy_", "aten::clone") or copies(c) for c in e.cpu_children)

    def top_level(e):
        p = e.cpu_parent
        while p is not None:
            if ours(p):
                return False
            p = p.cpu_parent
        return True

    cuda = device == "cuda"
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])

    def counts(fn):
        fn()
        sync(device)
        with profile(activities=activities) as prof:  # no sync inside: every host wait counted is the call's
            fn()
        every = list(prof.events())
        evs = [e for e in every if ours(e)]
        no_op = _VIEWS | {"aten::to", "aten::contiguous"}
        top = [e for e in evs if top_level(e) and (e.name not in no_op or copies(e))]
        leaves = [e for e in evs if not e.cpu_children and e.name not in _NO_KERNEL]
        syncs = [e for e in evs if e.name == "aten::_local_scalar_dense"]
        out = f"{len(top)} / {len(leaves)} / {len(syncs)}"
        if cuda:  # the kernels launched, and the host waits (synchronize / memcpy calls)
            launches = [e for e in every if e.name in ("cudaLaunchKernel", "cudaLaunchKernelExC", "cuLaunchKernel",
                                                       "cuLaunchKernelEx")]
            waits = [e for e in every if "Synchronize" in e.name or e.name.startswith("cudaMemcpy")]
            out += f"; CUDA kernel launches {len(launches)}, sync/memcpy calls {len(waits)}"
        return out

    x, pos, support, idx = make_inputs(32, 512, 512, 16, 64, device)
    torch.manual_seed(0)
    conv = FKAConv(64, 64, S, neighbors=16).to(device)

    def fwd():
        conv.eval()
        with torch.no_grad():
            return conv(x, pos, support, idx)

    def fwd_bwd():
        conv.train()
        xx = x.detach().requires_grad_()
        conv(xx, pos, support, idx).sum().backward()

    print(f"FKAConv B32 N=M=512 64->64 K16 on {device}: ops per call (top-level computing / leaf computing / "
          f"item reads; CPU item reads are the C++ CPU kernels' own idx checks, not device syncs)")
    for validation in (True, False):
        with pointfusion.value_checks(validation):
            for name, fn in (("eval forward", fwd), ("train forward+backward", fwd_bwd)):
                print(f"  validation {'on ' if validation else 'off'} {name:24s} {counts(fn)}")


if __name__ == "__main__":
    ap = op_parser(__doc__, quick_help="two shapes only")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default torch's)")
    ap.add_argument("--count-ops", action="store_true", help="only count the ops one call runs (torch.profiler)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    load_ops()
    if args.count_ops:
        count_ops(args.device)
    else:
        run(args.device, args.quick, args.out)
