#!/usr/bin/env bash
# Regenerates the quality tables of docs/results.md and the README from benchmarks/results/quality_*.json and
# runs/eval/*/results.md (the outputs of the `pointfusion eval` commands listed in docs/results.md).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
table=$("$PY" scripts/quality_summary.py)
export table
"$PY" - <<'PYEOF'
import os, re
from pathlib import Path
table = os.environ["table"]
for path in (Path("README.md"), Path("docs/results.md")):
    s = path.read_text()
    s = re.sub(r"<!-- quality -->.*?<!-- /quality -->", lambda m: f"<!-- quality -->\n{table}\n<!-- /quality -->", s,
               flags=re.S)
    path.write_text(s)
PYEOF
