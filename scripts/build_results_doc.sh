#!/usr/bin/env bash
# Regenerates the quality tables of docs/results.md and the README from benchmarks/results/quality_*.json and
# runs/eval/*/results.md (the outputs of the `pointfusion eval` commands listed in docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
# the README shows the shipped checkpoint (benchmarks/results/small_cpu_s11d_*.json, the many-draw protocol);
# docs/results.md's quality section keeps the 2026-12-13 sweep it describes (quality_*.json)
readme=$("$PY" scripts/quality_summary.py --prefix small_cpu_s11d_ --counts 2,32,200,500,2000)
results=$("$PY" scripts/quality_summary.py)
export readme results
"$PY" - <<'PYEOF'
import os, re
from pathlib import Path
for path, table in ((Path("README.md"), os.environ["readme"]), (Path("docs/results.md"), os.environ["results"])):
    s = path.read_text()
    s = re.sub(r"<!-- quality -->.*?<!-- /quality -->", lambda m: f"<!-- quality -->\n{table}\n<!-- /quality -->", s,
               flags=re.S)
    path.write_text(s)
PYEOF
