# TUM RGB-D (fr1/fr2/fr3): intrinsics and distortion come from the per-sequence table.
data:
  kind: tum
  size: [320, 240]
  # The Kinect's colour camera has a rolling shutter: 20 ms from the first row to the last is what fr1/rpy's
  # own video says, without GT (bench/rolling_shutter.py: mean pure-rotation residual 0.634 px at 0, 0.577 at
  # 20 ms, 0.582 at 27 ms). Measured on fr1 only. fr1/rpy 200 frames through `fgslam run --tracking-only`,
  # frames k:200 for k = 0, 1, 2: ATE 1.86 / 2.12 / 1.87 cm, rotation 1.64 / 1.69 / 1.61 deg (session 4;
  # session 3: 1.89 / 1.93 / 1.68 cm); without it 2.88 cm, 1.90 deg. A fit against GT depth and poses prefers 25-27 ms (27 ms: 1.61-1.83 cm).
  rolling_shutter: 0.02
tracking:
  # 30 Hz handheld sequences: fewer, further-apart keyframes give each edge more parallax, which is what
  # limits translation accuracy here (fr1/rpy 200 frames, session 1: ATE 2.84 cm at 2.0 vs 3.57 cm at the
  # base 1.0; session 2, frontend: 2.62 cm at 2.0 vs 2.89 cm at 3.0).
  motion_threshold: 2.0
