#!/usr/bin/env bash
# GPU check: on a CUDA machine with torch preinstalled and no internet, build pointfusion in place, run the
# CUDA tests, a compute-sanitizer subset and the benchmarks, and leave at most 8 files in OUTDIR:
#   build.log (build + pointfusion.info())  tests.log (CUDA tests + sanitizer)  bench.log
#   <name>_cuda.json, one per benchmarks/bench_<name>.py (knn, projection, fkaconv, model, data)
# Usage: scripts/gpu_check.sh OUTDIR   (env: PYTHON, TORCH_CUDA_ARCH_LIST (default 9.0), QUICK=1, BENCHES="knn ...",
#        TEST_TIMEOUT=s, BENCH_TIMEOUT=s, SANITIZER_TIMEOUT=s). Order: build, tests, benchmarks, sanitizer.
set -uo pipefail
OUT=${1:?usage: scripts/gpu_check.sh OUTDIR}
mkdir -p "$OUT"
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
export TORCH_CUDA_ARCH_LIST=${TORCH_CUDA_ARCH_LIST:-9.0}
export PYTHONUNBUFFERED=1
status=0
step() { echo "== $(date +%T) $*"; }

step "build (TORCH_CUDA_ARCH_LIST=$TORCH_CUDA_ARCH_LIST)"
{
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv
  "$PY" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.get_device_name(0))"
  cmake --version | head -1
  time "$PY" -m pip install --no-build-isolation --no-deps -v -e .
} > "$OUT/build.log" 2>&1 || { echo "BUILD FAILED"; tail -40 "$OUT/build.log"; exit 1; }
"$PY" -c "import json, pointfusion; print(json.dumps(pointfusion.info(), indent=1))" >> "$OUT/build.log" 2>&1 \
  || { echo "IMPORT FAILED"; tail -20 "$OUT/build.log"; exit 1; }
grep -A3 '"backends"' "$OUT/build.log"

step "CUDA tests"
export CUBLAS_WORKSPACE_CONFIG=${CUBLAS_WORKSPACE_CONFIG:-:4096:8}  # deterministic-algorithm tests (fkaconv GEMM)
timeout "${TEST_TIMEOUT:-900}" "$PY" -m pytest -q -m cuda tests -p no:cacheprovider --durations=15 > "$OUT/tests.log" 2>&1 || status=1
tail -5 "$OUT/tests.log"

step "benchmarks"
for name in ${BENCHES:-knn projection fkaconv model data}; do
  b=benchmarks/bench_$name.py
  echo "---- $b" >> "$OUT/bench.log"
  timeout "${BENCH_TIMEOUT:-110}" "$PY" "$b" --device cuda --out "$OUT" ${QUICK:+--quick} >> "$OUT/bench.log" 2>&1 || { status=1; echo "$b FAILED or timed out"; }
done
grep -v "^USDT" "$OUT/bench.log" | tail -60
step "compute-sanitizer"
if command -v compute-sanitizer > /dev/null; then
  for tool in memcheck racecheck; do
    echo "---- $tool" >> "$OUT/tests.log"
    PYTORCH_NO_CUDA_MEMORY_CACHING=1 timeout "${SANITIZER_TIMEOUT:-150}" compute-sanitizer --tool "$tool" --error-exitcode 3 \
      "$PY" scripts/sanitize_cases.py >> "$OUT/tests.log" 2>&1 || { status=1; echo "$tool: FAILED"; }
    tail -2 "$OUT/tests.log"
  done
else
  echo "compute-sanitizer not found: sanitizer subset not run" | tee -a "$OUT/tests.log"
fi

step "done, status $status"
exit $status
