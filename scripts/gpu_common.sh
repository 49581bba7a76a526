# Shared preamble of the GPU-call scripts (scripts/gpu_ablation.sh, scripts/gpu_final.sh); sourced, not run.
# The caller sets L (its log folder, wiped at PHASE=train) before sourcing. This file then: goes to the repository
# root, sets PY (env PYTHON, default python3), PHASE (env PHASE, default train) and PYTHONUNBUFFERED, creates $L,
# and defines step, ensure_cuda_build and train_small below.
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PYTHON:-python3}
export PYTHONUNBUFFERED=1
PHASE=${PHASE:-train}
[ "$PHASE" = train ] && rm -rf $L
mkdir -p $L

# step WORDS...: a timestamped line on stdout and in $L/steps.log
step() { echo "== $(date +%T) $*" | tee -a $L/steps.log; }

# ensure_cuda_build [CMD...]: build the extension (log in $L/build.log) unless pointfusion already has its CUDA
# backend; on a failed build print the log's tail, run CMD (e.g. the caller's finish) and exit 1.
ensure_cuda_build() {
  if ! "$PY" -c "import pointfusion, sys; sys.exit('cuda' not in pointfusion.info()['backends'])" 2> /dev/null; then
    step build
    "$PY" -m pip install --no-build-isolation --no-deps -e . > $L/build.log 2>&1 || { tail -40 $L/build.log; "$@"; exit 1; }
  fi
}

# train_small MINUTES HORIZON_SAMPLES: the small model (configs/small.toml, make demo's) into $L/small, from scratch
# or, with env SMALL_INIT=CHECKPOINT, fine-tuned from that checkpoint's weights (seed SMALL_SEED, default 0: use
# another than the checkpoint's run so that it sees new scenes), env SMALL_EXTRA: more flags (e.g. "--set
# data.doorways=0.5"); in the background (the caller waits); log in $L/small.train.log.
train_small() {
  # shellcheck disable=SC2046
  "$PY" -m pointfusion train --config configs/small.toml --output-dir $L/small --max-minutes "$1" \
    $([ -n "${SMALL_INIT:-}" ] && echo --init-weights "$SMALL_INIT") --set seed="${SMALL_SEED:-0}" \
    --set data.render_device=train --set data.num_workers=0 --set data.image_size=228,304 --set batch_size=32 \
    --set data.shadows=true --set optim.horizon_samples="$2" --set validate=false --set progress=false \
    --set tensorboard=false --set checkpoint.keep_last=1 ${SMALL_EXTRA:-} > $L/small.train.log 2>&1 &
}
