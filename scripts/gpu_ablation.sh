#!/usr/bin/env bash
# One GPU call of the equal-budget ablation (issue 12): build, the densify CUDA tests and benchmark, then every
# variant below trained at the same time on the one GPU (same config, data stream and seed; each its own process,
# so each sees the same share of the card), each evaluated on the carried real frames (.gpu_data/tum_fr1_rpy, the
# main real validation set) and the synthetic test split. The winner (lowest mean RMSE on tum_fr1_rpy) comes back
# as float32 shards; everything else as logs.tar.gz.
# Two phases, so that each fits one 10-minute call (the second on the machine still warm from the first):
#   PHASE=train (default): build, densify CUDA tests and benchmark, train; the "refine" variant (the new default) comes back as float32
#   shards (so that a machine given back in between loses nothing essential). PHASE=eval: evaluate and pick.
# Usage: [PHASE=eval] scripts/gpu_ablation.sh OUTDIR MINUTES HORIZON_SAMPLES [VARIANTS]   (VARIANTS: comma-separated,
#   or none: with WITH_SMALL=1 the small model alone)
# env REFINE_INIT=CHECKPOINT: the "refine" variant starts from those weights (fresh Adam; e.g. checkpoints/pointfusion,
#   the last GPU run's export, benchmarks/NOTES.md); TRAIN_EXTRA: more flags for every variant (e.g. "--set
#   data.render_device=cpu --set data.num_workers=14": render in DataLoader workers instead of on the GPU)
set -uo pipefail
OUT=${1:?usage: scripts/gpu_ablation.sh OUTDIR MINUTES HORIZON [VARIANTS]}
MIN=${2:?minutes}
HOR=${3:?horizon samples}
VARIANTS=${4:-paper,refine,refine_noguide,refine_nol1}
L=/tmp/abl
# shellcheck source=scripts/gpu_common.sh
. "$(dirname "$0")/gpu_common.sh"  # cd to the root; PY, PHASE, step, ensure_cuda_build, train_small
finish() { tar -czf "$OUT/ablation_${PHASE}_logs.tar.gz" -C $L --exclude='*.pt' . ; ls -la "$OUT"; }

# the variants (alike in shape to scripts/eval_sets.sh's SETS table: data, no shared logic)
declare -A V
V[paper]="--set model.preset=paper --set optim.schedule=paper --set optim.lr=1.2e-4 --set loss.l1=0 --set data.points_focus_fraction=0 --set data.points_max=1000 --set optim.grad_clip=0"
V[refine]=""
V[refine_noguide]="--set model.guidance=false --set model.point_depth_feature=false"
V[refine_nol1]="--set loss.l1=0"
V[refine_s8]="--set model.fill_sectors=8"
V[refine_lr2]="--set optim.lr=2e-3"
V[refine_door]="--set data.doorways=0.5"
V[refine_img]="--set model.image_guidance=true"

IFS=, read -ra NAMES <<< "$VARIANTS"
[ "$VARIANTS" = none ] && NAMES=()  # only the small model (WITH_SMALL=1): a short call
if [ "$PHASE" = train ] || [ "$PHASE" = all ]; then
ensure_cuda_build finish
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee -a $L/steps.log
step "CUDA tests: ${TESTS:-densify + model}"  # env TESTS: the test files (default densify and the model)
# shellcheck disable=SC2086
timeout ${TEST_TIMEOUT:-150} "$PY" -m pytest -q -m cuda ${TESTS:-tests/test_densify.py tests/test_model.py} \
  > $L/test_densify.log 2>&1
tail -25 $L/test_densify.log
[ -n "${SKIP_BENCH:-}" ] || {
step "bench_densify"
timeout 90 "$PY" benchmarks/bench_densify.py --device cuda --out $L > $L/bench_densify.log 2>&1 || echo "bench_densify failed"
tail -25 $L/bench_densify.log
}

