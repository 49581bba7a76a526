"""PointFusion model benchmark (issue 7, measure 2): inference latency, eager and compiled, training throughput and
peak memory, and a profile of which ops take the time. Prints tables, writes benchmarks/results/model_<dev>.json.

    python benchmarks/bench_model.py --device cuda [--quick] [--out DIR] [--suites latency,train,compile,profile]

Suites:
  latency  eval forward (``torch.no_grad``), 228x304 and 352x1216, N in {0, 32, 500, 5000}, batch 1 and 8,
           float32 and bf16 autocast, eager; on the CPU 228x304 with 0 and 500 points at batch 1, in NCHW and
           channels-last (the layout ``load_model`` gives there).
  train    forward + backward + Adam step, batch 32 (8 on the CPU) at 228x304 with 500 points: images/s, peak memory.
  compile  eval forward under ``torch.compile(fullgraph=True)``: mode "default" and "reduce-overhead" (CUDA graphs),
           228x304 with 500 points at batch 1 (the <= 5 ms target), float32 and bf16.
  profile  torch.profiler of the eager forward at 228x304, 500 points, batch 1: the top ops by self device time,
           with ours (pointfusion::*) marked.
The model is the default (width 1.0, 8.85M parameters) on CUDA, width 0.25 on the CPU.
"""
from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from common import Row, device_name, measure, print_table, write_json

from pointfusion.losses import multiscale_loss
from pointfusion.models import PointFusion, PointFusionConfig


def make_batch(B, H, W, N, device):
    """Random image, N points spread over the image at depths 1-5, NYU-like intrinsics, dense ground truth."""
    g = torch.Generator().manual_seed(0)
    f = 0.8 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]]).expand(B, 3, 3).contiguous()
    u, v = torch.rand(B, N, generator=g) * (W - 1), torch.rand(B, N, generator=g) * (H - 1)
    z = 1 + 4 * torch.rand(B, N, generator=g)
    pts = torch.stack([(u - K[:, 0, 2:3]) / f * z, (v - K[:, 1, 2:3]) / f * z, z], -1)
    rgb = torch.rand(B, 3, H, W, generator=g)
    gt = 1 + 4 * torch.rand(B, 1, H, W, generator=g)
    return rgb.to(device), pts.to(device), K.to(device), gt.to(device)


def amp_ctx(device, dtype):
    return torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16)


def dname(dtype):
    return str(dtype).split(".")[-1]


def _run(row, fn, device, min_time, batch):
    """measure() (median, peak memory, or the error in the note), plus images/s."""
    measure(row, fn, device, min_run_time=min_time)
    if row.median_ms:
        row.extra["images_per_s"] = batch / (row.median_ms * 1e-3)
    return row


def suite_latency(model, device, quick):
    sizes = [(228, 304), (352, 1216)]
    counts = [0, 32, 500, 5000]
    batches = [1, 8]
    if quick or device == "cpu":
        sizes, counts, batches = [(228, 304)], [0, 500], [1]
    # on the CPU both layouts: load_model makes the model channels-last there (oneDNN's faster layout)
    layouts = {"eager": torch.contiguous_format}
    if device == "cpu":
        layouts["eager channels-last"] = torch.channels_last
    rows = []
    model.eval()
    for H, W in sizes:
        for N in counts:
            for B in batches:
                rgb, pts, K, _ = make_batch(B, H, W, N, device)
                for dtype in (torch.float32, torch.bfloat16):
                    for mode, layout in layouts.items():
                        model.to(memory_format=layout)

                        def fwd():
                            with torch.no_grad(), amp_ctx(device, dtype):
                                return model(rgb, pts, K)["depth"]
                        row = Row(f"B{B} {H}x{W} N{N} {dname(dtype)}", mode,
                                  dict(B=B, H=H, W=W, N=N, dtype=dname(dtype)))
                        rows.append(_run(row, fwd, device, 0.3 if device == "cuda" else 3.0, B))  # CPU: noisier
    model.to(memory_format=torch.contiguous_format)
    return rows


def suite_train(model, device, quick):
    B = 32 if device == "cuda" else 8
    H, W, N = 228, 304, 500
    rgb, pts, K, gt = make_batch(B, H, W, N, device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-5)
    rows = []
    model.train()
    for dtype in (torch.float32, torch.bfloat16):
        def step():
            with amp_ctx(device, dtype):
                out = model(rgb, pts, K)
                H0, W0 = out["multiscale"][0].shape[-2:]  # the model's padded grid (bottom/right), as the Trainer
                loss = multiscale_loss(out["multiscale"], F.pad(gt, (0, W0 - W, 0, H0 - H)))
            loss.backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            return loss.detach()
        row = Row(f"B{B} {H}x{W} N{N} {dname(dtype)}", "train step", dict(B=B, H=H, W=W, N=N, dtype=dname(dtype)))
        rows.append(_run(row, step, device, 1.0 if not quick else 0.3, B))
    model.eval()
    return rows


