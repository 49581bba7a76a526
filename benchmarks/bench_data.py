"""Data pipeline benchmark: synthetic rendering frames/s, point samplers and augmentation, in one process.
Prints a table and writes benchmarks/results/data_<dev>.json.

    python benchmarks/bench_data.py --device cpu [--threads 2] [--size 228 304] [--batch 8] [--quick] [--out DIR]
"""
from __future__ import annotations

import argparse

import torch

from common import Row, median_ms, print_table, write_json

from pointfusion.data import Augmentation, SyntheticScenes, lidar_points, sfm_points, uniform_points


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--size", type=int, nargs=2, default=(228, 304), metavar=("H", "W"))
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--quick", action="store_true", help="indoor with shadows only, shorter timing")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    dev, B, size = args.device, args.batch, tuple(args.size)
    shape = {"B": B, "H": size[0], "W": size[1]}
    min_time = 1.0 if args.quick else 3.0
    rows = []
    configs = [("indoor", True)] if args.quick else [("indoor", True), ("indoor", False), ("outdoor", True),
                                                     ("outdoor", False)]
    seeds = iter(range(10 ** 6))
    for kind, shadows in configs:
        scenes = SyntheticScenes(kind, size, device=dev, shadows=shadows)
        ms = median_ms(lambda: scenes.render([next(seeds) for _ in range(B)]), dev, min_run_time=min_time)
        fps = B / (ms * 1e-3)
        rows.append(Row(f"render {kind}", "shadows" if shadows else "no shadows", shape, ms,
                        note=f"{fps:.1f} frames/s", extra={"frames_per_s": fps}))
    frame = SyntheticScenes("outdoor", size, device=dev).render(list(range(B)))
    rgb, d, K = frame["rgb"], frame["depth"], frame["intrinsics"]
    g = torch.Generator(device=dev).manual_seed(0)
    for name, fn in (("uniform_points n=500", lambda: uniform_points(d, K, 500, generator=g)),
                     ("sfm_points n=500", lambda: sfm_points(rgb, d, K, 500, generator=g)),
                     ("lidar_points 64 beams", lambda: lidar_points(d, K, beams=64, generator=g))):
        rows.append(Row(name, "batch", shape, median_ms(fn, dev, min_run_time=min_time / 3)))
    pts, lengths = uniform_points(d, K, 500, generator=g)
    sample = {"rgb": rgb, "depth": d, "intrinsics": K, "points": pts, "lengths": lengths}
    aug = Augmentation(drop_points=True)
    rows.append(Row("Augmentation (paper recipe)", "batch", shape,
                    median_ms(lambda: aug(sample, torch.Generator().manual_seed(0)), dev, min_run_time=min_time / 3)))
    print_table(rows, f"pointfusion.data on {dev} ({torch.get_num_threads()} threads)")
    write_json("data", dev, rows, args.out)


if __name__ == "__main__":
    main()
