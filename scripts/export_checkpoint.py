"""Writes a compact, shippable copy of a training checkpoint: the model weights only (no optimizer or training
state), cast to bf16 (default) and sharded under a size limit, with the SHA-256 index and the training config.

    python scripts/export_checkpoint.py RUN_OR_CHECKPOINT pointfusion/weights/pointfusion [--dtype bfloat16]
        [--shard-mib 15]

The copy loads with ``pointfusion.load_model(DST)`` (weights upcast to float32); the script prints the largest
difference between the float32 and the exported model's depth on one synthetic frame, so the cost of the cast
is on record.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import torch

import pointfusion
from pointfusion import checkpoint as ckpt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--dtype", default="bfloat16", choices=["float32", "bfloat16", "float16"])
    ap.add_argument("--shard-mib", type=float, default=15.0)
    args = ap.parse_args()
    src = ckpt.resolve_checkpoint(args.src)
    weights, index = ckpt.load_tensors(src, "model")
    dst = Path(args.dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    try:
        meta = dict(index.get("metadata", {}), exported_from=str(src), exported_dtype=args.dtype)
        ckpt.save_tensors(tmp, "model", weights, max_shard_bytes=int(args.shard_mib * 2**20),
                          dtype=ckpt.dtype_from_name(args.dtype, "--dtype"), metadata=meta)
        shutil.copy2(src / "config.json", tmp / "config.json")
        if dst.exists():
            shutil.rmtree(dst)
        tmp.chmod(0o755)  # mkdtemp makes it private
        tmp.rename(dst)  # the finished directory appears in one step
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    full = pointfusion.load_model(src, device="cpu")
    small = pointfusion.load_model(dst, device="cpu")
    from pointfusion.data import SyntheticScenes, uniform_points

    frame = SyntheticScenes("indoor", (228, 304)).render([10 ** 6 + 7])
    pts, lengths = uniform_points(frame["depth"], frame["intrinsics"], 200, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a = full(frame["rgb"], pts, frame["intrinsics"], lengths=lengths)["depth"]
        b = small(frame["rgb"], pts, frame["intrinsics"], lengths=lengths)["depth"]
    rel = ((a - b).abs() / a).max().item()
    files = sorted(p.name for p in dst.iterdir())
    print(json.dumps({"dst": str(dst), "files": files, "bytes": sum(p.stat().st_size for p in dst.iterdir()),
                      "max_relative_depth_difference_vs_float32": rel}, indent=1))


if __name__ == "__main__":
    main()
