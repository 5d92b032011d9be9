# fgslam base configuration. Dataset configs override this file; CLI key=value overrides both.
# Every key that may be set must appear here: unknown keys are an error.
seed: 0
device: cpu            # cpu | cuda
out: null              # run directory; default runs/<dataset>-<time>

data:
  kind: tum            # tum | replica | scannet | folder | synthetic
  path: null
  frames: null         # "A:B[:S]" selection
  size: [320, 240]     # [W, H] after resize + centre crop; null keeps the native size
  intrinsics: null     # [fx, fy, cx, cy] of the native image (folder datasets, or to override)
  distortion: null     # [k1, k2, p1, p2, k3]; null: per-sequence table or none
  depth_scale: null    # GT depth PNG scale; null: the dataset's default

tracking:
  source: slam         # slam | gt | file
  trajectory_file: null
  flow: dis            # dis | spynet | raft
  weights: null        # flow weights (spynet folder, raft .pth); null: ../shared/weights or torch cache
  stride: 8            # grid stride of the tracker's inverse depths
  motion_threshold: 2.0   # mean flow on the grid (grid pixels) that makes a keyframe
  warmup: 8
  window: 10
  mode: dspo           # dba | dspo | joint

mono:
  kind: none           # none | pydnet | dpt | depth_anything | files | simulated
  weights: null
  path: null           # folder for kind=files

fusion:
  mode: confidence     # confidence | splatslam | mv | mono
  eta: 0.01
  neighbours: [-1, -2, -3, 3, 4, 5]

mapping:
  enabled: true
  backend: cpu         # torch | cpu | gsplat

backend:
  loop: true
  global_ba: true

pipeline:
  mode: sequential     # sequential | async

viz:
  rerun: save          # off | save | spawn | connect ADDR
