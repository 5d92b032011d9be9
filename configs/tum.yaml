# TUM RGB-D (fr1/fr2/fr3): intrinsics and distortion come from the per-sequence table.
data:
  kind: tum
  size: [320, 240]
  # The Kinect's colour camera has a rolling shutter. 27 ms from the first row to the last fits fr1/rpy
  # frames 0-199 best against GT depth and poses (flow error median 1.18 -> 0.96 px), and GT-free
  # (bench/rolling_shutter.py) 20-27 ms is the flat minimum. Measured on fr1 only. fr1/rpy through
  # `fgslam run --tracking-only`: ATE 2.88 -> 1.61-1.83 cm, rotation 1.90 -> 1.31-1.47 deg (session 3).
  rolling_shutter: 0.027
tracking:
  # 30 Hz handheld sequences: fewer, further-apart keyframes give each edge more parallax, which is what
  # limits translation accuracy here (fr1/rpy 200 frames, session 1: ATE 2.84 cm at 2.0 vs 3.57 cm at the
  # base 1.0; session 2, frontend: 2.62 cm at 2.0 vs 2.89 cm at 3.0).
  motion_threshold: 2.0
