#!/usr/bin/env bash
# The GPU call after the ablation (issue 12): continue the default model from RESUME (a checkpoint folder: on a
# machine still warm from scripts/gpu_ablation.sh, /tmp/abl/<winner>/checkpoints/step_*, with Adam's state), train
# the small model from scratch beside it, then evaluate both on every carried real set and the synthetic test split
# (baselines included), and time the default model (bench_model.py latency). Back: the default model's float32
# shards and logs.tar.gz (the small checkpoint, eval results, logs).
# Two phases, one 10-minute call each: PHASE=train (default) continues and trains, returning the default model's
# float32 shards; PHASE=eval evaluates, checks and times them (the machine still warm), returning logs.
# Usage: [PHASE=eval] scripts/gpu_final.sh OUTDIR MINUTES RESUME HORIZON_SAMPLES SCHEDULE_START   (env DATA)
set -uo pipefail
OUT=${1:?usage}; MIN=${2:?minutes}; RESUME=${3:?resume checkpoint}; HOR=${4:?horizon}; START=${5:?schedule start}
L=/tmp/final
# shellcheck source=scripts/gpu_common.sh
. "$(dirname "$0")/gpu_common.sh"  # cd to the root; PY, PHASE, step, ensure_cuda_build, train_small
S=${DATA:-.gpu_data}
ensure_cuda_build
if [ "$PHASE" = train ]; then
step "train: default from $RESUME, small from scratch, $MIN min"
"$PY" -m pointfusion train --output-dir $L/default --resume "$RESUME" --max-minutes "$MIN" \
  --set optim.horizon_samples="$HOR" --set optim.schedule_start="$START" > $L/default.train.log 2>&1 &
train_small "$MIN" "$HOR"
wait
for n in default small; do echo "-- $n"; tail -3 $L/$n.train.log; done
ck=$(ls -d $L/default/checkpoints/step_* 2> /dev/null | tail -1)
[ -n "$ck" ] && cp "$ck"/model*.pt "$OUT"/
tar -czf "$OUT/final_train_logs.tar.gz" -C $L --exclude='default/checkpoints/*/model-*.pt' --exclude='*/optimizer*' \
  --exclude='*/master*' .
ls -la "$OUT"
exit 0
fi

step "eval (every set in parallel; baselines once per set)"
# shellcheck source=scripts/eval_sets.sh
. "$(dirname "$0")/eval_sets.sh"  # SETS[name]: the data flags of each set
export OMP_NUM_THREADS=2
set -f  # the globs above are for pointfusion eval, not for the shell
for set in "${!SETS[@]}"; do
  case $set in kitti*) P="--patterns scan --counts 32,200,500,1000,5000" ;; *) P="--patterns uniform,sfm --counts 0,2,32,200,500,1000,2000" ;; esac
  # shellcheck disable=SC2086
  ( "$PY" -m pointfusion eval --no-model ${SETS[$set]} $P --out $L/eval/$set/baselines > $L/eval_${set}_b.log 2>&1 ) &
  for n in default small; do
    # shellcheck disable=SC2086
    ( "$PY" -m pointfusion eval --checkpoint $L/$n --no-baselines --device cuda ${SETS[$set]} $P \
        --out $L/eval/$set/$n > $L/eval_${set}_$n.log 2>&1 ) &
  done
done
wait
set +f
for set in "${!SETS[@]}"; do
  "$PY" scripts/merge_eval.py --out $L/eval/$set "default=$L/eval/$set/default/results.json" \
    "small=$L/eval/$set/small/results.json" "baselines=$L/eval/$set/baselines/results.json" \
    && grep -A10 "RMSE" $L/eval/$set/results.md | head -24 || tail -3 $L/eval_${set}_*.log
done
step "behaviour checks (stability, outliers, confidence, range)"
for n in default small; do
  "$PY" scripts/model_checks.py --checkpoint $L/$n --data rgbd:$S/tum_fr1_rpy --depth-scale 5000 --samples 12 \
    --points 200 --out $L/checks_tum_$n.json > $L/checks_tum_$n.log 2>&1 &
  "$PY" scripts/model_checks.py --checkpoint $L/$n --data synthetic --samples 12 --points 200 \
    --out $L/checks_syn_$n.json > $L/checks_syn_$n.log 2>&1 &
done
wait
tail -n 30 $L/checks_tum_default.log
step "bench_model latency"
timeout 120 "$PY" benchmarks/bench_model.py --device cuda --out $L --suites latency > $L/bench_model.log 2>&1 || echo "bench_model failed"
tail -15 $L/bench_model.log
tar -czf "$OUT/final_eval_logs.tar.gz" -C $L --exclude='*.pt' .
ls -la "$OUT"
