# The README's 2,000-frame row (docs/RESULTS.md "Tracking only, synthetic, 2,000 frames of 8 laps"): 8 laps of
# the synthetic loop, tracking only. Rendering the 2,000 frames takes a while; the scene is kept for reruns.
datasets:
  - {synth: {frames: 2000, laps: 8}, name: laps2000}
config: synthetic
args: [--tracking-only]
table:
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: are_orient_rmse_deg, label: rotation (deg)}
  - {metric: ate_static_m, label: static ATE (cm), scale: 100}
  - {metric: num_keyframes, label: keyframes}
  - {metric: runtime_s, label: wall (s)}