def suite_compile(model, device, quick):
    # Two cold compiles (fp32, bf16); "reduce-overhead" reuses the same Inductor graphs from the FX graph cache.
    cases = [(1, torch.float32), (1, torch.bfloat16)]
    modes = ["default", "reduce-overhead"] if device == "cuda" else ["default"]
    if quick:
        cases, modes = cases[:1], modes[:1]
    H, W, N = 228, 304, 500
    rows = []
    model.eval()
    for mode in modes:
        for B, dtype in cases:
            torch._dynamo.reset()
            rgb, pts, K, _ = make_batch(B, H, W, N, device)
            compiled = torch.compile(model, fullgraph=True, mode=mode, dynamic=False)

            def fwd():
                with torch.no_grad(), amp_ctx(device, dtype):
                    return compiled(rgb, pts, K)["depth"].clone()  # clone: CUDA-graph outputs are overwritten
            row = Row(f"B{B} {H}x{W} N{N} {dname(dtype)}", f"compiled {mode}",
                      dict(B=B, H=H, W=W, N=N, dtype=dname(dtype), mode=mode))
            t0 = time.perf_counter()
            try:
                for _ in range(3):  # compile, then warm (CUDA graphs record on the second or third call)
                    fwd()
                row.extra["compile_s"] = round(time.perf_counter() - t0, 1)
            except Exception as err:  # noqa: BLE001 - report any compiler failure in the table
                row.note = f"compile failed: {type(err).__name__}: {str(err).splitlines()[0][:80]}"
                rows.append(row)
                continue
            rows.append(_run(row, fwd, device, 0.5, B))
    torch._dynamo.reset()
    return rows


def suite_profile(model, device, quick, top=12):
    from torch.profiler import ProfilerActivity, profile

    B, H, W, N = 1, 228, 304, 500
    rgb, pts, K, _ = make_batch(B, H, W, N, device)
    model.eval()
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device == "cuda" else [])
    with torch.no_grad():
        for _ in range(3):
            model(rgb, pts, K)
        with profile(activities=acts) as prof:
            for _ in range(10):
                model(rgb, pts, K)
            if device == "cuda":
                torch.cuda.synchronize()
    attr = "self_device_time_total" if device == "cuda" else "self_cpu_time_total"
    events = [e for e in prof.key_averages() if getattr(e, attr, 0) > 0]
    # device time is attributed to the kernels; keep aten::/pointfusion:: ops (CPU-side names) for the CPU
    events.sort(key=lambda e: getattr(e, attr), reverse=True)
    total = sum(getattr(e, attr) for e in events) or 1
    rows = []
    for rank, e in enumerate(events[:top], 1):
        ms = getattr(e, attr) / 1e3 / 10
        rows.append(Row(f"#{rank} {e.key[:30]}", "profile", dict(B=B, H=H, W=W, N=N),
                        median_ms=ms, note=f"{100 * getattr(e, attr) / total:.1f}% of device time"
                        + ("  <- ours" if "pointfusion" in e.key.lower() or "fka" in e.key.lower()
                           or "knn" in e.key.lower() else ""),
                        extra={"name": e.key, "calls_per_forward": e.count / 10}))
    return rows


SUITES = {"latency": suite_latency, "train": suite_train, "compile": suite_compile, "profile": suite_profile}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--suites", default="latency,train,compile,profile")
    ap.add_argument("--width", type=float, default=None, help="model width (default 1.0 on CUDA, 0.25 on the CPU)")
    args = ap.parse_args()
    device = args.device
    width = args.width if args.width is not None else (1.0 if device == "cuda" else 0.25)
    torch.manual_seed(0)
    model = PointFusion(PointFusionConfig(width=width)).to(device)
    n_params = sum(p.numel() for p in model.parameters())
    rows = []
    for name in args.suites.split(","):
        t0 = time.perf_counter()
        new = SUITES[name](model, device, args.quick)
        for r in new:
            r.shape.update(width=width, params=n_params, suite=name)
        rows += new
        print_table(new, f"PointFusion {name} (width {width}, {n_params:,} params) on {device} ({device_name(device)}, "
                         f"torch {torch.__version__}) [{time.perf_counter() - t0:.0f} s]")
        write_json("model", device, rows, args.out)  # after every suite: a timeout keeps what ran


if __name__ == "__main__":
    main()