step "train ${VARIANTS} for $MIN min each, concurrently"
for n in "${NAMES[@]}"; do
  # shellcheck disable=SC2086
  init=(); [ "$n" = refine ] && [ -n "${REFINE_INIT:-}" ] && init=(--init-weights "$REFINE_INIT")
  "$PY" -m pointfusion train --config configs/fill.toml --output-dir $L/$n --max-minutes "$MIN" "${init[@]}" \
    --set optim.horizon_samples="$HOR" --set checkpoint.training_state=true ${V[$n]} ${TRAIN_EXTRA:-} \
    > $L/$n.train.log 2>&1 &
done
if [ -n "${WITH_SMALL:-}" ]; then  # the small model (make demo's) from scratch beside them, same minutes
  train_small "$MIN" "${SMALL_HORIZON:-$HOR}"
fi
wait
for n in "${NAMES[@]}" small; do echo "-- $n"; tail -2 $L/$n.train.log; tail -1 $L/$n/train_log.csv; done
ck=$(ls -d $L/refine/checkpoints/step_* 2> /dev/null | tail -1)
[ -n "$ck" ] && cp "$ck"/model*.pt "$ck"/model.index.json "$ck"/config.json "$OUT"/
cks=$(ls -d $L/small/checkpoints/step_* 2> /dev/null | tail -1)
[ -n "$cks" ] && tar -cf "$OUT/small_ckpt.tar" -C "$cks" model.pt model.index.json config.json
if [ "$PHASE" = train ]; then finish; exit 0; fi
fi

step "eval"
EVN=("${NAMES[@]}"); [ -d $L/small ] && EVN+=(small)
S=${DATA:-.gpu_data}
DEV=${EVAL_DEVICE:-cuda}
EV_TUM=(--data rgbd:$S/tum_fr1_rpy --depth-scale 5000 --counts 32,200,500 --patterns uniform,sfm ${EVAL_TUM_EXTRA:-})
EV_SYN=(--data synthetic --samples ${SYN_SAMPLES:-16} --counts 0,2,32,200,500,1000 --patterns uniform,sfm ${EVAL_SYN_EXTRA:-})
"$PY" -m pointfusion eval --no-model "${EV_TUM[@]}" --out $L/eval/tum/baselines > $L/eval_tum_baselines.log 2>&1 &
"$PY" -m pointfusion eval --no-model "${EV_SYN[@]}" --out $L/eval/syn/baselines > $L/eval_syn_baselines.log 2>&1 &
for n in "${EVN[@]}"; do
  ( "$PY" -m pointfusion eval --checkpoint $L/$n --no-baselines --device $DEV "${EV_TUM[@]}" --out $L/eval/tum/$n \
      > $L/eval_tum_$n.log 2>&1
    "$PY" -m pointfusion eval --checkpoint $L/$n --no-baselines --device $DEV "${EV_SYN[@]}" --out $L/eval/syn/$n \
      > $L/eval_syn_$n.log 2>&1 ) &
done
wait
for set in tum syn; do
  args=(); for n in "${EVN[@]}"; do args+=("$n=$L/eval/$set/$n/results.json"); done
  "$PY" scripts/merge_eval.py --out $L/eval/$set "${args[@]}" "baselines=$L/eval/$set/baselines/results.json" \
    && sed -n '1,200p' $L/eval/$set/results.md | grep -A12 "RMSE"
done
best=$("$PY" - "$L" "${NAMES[@]}" <<'PYEOF'
import json, sys
L, names = sys.argv[1], sys.argv[2:]
r = json.load(open(f"{L}/eval/tum/results.json"))
def score(m):
    v = [r["metrics"][p][m][c]["rmse"] for p in r["patterns"] for c in ("32", "200", "500")]
    return sum(v) / len(v) if all(x is not None for x in v) else float("inf")
s = {n: score(n) for n in names if n in r["methods"]}
print(" ".join(f"{n}={v:.4f}" for n, v in s.items()), file=sys.stderr)
print(min(s, key=s.get))
PYEOF
)
step "winner on tum_fr1_rpy: $best"
echo "$best" > $L/winner
ck=$(ls -d $L/$best/checkpoints/step_* 2> /dev/null | tail -1)
[ -n "$ck" ] && [ "$PHASE" = all ] && rm -f "$OUT"/model*.pt && cp "$ck"/model*.pt "$ck"/model.index.json "$ck"/config.json "$OUT"/
finish
