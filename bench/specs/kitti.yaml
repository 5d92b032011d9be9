# The README's KITTI row (the fgslam-slam row of docs/RESULTS.md "KITTI odometry snippet, 51 frames"); the COLMAP
# and static rows come from `python -m bench.peers`, which runs each method in its own process.
datasets:
  - path: ../shared/data/kitti/odometry_snippet_straight/image_l
    name: kitti_straight
    overrides: {data.groundtruth: ../shared/data/kitti/odometry_snippet_straight/groundtruth_tum.txt}
config: kitti
args: [--tracking-only]
table:
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: are_orient_rmse_deg, label: rotation (deg)}
  - {metric: ate_static_m, label: static ATE (cm), scale: 100}
  - {metric: num_keyframes, label: keyframes}
  - {metric: runtime_s, label: wall (s)}
