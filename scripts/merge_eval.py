"""Merges ``pointfusion eval`` results of one data set (same frames, counts and patterns) into one report.

Each input is a ``results.json`` of ``pointfusion eval`` (a model with ``--no-baselines``, or ``--no-model`` for the
baselines); methods are renamed ``NAME=PATH`` so that several checkpoints sit side by side.

    python scripts/merge_eval.py --out runs/eval/tum default=runs/a/results.json baselines=runs/b/results.json
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from pointfusion.evaluate import write_report


def merge(named: list[tuple[str, dict]]) -> dict:
    """One results dict with every method of every input; a model's single method takes the input's name."""
    base = json.loads(json.dumps(named[0][1]))
    base["methods"], base["metrics"], base["seconds"] = [], {p: {} for p in base["patterns"]}, {}
    base["paired"] = None  # per-draw pairs are not in the inputs' summaries: a merge cannot pair them
    for name, r in named:
        if (r["frames"], r["counts"], r["patterns"]) != (base["frames"], base["counts"], base["patterns"]):
            raise SystemExit(f"merge_eval: {name} has other frames/counts/patterns than {named[0][0]}")
        rename = {m: (name if len(r["methods"]) == 1 and name != "baselines" else m) for m in r["methods"]}
        for m in r["methods"]:
            base["methods"].append(rename[m])
            base["seconds"][rename[m]] = r["seconds"][m]
            for p in r["patterns"]:
                base["metrics"][p][rename[m]] = r["metrics"][p][m]
    return base


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("inputs", nargs="+", metavar="NAME=RESULTS_JSON")
    ap.add_argument("--out", required=True)
    ap.add_argument("--title", default="Sparsity sweep")
    a = ap.parse_args()
    named = []
    for item in a.inputs:
        name, _, path = item.partition("=")
        named.append((name, json.loads(Path(path).read_text())))
    write_report(merge(named), a.out, title=a.title)


if __name__ == "__main__":
    main()
