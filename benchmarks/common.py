"""Benchmark helpers: timing, peak memory, floors, device facts, table and JSON output, the op benchmarks' command
line (docs/conventions.md#benchmarks).

Every benchmark runs our op, its reference and any installed peer side by side in one process, so the ratios
in one run are what counts; absolute GPU times are quoted with the card they came from.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch
import torch.utils.benchmark as tb

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "tests"))  # shared input generators (tests/samples.py)


@dataclass
class Row:
    case: str
    method: str
    shape: dict
    median_ms: Optional[float] = None
    peak_mem_mb: Optional[float] = None
    floor_ms: Optional[float] = None
    note: str = ""
    extra: dict = field(default_factory=dict)


def device_facts(device: str) -> dict:
    facts = {"device": device, "torch": torch.__version__, "cuda": torch.version.cuda,
             "python": platform.python_version(),
             "cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads()}
    if device == "cuda":
        p = torch.cuda.get_device_properties(0)
        facts.update(gpu=p.name, sms=p.multi_processor_count, gpu_mem_gb=round(p.total_memory / 2**30, 1))
    try:
        facts["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                         text=True).stdout.strip()
    except OSError:
        facts["commit"] = None
    try:
        import pointfusion

        facts["pointfusion"] = {k: pointfusion.info()[k] for k in ("version", "backends", "cuda_architectures")}
    except Exception as err:  # noqa: BLE001 - report, do not hide
        facts["pointfusion"] = f"unavailable: {err}"
    return facts


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def median_ms(fn: Callable[[], object], device: str, min_run_time: float = 0.3) -> float:
    """Median wall time of fn() in ms; torch.utils.benchmark synchronises CUDA and warms up."""
    fn()
    sync(device)
    t = tb.Timer(stmt="fn()", globals={"fn": fn}, num_threads=torch.get_num_threads())
    return t.blocked_autorange(min_run_time=min_run_time).median * 1e3


def peak_mem_mb(fn: Callable[[], object], device: str) -> Optional[float]:
    """Peak memory allocated while running fn() once, above what was allocated before, in MiB.

    CUDA: the caching allocator's peak statistic. CPU: the process's peak resident memory (torch's CPU allocator
    keeps no peak counter).
    """
    if device == "cuda":
        sync(device)
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        out = fn()
        sync(device)
        del out
        return (torch.cuda.max_memory_allocated() - base) / 2**20
    return _cpu_peak_rss_mb(fn)


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def _cpu_peak_rss_mb(fn) -> Optional[float]:
    """Peak resident memory above the starting point while fn() runs (Linux: reset the high-water mark through
    /proc/self/clear_refs, then read VmHWM). Large tensors are mmap-backed, so they show up in RSS."""
    try:
        gc.collect()
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        base = _status_kb("VmRSS")
        out = fn()
        del out
        return max(0, _status_kb("VmHWM") - base) / 1024
    except (OSError, KeyError):
        return None


_CEILINGS: dict = {}


def ceilings(device: str) -> dict:
    """Measured ceilings of this device: copy bandwidth (bytes read + written per s), an empty op's time (launch
    floor), and the FP32 non-tensor-core rate (datasheet formula on CUDA: SMs x 128 lanes x 2 x clock)."""
    if device in _CEILINGS:
        return _CEILINGS[device]
    n = (1 << 28) if device == "cuda" else (1 << 25)
    a = torch.empty(n, dtype=torch.float32, device=device).uniform_()
    b = torch.empty_like(a)
    copy_ms = median_ms(lambda: b.copy_(a), device)
    tiny = torch.zeros(1, device=device)
    launch_ms = median_ms(lambda: tiny.add_(1), device)
    out = {"bandwidth_gbs": 2 * a.numel() * 4 / (copy_ms * 1e-3) / 1e9, "launch_ms": launch_ms}
    if device == "cuda":
        p = torch.cuda.get_device_properties(0)
        clock_ghz = 1.98 if "H100" in p.name or "H200" in p.name else 1.5
        out["fp32_tflops"] = p.multi_processor_count * 128 * 2 * clock_ghz / 1e3
    else:
        m = torch.rand(1024, 1024)
        out["fp32_tflops"] = 2 * 1024**3 / (median_ms(lambda: m @ m, device) * 1e-3) / 1e12
    _CEILINGS[device] = out
    return out


def floor_ms(device: str, bytes_moved: float, flops: float) -> float:
    c = ceilings(device)
    return max(bytes_moved / (c["bandwidth_gbs"] * 1e9) * 1e3, flops / (c["fp32_tflops"] * 1e12) * 1e3, c["launch_ms"])


def fits(device: str, bytes_needed: float, cpu_limit_gb: float = 4.0) -> bool:
    """Whether a method that needs bytes_needed of scratch should run (else it is reported as skipped)."""
    if device == "cuda":
        free, _ = torch.cuda.mem_get_info()
        return bytes_needed < 0.6 * free
    return bytes_needed < cpu_limit_gb * 2**30


def measure(row: Row, fn: Callable[[], object], device: str, scratch_bytes: float = 0.0,
            min_run_time: float = 0.3) -> Row:
    """Fills row.median_ms and row.peak_mem_mb by running fn, or says in row.note why it did not run (too much
    scratch memory for this device, or an error such as out-of-memory)."""
    if not fits(device, scratch_bytes):
        row.note = f"skipped: needs ~{scratch_bytes / 2**30:.1f} GiB of scratch"
        return row
    try:
        row.median_ms = median_ms(fn, device, min_run_time=min_run_time)
        row.peak_mem_mb = peak_mem_mb(fn, device)
    except RuntimeError as err:  # e.g. out of memory: report it
        row.note = f"failed: {str(err).splitlines()[0][:80]}"
        if device == "cuda":
            torch.cuda.empty_cache()
    return row


def print_table(rows: list[Row], title: str) -> None:
    print(f"\n{title}")
    hdr = f"{'case':<34} {'method':<14} {'median ms':>10} {'vs ours':>8} {'peak MiB':>9} {'floor ms':>9}  note"
    print(hdr)
    print("-" * len(hdr))
    ours = {r.case: r.median_ms for r in rows if r.method == "pointfusion" and r.median_ms}
    for r in rows:
        ratio = (f"{r.median_ms / ours[r.case]:.1f}x" if r.median_ms and r.case in ours else "")
        med = f"{r.median_ms:.4f}" if r.median_ms is not None else "-"
        mem = f"{r.peak_mem_mb:.1f}" if r.peak_mem_mb is not None else "-"
        flo = f"{r.floor_ms:.4f}" if r.floor_ms is not None else ""
        print(f"{r.case:<34} {r.method:<14} {med:>10} {ratio:>8} {mem:>9} {flo:>9}  {r.note}")


def write_json(name: str, device: str, rows: list[Row], out_dir: Optional[str] = None) -> Path:
    out = Path(out_dir) if out_dir else RESULTS
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}_{device}.json"
    payload = {"benchmark": name, "facts": device_facts(device), "ceilings": ceilings(device),
               "rows": [asdict(r) for r in rows]}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    os.replace(tmp, path)  # atomic
    print(f"\nwrote {path}")
    return path


def scales(H: int, W: int, n: int = 5) -> list[tuple[int, int]]:
    """The model's n image scales from H x W: each the stride-2 (ceil) downsampling of the one before."""
    out = [(H, W)]
    for _ in range(n - 1):
        H, W = math.ceil(H / 2), math.ceil(W / 2)
        out.append((H, W))
    return out


