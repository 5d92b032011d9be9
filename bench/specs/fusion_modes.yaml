# The fusion ablation through the whole pipeline: the four fusion.mode rules on the demo scene with the simulated
# prior (from GT depth, labelled as such in every output), as bench.fusion's synthetic row compares them on the
# proxy depth alone. proxy_depth_l1_m is the proxy depth against GT, depth_l1_m the map's rendered depth.
datasets:
  - {synth: {frames: 100, size: 320x240, seed: 0}, name: demo}
config: synthetic
overrides: {fusion.mode: [confidence, splatslam, mv, mono]}
args: [mono.kind=simulated, viz.rerun=off]
table:
  - {metric: proxy_depth_l1_m, label: proxy depth L1 (m)}
  - {metric: depth_l1_m, label: rendered depth L1 (m)}
  - {metric: psnr_kf, label: PSNR kf (dB)}
  - {metric: psnr_heldout, label: PSNR held-out (dB)}
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
