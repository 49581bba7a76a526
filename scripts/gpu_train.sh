#!/usr/bin/env bash
# One GPU call for issue 7: the model benchmark (bench_model.py), then a time-boxed training run of the default
# model (configs/h100.toml), resuming from RESUME when given. Leaves at most 8 files in OUTDIR: the checkpoint's
# weight shards (each < 15 MiB) and run.tar.gz (logs, CSVs, index, config, benchmark JSON).
# Usage: scripts/gpu_train.sh OUTDIR TRAIN_MINUTES [RESUME_CHECKPOINT_DIR]   (env: SKIP_BENCH=1, BENCH_SUITES)
set -uo pipefail
OUT=${1:?usage: scripts/gpu_train.sh OUTDIR MINUTES [RESUME]}
MIN=${2:?minutes}
RESUME=${3:-}
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1
LOG=/tmp/gpu_train
rm -rf $LOG && mkdir -p $LOG
step() { echo "== $(date +%T) $*" | tee -a $LOG/steps.log; }

if ! "$PY" -c "import pointfusion, sys; sys.exit('cuda' not in pointfusion.info()['backends'])" 2> /dev/null; then
  step "build"
  "$PY" -m pip install --no-build-isolation --no-deps -e . > $LOG/build.log 2>&1 || { tail -30 $LOG/build.log; exit 1; }
fi
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a $LOG/steps.log

if [ -z "${SKIP_BENCH:-}" ]; then
  step "bench_model"
  timeout 330 "$PY" benchmarks/bench_model.py --device cuda --out $LOG --suites "${BENCH_SUITES:-latency,train,profile,compile}" \
    > $LOG/bench_model.log 2>&1 || echo "bench_model failed or timed out (partial JSON kept)" | tee -a $LOG/steps.log
  grep -v "^USDT" $LOG/bench_model.log | tail -70
fi

step "train $MIN min${RESUME:+ from $RESUME}"
"$PY" -m pointfusion train --config configs/h100.toml --output-dir $LOG/run --max-minutes "$MIN" \
  ${RESUME:+--resume "$RESUME"} > $LOG/train.log 2>&1 || echo "train exited with $?" | tee -a $LOG/steps.log
tail -25 $LOG/train.log
ck=$(ls -d $LOG/run/checkpoints/step_* 2> /dev/null | tail -1)
if [ -n "$ck" ]; then
  cp "$ck"/model*.pt "$OUT"/
  step "checkpoint $ck: $(ls "$ck" | tr '\n' ' ')"
fi
tar -czf "$OUT/run.tar.gz" -C $LOG --exclude='*.pt' .
ls -la "$OUT"
