"""Candidates side by side: the summary numbers the shipping decision uses, from benchmarks/results/<prefix><set>.json
(scripts/eval_candidate.sh's output; the shipped model's is ``small_cpu_s8b_``).

Per prefix: the mean over the four real RGB-D sets' cells of the model's RMSE against linear interpolation's
(all cells, and the 200-point cells), the cells below the fill, the synthetic split's mean against linear, and
per cell which prefix is lowest.

    python scripts/compare_candidates.py small_cpu_s8b_ small_cpu_s9a_ small_cpu_s9a192_
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
REAL = ("tum_fr1_rpy", "tum_fr2_desk", "nyulike", "realsense")
OTHER = ("synthetic", "kitti_val", "kitti_test")


def cells(prefix: str, name: str):
    """(pattern, count, model, linear, fill) RMSE per cell with a baseline answer, or [] without the file."""
    path = RESULTS / f"{prefix}{name}.json"
    if not path.is_file():
        return []
    r = json.loads(path.read_text())
    out = []
    for p in r["patterns"]:
        m = r["metrics"][p]
        for n in r["counts"]:
            lin = m["linear"][str(n)]["rmse"]
            if lin is not None:
                out.append((p, n, m["pointfusion"][str(n)]["rmse"], lin, m["fill"][str(n)]["rmse"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("prefixes", nargs="+")
    a = ap.parse_args()
    print("| prefix | real: mean vs linear | real @200 | real cells below fill | synthetic vs linear "
          "| KITTI vs linear |")
    print("|---|---|---|---|---|---|")
    for pre in a.prefixes:
        real = [c for s in REAL for c in cells(pre, s)]
        syn, kitti = cells(pre, "synthetic"), cells(pre, "kitti_val") + cells(pre, "kitti_test")

        def rel(cs):
            return 100 * sum(m / lin - 1 for _, _, m, lin, _ in cs) / max(len(cs), 1)

        at200 = [c for c in real if c[1] == 200]
        below = sum(m < f for _, _, m, _, f in real)
        print(f"| {pre} | {rel(real):+.1f}% | {rel(at200):+.1f}% | {below}/{len(real)} | {rel(syn):+.1f}% | "
              f"{rel(kitti):+.1f}% |")
    print("\nper set, model RMSE of each prefix in order:")
    for s in REAL + OTHER:
        per = [cells(pre, s) for pre in a.prefixes]
        if not all(per):
            continue
        wins = [0] * len(per)
        for i, cell in enumerate(per[0]):
            vals = [cs[i][2] for cs in per]
            wins[vals.index(min(vals))] += 1
            print(f"  {s:13s} {cell[0]:7s} {cell[1]:>5} " + "  ".join(f"{v:9.4f}" for v in vals)
                  + f"   fill {cell[4]:.4f} linear {cell[3]:.4f}")
        print(f"  {s}: lowest in " + ", ".join(f"{pre} {w}" for pre, w in zip(a.prefixes, wins)))


if __name__ == "__main__":
    main()
