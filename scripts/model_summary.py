"""Prints the PointFusion architecture table for docs/architecture.md: per block, its resolution (for a given
input size), channels and parameter count.

    python scripts/model_summary.py [--height 228 --width 304] [--width-mult 1.0]
"""
from __future__ import annotations

import argparse

from pointfusion.models import PointFusion, PointFusionConfig


def count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--height", type=int, default=228)
    ap.add_argument("--width", type=int, default=304)
    ap.add_argument("--width-mult", type=float, default=1.0)
    args = ap.parse_args()
    model = PointFusion(PointFusionConfig(width=args.width_mult))
    cfg = model.config
    st = model.stride
    Hp, Wp = -(-args.height // st) * st, -(-args.width // st) * st
    chans, pchans = cfg.scaled(cfg.channels), cfg.scaled(cfg.point_channels)
    print(f"input {args.height}x{args.width} (padded to {Hp}x{Wp}), width x{cfg.width}")
    print("| block | resolution | channels | parameters |\n|---|---|---|---|")
    print(f"| stem (sparse + RGBD convs) | {Hp}x{Wp} | {model.stem_sparse[-1][0].out_channels * 2} | "
          f"{count(model.stem_sparse) + count(model.stem_rgbd):,} |")
    for s, layer in enumerate(model.pyramid):
        print(f"| pyramid {s} | {Hp >> s}x{Wp >> s} | {chans[s]} | {count(layer):,} |")
    for s in reversed(range(cfg.num_fusion_nets)):
        net = model.nets[s]
        parts = {"encoder 2D": count(net.inp) + count(net.branch_full) + count(net.branch_half) + count(net.fuse),
                 "encoder 3D (2x FKAConv)": count(net.points) if net.points is not None else 0,
                 "confidence": count(net.confidence) if net.confidence is not None else 0,
                 "decoder + refinement": count(net.decoder) + count(net.depth0) + count(net.refine)}
        if s < cfg.num_fusion_nets - 1:
            parts["skip projection"] = count(model.feat_proj[s])
        for name, n in parts.items():
            extra = f" ({chans[s]}->{pchans[s]}->{chans[s]})" if "3D" in name else ""
            print(f"| Fusion-Net {s + 1} {name}{extra} | {Hp >> s}x{Wp >> s} | {chans[s]} | {n:,} |")
    total = count(model)
    n3d = sum(count(n.points) for n in model.nets if n.points is not None)
    print(f"| **total** | | | **{total:,}** ({n3d:,} in the 3D branches, {total - n3d:,} without) |")


if __name__ == "__main__":
    main()
