#!/usr/bin/env bash
# Builds .gpu_data/ (ignored by git): the evaluation sets of scripts/eval_sets.sh, copied from the real frames'
# folder $RGBD (docs/data.md, "Real evaluation frames"; default $POINTFUSION_RGBD, else the default of
# tests/samples.py and docs/data.md). TUM fr1/rpy keeps every 3rd pair of its associations.txt (24 of 70
# frames, the set eval_candidate.sh and gpu_ablation.sh score); the other sets are copied whole. 28 MB.
# Usage: [RGBD=folder] scripts/make_gpu_data.sh [OUT]   (OUT default .gpu_data)
set -euo pipefail
cd "$(dirname "$0")/.."
SRC=${RGBD:-${POINTFUSION_RGBD:-$(dirname "$PWD")/shared/data/rgbd}}  # as tests/samples.py: next to the checkout
D=${1:-.gpu_data}
[ -f "$SRC/tum_fr1_rpy/associations.txt" ] || { echo "make_gpu_data: no $SRC/tum_fr1_rpy/associations.txt (set RGBD)"; exit 1; }
rm -rf "$D.tmp" && mkdir -p "$D.tmp/tum_fr1_rpy/rgb" "$D.tmp/tum_fr1_rpy/depth"
cp "$SRC/tum_fr1_rpy/intrinsics.json" "$D.tmp/tum_fr1_rpy/"
awk 'NR % 3 == 1' "$SRC/tum_fr1_rpy/associations.txt" > "$D.tmp/tum_fr1_rpy/associations.txt"
while read -r _ rgb _ depth; do
  cp "$SRC/tum_fr1_rpy/$rgb" "$D.tmp/tum_fr1_rpy/$rgb"
  cp "$SRC/tum_fr1_rpy/$depth" "$D.tmp/tum_fr1_rpy/$depth"
done < "$D.tmp/tum_fr1_rpy/associations.txt"
for s in slambook2_rgbd ucn_demo_realsense kitti_object_lidar_pointpillars_demo; do cp -r "$SRC/$s" "$D.tmp/"; done
rm -rf "$D" && mv "$D.tmp" "$D"
echo "make_gpu_data: $D ($(du -sh "$D" | cut -f1)), $(wc -l < "$D/tum_fr1_rpy/associations.txt") TUM fr1/rpy frames"
