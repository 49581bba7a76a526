#!/usr/bin/env bash
# Training that outlives one 10-minute device call (issue 12; benchmarks/NOTES.md, session 17). The device keeps a
# process that started its own session (setsid) running between calls while the machine stays warm, and keeps /tmp;
# everything else of a call is gone when it returns. So: `start` copies the repository to /tmp/src, builds it there,
# measures the data pipeline and launches every run below under setsid; `watch` only waits (and copies carried real
# frames to /tmp/data); `finish` waits for the runs, evaluates each with scripts/eval_candidate.sh's many-draw
# protocol on the carried real frames and the synthetic set, and returns weights, logs and result JSONs in OUTDIR
# (at most 8 files of at most 16 MiB: each run's checkpoint as a tar in 15 MiB parts, and one logs tar).
# Usage: scripts/gpu_background.sh start|watch|finish OUTDIR
#   env MIN (start: minutes each run trains, default 12), WATCH_S (watch: seconds, default 480), TESTS (start: CUDA
#   test files run beside the training, default tests/test_fkaconv_ops.py), EVAL_TIMEOUT (finish: seconds, 400),
#   SEED (start: the full-width runs' seed, default 18), TAG (finish: the result files' infix,
#   benchmarks/results/<run>_<TAG>_<set>.json, default gpu), RUNS_SEL (start: which runs of the table below,
#   comma-separated, default refine,refine_lowres), WORKERS (start: render on the host's CPU cores in that many
#   DataLoader workers, shared out among the runs, instead of on the GPU in each training process: session 17 found
#   the per-sample data work in the training process, not the model, setting the pace)
set -uo pipefail
PHASE_ARG=${1:?usage: scripts/gpu_background.sh start|watch|finish OUTDIR}
OUT=${2:?outdir}
L=/tmp/abl
SRC=/tmp/src
PHASE=background  # for gpu_common.sh: not "train", which would wipe $L (the runs live there across calls)
# shellcheck source=scripts/gpu_common.sh
. "$(dirname "$0")/gpu_common.sh"  # cd to the root; PY, PYTHONUNBUFFERED, step, ensure_cuda_build
mkdir -p /tmp/data
# carried real frames (only the ignored paths a call carries exist on the device): keep them for `finish`
[ -d .gpu_data ] && cp -a .gpu_data/. /tmp/data/
progress() { for f in $L/*/train_log.csv; do [ -f "$f" ] && echo "$f: $(tail -1 "$f")"; done; }
pack_logs() { tar -czf "$OUT/logs.tar.gz" -C $L --exclude='*.pt' --exclude=checkpoints . ; ls -la "$OUT"; }

# The runs: name -> `pointfusion train` flags (each its own process on the one GPU, same minutes). The full-width
# runs' cosine runs on the clock (optim.horizon_minutes, half a minute below MIN), so it ends at the floor however
# fast the machine turns out to be.
# refine: the full-width default going on from the last GPU run's export (checkpoints/README.md), at 228 x 304.
# refine_lowres: the same at the small model's 144 x 192 without shadows (a third of the render per sample), batch
#   16 (twice the optimizer steps a sample: session 17's small model was ahead with 4x the steps; docs/results.md).
# small_native: the shipped small model's own recipe (its config.json: 144 x 192, no shadows, doorways, batch 8,
#   lr 4e-4 cosine), only more samples; small_shadows: the same with shadows (both session 17: no gain).
HM=$(awk -v m="${MIN:-12}" 'BEGIN { print (m > 1 ? m - 0.5 : m / 2) }')
declare -A RUNS
RUNS[refine]="--config configs/fill.toml --init-weights checkpoints/pointfusion --set seed=${SEED:-18} \
  --set optim.horizon_samples=100000000 --set optim.horizon_minutes=$HM"
RUNS[refine_lowres]="${RUNS[refine]} --set data.image_size=144,192 --set data.shadows=false --set batch_size=16"
SMALL="--config pointfusion/weights/pointfusion-small/config.json --init-weights pointfusion/weights/pointfusion-small \
  --set data.render_device=train --set data.num_workers=0 --set optim.lr=3e-4 --set optim.horizon_samples=20000 \
  --set validate=false --set progress=false --set tensorboard=false --set checkpoint.keep_last=1 \
  --set checkpoint.training_state=false"
RUNS[small_native]="$SMALL --set seed=17"
RUNS[small_shadows]="$SMALL --set seed=17 --set data.shadows=true"

case $PHASE_ARG in
start)
  rm -rf $SRC && mkdir -p $SRC
  tar -c --exclude=./{.gpu_data,.gpu_src,build,.git,.venv,runs} . | tar -x -C $SRC
  cd $SRC || exit 1
  ensure_cuda_build pack_logs  # in /tmp/src, where the runs import it from
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a $L/steps.log
  step "bench_data (alone, before the runs)"
  timeout 90 "$PY" benchmarks/bench_data.py --device cuda --batch 32 --quick --out $L > $L/bench_data.log 2>&1
  cat $L/bench_data.log
  IFS=, read -ra SEL <<< "${RUNS_SEL:-refine,refine_lowres}"
  render=(); [ -n "${WORKERS:-}" ] && render=(--set data.render_device=cpu --set data.num_workers=$((WORKERS / ${#SEL[@]})))
  step "launch ${SEL[*]} for ${MIN:-12} min each ${render[*]}"
  for n in "${SEL[@]}"; do
    # shellcheck disable=SC2086
    OMP_NUM_THREADS=4 setsid nohup "$PY" -m pointfusion train ${RUNS[$n]} "${render[@]}" --output-dir $L/$n \
      --max-minutes "${MIN:-12}" > $L/$n.train.log 2>&1 < /dev/null &
  done
  step "CUDA tests: ${TESTS:-tests/test_fkaconv_ops.py} (beside the runs)"
  # shellcheck disable=SC2086
  timeout 120 "$PY" -m pytest -q -m cuda ${TESTS:-tests/test_fkaconv_ops.py} > $L/cuda_tests.log 2>&1
  tail -15 $L/cuda_tests.log
  sleep 60; progress; for n in "${SEL[@]}"; do echo "-- $n"; tail -3 $L/$n.train.log; done
  pack_logs ;;
watch)
  end=$((SECONDS + ${WATCH_S:-480}))
  while [ $SECONDS -lt $end ]; do sleep $(( end - SECONDS < 60 ? end - SECONDS : 60 )); step watch; progress; done
  pack_logs ;;
finish)
  cd $SRC || exit 1
  step "wait for the runs"
  end=$((SECONDS + 240))
  while pgrep -f "pointfusion train" > /dev/null && [ $SECONDS -lt $end ]; do sleep 5; done
  DONE=(); for n in "${!RUNS[@]}"; do [ -d $L/$n ] && DONE+=("$n"); done
  for n in "${DONE[@]}"; do echo "-- $n"; tail -3 $L/$n.train.log; done; progress
  step "eval (scripts/eval_candidate.sh, DRAWS=1, on cuda)"
  for n in "${DONE[@]}"; do  # the full-width run first: the small ones evaluate on a CPU too
    prio=0; [ "${n#refine}" = "$n" ] && prio=10
    DEVICE=cuda PYTHON=$PY DATA=/tmp/data DRAWS=1 timeout "${EVAL_TIMEOUT:-400}" nice -n $prio \
      scripts/eval_candidate.sh $L/$n "${n}_${TAG:-gpu}_" 7 > $L/eval_$n.log 2>&1 &
  done
  wait
  tail -n 3 $L/eval_*.log
  mkdir -p $L/results && cp benchmarks/results/*_"${TAG:-gpu}"_*.json $L/results/ 2> /dev/null
  # every run's last checkpoint as a tar cut into 15 MiB parts (a full-width run: 3 parts, a small one: 1), which
  # keeps two full-width runs and the logs within the 8 files; here: cat RUN.tar.part-* | tar -x -C DIR
  for n in "${DONE[@]}"; do
    ck=$(ls -d $L/$n/checkpoints/step_* 2> /dev/null | tail -1)
    [ -n "$ck" ] && (cd "$ck" && tar -c model*.pt model.index.json config.json | split -b 15M - "$OUT/$n.tar.part-")
  done
  pack_logs ;;
*) echo "gpu_background.sh: unknown phase '$PHASE_ARG' (start, watch or finish)"; exit 2 ;;
esac
