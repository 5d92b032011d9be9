# The README's `make demo` row: the full pipeline on the 100-frame synthetic scene `fgslam demo` renders
# (320x240, seed 0). The scene is rendered into runs/synthetic/scenes/ first.
datasets:
  - {synth: {frames: 100, size: 320x240, seed: 0}, name: demo}
config: synthetic
table:
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: psnr_kf, label: PSNR kf (dB)}
  - {metric: psnr_heldout, label: PSNR held-out (dB)}
  - {metric: num_gaussians, label: Gaussians}
  - {metric: runtime_s, label: wall (s)}
