#!/usr/bin/env bash
# The shortest useful GPU call (~4 min): build, the densify and model CUDA tests, the densify benchmark.
# Usage (from a .gpu_src export, carry [".gpu_src"]): cd .gpu_src && bash scripts/gpu_verify.sh $OUT
OUT=$1; L=/tmp/v; mkdir -p $L; export PYTHONUNBUFFERED=1
s() { echo "== $(date +%T) $*" | tee -a $L/steps.log; }
s build; pip install --no-build-isolation --no-deps -e . > $L/build.log 2>&1 || tail -30 $L/build.log
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a $L/steps.log
# env TESTS: the CUDA test files (default: densify and the model, never run on a GPU before session 6)
s tests; timeout ${TEST_TIMEOUT:-100} python -m pytest -q -m cuda ${TESTS:-tests/test_densify.py tests/test_model.py} \
  > $L/tests.log 2>&1; tail -25 $L/tests.log
s bench; timeout 50 python benchmarks/bench_densify.py --device cuda --out $L > $L/bench.log 2>&1; tail -20 $L/bench.log
s done; tar -czf $OUT/verify_logs.tar.gz -C $L .; ls -la $OUT
