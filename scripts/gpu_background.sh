#!/usr/bin/env bash
# Training that outlives one 10-minute device call (issue 12; benchmarks/NOTES.md, session 17). The device keeps a
# process that started its own session (setsid) running between calls while the machine stays warm, and keeps /tmp;
# everything else of a call is gone when it returns. So: `start` copies the repository to /tmp/src, builds it there,
# measures the data pipeline and launches every run below under setsid; `watch` only waits (and copies carried real
# frames to /tmp/data); `finish` waits for the runs, evaluates each with scripts/eval_candidate.sh's many-draw
# protocol on the carried real frames and the synthetic set, and returns weights, logs and result JSONs in OUTDIR
# (at most 8 files of at most 16 MiB: the full-width run's shards, index and config, one tar per small run, one logs tar).
# Usage: scripts/gpu_background.sh start|watch|finish OUTDIR
#   env MIN (start: minutes each run trains, default 12), WATCH_S (watch: seconds, default 480), TESTS (start: CUDA
#   test files run beside the training, default tests/test_fkaconv_ops.py), EVAL_TIMEOUT (finish: seconds, 400)
set -uo pipefail
PHASE_ARG=${1:?usage: scripts/gpu_background.sh start|watch|finish OUTDIR}
OUT=${2:?outdir}
L=/tmp/abl
SRC=/tmp/src
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1
cd "$(dirname "$0")/.."
step() { echo "== $(date +%T) $*" | tee -a $L/steps.log; }
mkdir -p $L /tmp/data
# carried real frames (only the ignored paths a call carries exist on the device): keep them for `finish`
[ -d .gpu_data ] && cp -a .gpu_data/. /tmp/data/
progress() { for f in $L/*/train_log.csv; do [ -f "$f" ] && echo "$f: $(tail -1 "$f")"; done; }
pack_logs() { tar -czf "$OUT/logs.tar.gz" -C $L --exclude='*.pt' --exclude=checkpoints . ; ls -la "$OUT"; }

# The runs: name -> `pointfusion train` flags (each its own process on the one GPU, same minutes).
# refine: the full-width default going on from the last GPU run's export (checkpoints/README.md).
# small_native: the shipped small model's own recipe (its config.json: 144 x 192, no shadows, doorways, batch 8,
#   lr 4e-4 cosine), only more samples: does more of what made it help? small_shadows: the same with shadows.
declare -A RUNS
RUNS[refine]="--config configs/fill.toml --init-weights checkpoints/pointfusion --set seed=17 --set optim.horizon_samples=14000"
SMALL="--config pointfusion/weights/pointfusion-small/config.json --init-weights pointfusion/weights/pointfusion-small \
  --set data.render_device=train --set data.num_workers=0 --set optim.lr=3e-4 --set optim.horizon_samples=20000 \
  --set validate=false --set progress=false --set tensorboard=false --set checkpoint.keep_last=1 \
  --set checkpoint.training_state=false"
RUNS[small_native]="$SMALL --set seed=17"
RUNS[small_shadows]="$SMALL --set seed=17 --set data.shadows=true"

case $PHASE_ARG in
start)
  rm -rf $SRC && mkdir -p $SRC && tar -c --exclude=./.gpu_data --exclude=./build --exclude=./.git . | tar -x -C $SRC
  cd $SRC || exit 1
  step build
  "$PY" -m pip install --no-build-isolation --no-deps -e . > $L/build.log 2>&1 || { tail -40 $L/build.log; pack_logs; exit 1; }
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a $L/steps.log
  step "bench_data (alone, before the runs)"
  timeout 90 "$PY" benchmarks/bench_data.py --device cuda --batch 32 --quick --out $L > $L/bench_data.log 2>&1
  cat $L/bench_data.log
  step "launch ${!RUNS[*]} for ${MIN:-12} min each"
  for n in "${!RUNS[@]}"; do
    # shellcheck disable=SC2086
    OMP_NUM_THREADS=4 setsid nohup "$PY" -m pointfusion train ${RUNS[$n]} --output-dir $L/$n \
      --max-minutes "${MIN:-12}" > $L/$n.train.log 2>&1 < /dev/null &
  done
  step "CUDA tests: ${TESTS:-tests/test_fkaconv_ops.py} (beside the runs)"
  # shellcheck disable=SC2086
  timeout 120 "$PY" -m pytest -q -m cuda ${TESTS:-tests/test_fkaconv_ops.py} > $L/cuda_tests.log 2>&1
  tail -15 $L/cuda_tests.log
  sleep 60; progress; for n in "${!RUNS[@]}"; do echo "-- $n"; tail -3 $L/$n.train.log; done
  pack_logs ;;
watch)
  end=$((SECONDS + ${WATCH_S:-480}))
  while [ $SECONDS -lt $end ]; do sleep 60; step watch; progress; done
  pack_logs ;;
finish)
  cd $SRC || exit 1
  step "wait for the runs"
  end=$((SECONDS + 240))
  while pgrep -f "pointfusion train" > /dev/null && [ $SECONDS -lt $end ]; do sleep 5; done
  for n in "${!RUNS[@]}"; do echo "-- $n"; tail -3 $L/$n.train.log; progress; done
  step "eval (scripts/eval_candidate.sh, DRAWS=1, on cuda)"
  for n in "${!RUNS[@]}"; do  # the full-width run first: the small ones evaluate on a CPU too
    nice=0; [ "$n" = refine ] || nice=10
    DEVICE=cuda PYTHON=$PY DATA=/tmp/data DRAWS=1 timeout "${EVAL_TIMEOUT:-400}" nice -n $nice \
      scripts/eval_candidate.sh $L/$n "${n}_gpu_s17_" 7 > $L/eval_$n.log 2>&1 &
  done
  wait
  tail -n 3 $L/eval_*.log
  mkdir -p $L/results && cp benchmarks/results/*_gpu_s17_*.json $L/results/ 2> /dev/null
  ck=$(ls -d $L/refine/checkpoints/step_* 2> /dev/null | tail -1)
  [ -n "$ck" ] && cp "$ck"/model*.pt "$ck"/model.index.json "$ck"/config.json "$OUT"/
  for n in small_native small_shadows; do
    ck=$(ls -d $L/$n/checkpoints/step_* 2> /dev/null | tail -1)
    [ -n "$ck" ] && tar -cf "$OUT/$n.tar" -C "$ck" model.pt model.index.json config.json
  done
  pack_logs ;;
*) echo "gpu_background.sh: unknown phase '$PHASE_ARG' (start, watch or finish)"; exit 2 ;;
esac
