#!/usr/bin/env bash
# Evaluates a candidate checkpoint (on the CPU unless DEVICE says otherwise) exactly as the shipped small model's
# table was made (README, benchmarks/results/small_cpu_s7ft_*.json): model-only `pointfusion eval --no-baselines`
# with the default --max-side on every set, the same frames, counts, patterns and seeds, merged with session 5's
# baseline rows (benchmarks/results/small_cpu_s5_<set>.json) into benchmarks/results/<PREFIX><set>.json.
# Needs the real frames in .gpu_data/ (see benchmarks/NOTES.md). One torch thread per set, JOBS sets at a time.
# Usage: [ONLY="set ..."] [SIDES=192,640] [DRAWS=1] [DEVICE=cuda] scripts/eval_candidate.sh CHECKPOINT PREFIX [JOBS]
#   e.g. scripts/eval_candidate.sh runs/small_s8_192 small_cpu_s8a_ 1
# SIDES: the model's --max-side instead of the default (e.g. a checkpoint trained at another size run at the sides
# the shipped one runs at, to tell the training from the inference size).
# DRAWS=1: the many-draw protocol instead (docs/results.md, session 11): every set with ceil(24 / frames) point
# draws per frame and cell (`pointfusion eval --draws`), so that no cell rests on fewer than 24 frame-draws, and the
# baselines run beside the model on the same draws (no merge with session 5's rows).
set -uo pipefail
cd "$(dirname "$0")/.."
CK=${1:?usage: scripts/eval_candidate.sh CHECKPOINT PREFIX [JOBS]}
PREFIX=${2:?prefix}
JOBS=${3:-1}
PY=${PYTHON:-.venv/bin/python}
S=${DATA:-.gpu_data}
L=runs/eval_${PREFIX%_}
mkdir -p "$L"
# shellcheck source=scripts/eval_sets.sh
. scripts/eval_sets.sh  # SETS[name]: the data flags of each set
SETS[tum_fr1_rpy]+=" --samples 24"  # session 5's baselines are of its first 24 frames
run_set() {
  local set=$1 P
  set -f  # the globs of SETS are for pointfusion eval
  case $set in
    kitti*) P="--patterns scan --counts 32,200,500,2000" ;;
    synthetic) P="--patterns uniform,sfm --counts 0,2,32,200,500,2000" ;;
    *) P="--patterns uniform,sfm --counts 32,200,500,2000" ;;
  esac
  [ -n "${SIDES:-}" ] && P+=" --max-side $SIDES"
  if [ -n "${DRAWS:-}" ]; then
    # frames per set (pointfusion eval's "frames" of each): tum_fr1_rpy 24, synthetic 16, realsense 9, nyulike 5,
    # tum_fr2_desk 2, each KITTI set 1
    local frames
    case $set in tum_fr1_rpy) frames=24 ;; synthetic) frames=16 ;; realsense) frames=9 ;; nyulike) frames=5 ;;
      tum_fr2_desk) frames=2 ;; kitti*) frames=1 ;; esac
    P+=" --draws $(( (24 + frames - 1) / frames ))"
    # shellcheck disable=SC2086
    OMP_NUM_THREADS=1 "$PY" -m pointfusion eval --checkpoint "$CK" --device "${DEVICE:-cpu}" ${SETS[$set]} $P \
      --out "$L/$set" > "$L/$set.log" 2>&1 || { echo "eval_candidate: $set failed, see $L/$set.log"; return 1; }
    "$PY" - "$L/$set/results.json" "benchmarks/results/$PREFIX$set.json" "$CK" <<'PYEOF'
import json, os, sys
src, dst, ck = sys.argv[1:]
r = json.load(open(src))
if r["frames"] * r["draws"] < 24:
    sys.exit(f"eval_candidate: {src}: {r['frames']} frames x {r['draws']} draws < 24: update the frames table")
r["note"] = (f"`pointfusion eval --checkpoint {ck}` with the baselines, {r['draws']} point draws per frame and cell "
             "(scripts/eval_candidate.sh with DRAWS=1)")
json.dump(r, open(dst + ".tmp", "w"), indent=1)
os.replace(dst + ".tmp", dst)
PYEOF
    echo "eval_candidate: $set done"; return 0
  fi
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=1 "$PY" -m pointfusion eval --checkpoint "$CK" --no-baselines --device cpu ${SETS[$set]} $P \
    --out "$L/$set" > "$L/$set.log" 2>&1 || { echo "eval_candidate: $set failed, see $L/$set.log"; return 1; }
  "$PY" - "$L/$set/results.json" "benchmarks/results/small_cpu_s5_$set.json" "benchmarks/results/$PREFIX$set.json" \
    "$CK" "$set" <<'PYEOF'
import json, os, sys
sys.path.insert(0, "scripts")
from merge_eval import merge  # the same merge as scripts/merge_eval.py

model_path, base_path, out_path, ck, name = sys.argv[1:]
model, base = json.load(open(model_path)), json.load(open(base_path))
base["methods"] = [m for m in base["methods"] if m != "pointfusion"]  # session 5's own model rows are not kept
out = merge([("pointfusion", model), ("baselines", base)])  # exits when frames/counts/patterns differ
sides = os.environ.get("SIDES") or "the default"
out["note"] = (f"model rows `pointfusion eval --checkpoint {ck} --no-baselines` (scripts/eval_candidate.sh, --max-side "
               f"{sides}); the baseline rows are session 5's run of the same frames, counts, patterns and seeds")
tmp = out_path + ".tmp"
json.dump(out, open(tmp, "w"), indent=1)
os.replace(tmp, out_path)
PYEOF
  echo "eval_candidate: $set done"
}
export -f run_set
export CK PREFIX PY S L SIDES DRAWS DEVICE
for set in ${ONLY:-${!SETS[@]}}; do echo "$set"; done | sort | xargs -P "$JOBS" -I{} bash -c "$(declare -p SETS); run_set {}"
