# docs/RESULTS.md "TUM fr1/rpy, 200 frames" (the README's first Results row): `fgslam run --tracking-only` on the
# 200 shared fr1/rpy frames from each of the first five frame offsets. Run from the repository root:
#   fgslam batch bench/specs/tum_offsets.yaml        (results in runs/tum_offsets/results.md)
datasets:
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy, frames: "0:200"}
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy, frames: "1:200"}
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy, frames: "2:200"}
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy, frames: "3:200"}
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy, frames: "4:200"}
config: tum
args: [--tracking-only]
table:
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: are_orient_rmse_deg, label: rotation (deg)}
  - {metric: ate_static_m, label: static ATE (cm), scale: 100}
  - {metric: num_keyframes, label: keyframes}
  - {metric: runtime_s, label: wall (s)}
