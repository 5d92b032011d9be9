# docs/RESULTS.md "Synthetic forward paths, 60 frames at 320x240": the corridor at 0.03 / 0.1 / 0.2 m per frame
# and the street at 0.2 / 0.5, tracking only with configs/forward.yaml (the 0.03 row of that table was measured
# with configs/synthetic.yaml tracking.warmup_init=essential, before forward.yaml existed).
datasets:
  - {synth: {path: corridor, speed: 0.03, frames: 60}, name: corridor-0.03}
  - {synth: {path: corridor, speed: 0.1, frames: 60}, name: corridor-0.1}
  - {synth: {path: corridor, speed: 0.2, frames: 60}, name: corridor-0.2}
  - {synth: {path: street, speed: 0.2, frames: 60}, name: street-0.2}
  - {synth: {path: street, speed: 0.5, frames: 60}, name: street-0.5}
config: forward
args: [--tracking-only, viz.rerun=off]
table:
  - {metric: ate_rmse_m, label: ATE (cm), scale: 100}
  - {metric: are_orient_rmse_deg, label: rotation (deg)}
  - {metric: num_keyframes, label: keyframes}
  - {metric: runtime_s, label: wall (s)}
