# The fusion ablation through the whole pipeline on real footage: the four fusion.mode rules on TUM fr1/rpy's
# 200 shared frames with the PyDNet++ prior (../shared/weights/pydnet), as fusion_modes.yaml runs them on the
# demo scene. proxy_depth_l1_m is the proxy depth against the Kinect's depth, depth_l1_m the map's rendered depth
# (both after the trajectory's Sim(3) scale).
datasets:
  - {path: ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199, name: fr1_rpy}
config: tum
overrides: {fusion.mode: [confidence, splatslam, mv, mono]}
args: [mono.kind=pydnet, mono.weights=../shared/weights/pydnet/optimized_pydnet++.tflite, viz.rerun=off]
table:
  - {metric: proxy_depth_l1_m, label: proxy depth L1 (m)}
  - {metric: depth_l1_m, label: rendered depth L1 (m)}
  - {metric: psnr_kf, label: PSNR kf (dB)}
  - {metric: psnr_heldout, label: PSNR held-out (dB)}
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: runtime_s, label: wall (s)}
