"""The README's quality summary: RMSE in metres of the model / of linear interpolation of the same points (and the
model's difference in %) per evaluation set, from the ``pointfusion eval`` results copied to
benchmarks/results/<prefix><set>.json (default prefix ``quality_``, the 2026-12-13 sweep; the README's table is
``--prefix small_cpu_s8b_``, the shipped checkpoint's).

    python scripts/quality_summary.py [--prefix quality_] [--counts 2,32,200,500] [--model default] [--against linear]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
NAMES = {"synthetic": "synthetic test split (mixed, ~25% outdoor)", "tum_fr1_rpy": "TUM RGB-D fr1/rpy (real, Kinect)",
         "tum_fr2_desk": "TUM RGB-D fr2/desk", "synthetic_uniform": "synthetic test split (mixed, ~25% outdoor)",
         "synthetic_patterns": "synthetic test split (mixed)",
         "synthetic_indoor": "synthetic test, indoor",
         "synthetic_outdoor": "synthetic test, outdoor", "tum": "TUM RGB-D (fr2 desk)",
         "nyulike": "NYU-like posed sequence", "realsense": "RealSense", "kitti_val": "KITTI 000134 (val)",
         "kitti_test": "KITTI 000002 (test)"}
ORDER = list(NAMES)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default="quality_", help="file name prefix under benchmarks/results/")
    ap.add_argument("--counts", default="2,32,200,500")
    ap.add_argument("--model", default="pointfusion", help="the model's method name in the results")
    ap.add_argument("--against", default="linear", help="the baseline to compare with")
    args = ap.parse_args()
    counts = args.counts.split(",")
    print("| set | frames | pattern | " + " | ".join(f"{c} points" for c in counts) + " |")
    print("|---|---|---|" + "---|" * len(counts))
    n = len(args.prefix)
    paths = sorted(RESULTS.glob(f"{args.prefix}*.json"),
                   key=lambda p: ORDER.index(p.stem[n:]) if p.stem[n:] in ORDER else len(ORDER))
    for path in paths:
        r = json.loads(path.read_text())
        scale = 1e-3 if r["units"] == "mm" else 1.0  # KITTI protocol reports mm: show metres everywhere
        for pattern, by_method in r["metrics"].items():
            cells = []
            for c in counts:
                model, lin = by_method.get(args.model, {}).get(c), by_method.get(args.against, {}).get(c)
                if not model or not lin or model["rmse"] is None or lin["rmse"] is None:
                    cells.append("")
                    continue
                diff = 100 * (model["rmse"] / lin["rmse"] - 1)
                cells.append(f"{model['rmse'] * scale:.2f} / {lin['rmse'] * scale:.2f} ({diff:+.0f}%)")
            name = NAMES.get(path.stem[n:], path.stem[n:])
            frames = f"{r['frames']} x {r['draws']} draws" if r.get("draws", 1) > 1 else r["frames"]
            print(f"| {name} | {frames} | {pattern} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
