# The evaluation sets: SETS[name] = the `pointfusion eval` data flags of each, for the real frames under $S
# (the carried .gpu_data/, see benchmarks/NOTES.md). Sourced by gpu_final.sh and eval_candidate.sh; callers expand
# the flags unquoted, under `set -f` (the globs are for pointfusion eval, not for the shell).
# shellcheck disable=SC2034
declare -A SETS
SETS[tum_fr1_rpy]="--data rgbd:$S/tum_fr1_rpy --depth-scale 5000"
SETS[tum_fr2_desk]="--data rgbd:$S/slambook2_rgbd/ch7 --rgb-glob [0-9].png --depth-glob *_depth.png --depth-scale 5000 --intrinsics 520.9,521.0,325.1,249.7"
SETS[nyulike]="--data rgbd:$S/slambook2_rgbd/ch5_rgbd --depth-scale 1000 --intrinsics 518.0,519.0,325.5,253.5"
SETS[realsense]="--data rgbd:$S/ucn_demo_realsense --depth-scale 1000"
SETS[synthetic]="--data synthetic --samples 16"
SETS[kitti_val]="--data kitti-lidar:$S/kitti_object_lidar_pointpillars_demo/val"
SETS[kitti_test]="--data kitti-lidar:$S/kitti_object_lidar_pointpillars_demo/test"