def device_name(device: str) -> str:
    """The GPU's name on CUDA, else "CPU" (for table titles)."""
    return torch.cuda.get_device_name(0) if device == "cuda" else "CPU"


def free_cached(device: str) -> None:
    """Hands cached CUDA memory back between cases (nothing on the CPU), so that one case's tensors do not count
    against the next one's memory check."""
    if device == "cuda":
        torch.cuda.empty_cache()


def report(rows: list[Row], name: str, device: str, out_dir: Optional[str], what: str, note: str = "") -> Path:
    """print_table under the op benchmarks' title (what, device, GPU name, threads, torch), then write_json."""
    print_table(rows, f"{what} on {device} ({device_name(device)}, {torch.get_num_threads()} threads, "
                      f"torch {torch.__version__}){note}")
    return write_json(name, device, rows, out_dir)


def op_parser(doc: str, quick_help: str = "a few shapes only") -> argparse.ArgumentParser:
    """The op benchmarks' flags: --device (default cuda when available), --quick, --out; add more before parsing."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--out", default=None, help="output folder for the JSON (default benchmarks/results)")
    return ap


def load_ops() -> None:
    """Loads pointfusion's compiled ops before any timing (an import error shows here, not inside a timed call)."""
    import pointfusion

    _ = pointfusion.info()


def op_main(doc: str, run: Callable[[str, bool, Optional[str]], object], argv: Optional[Sequence[str]] = None) -> None:
    """An op benchmark's entry point: parse op_parser's flags, load the ops, run(device, quick, out_dir)."""
    args = op_parser(doc).parse_args(argv)
    load_ops()
    run(args.device, args.quick, args.out)
