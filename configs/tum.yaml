# TUM RGB-D (fr1/fr2/fr3): intrinsics and distortion come from the per-sequence table.
data:
  kind: tum
  size: [320, 240]
tracking:
  # 30 Hz handheld sequences: fewer, further-apart keyframes give each edge more parallax, which is what
  # limits translation accuracy here (fr1/rpy 200 frames, session 1: ATE 2.84 cm at 2.0 vs 3.57 cm at the
  # base 1.0; session 2, frontend: 2.62 cm at 2.0 vs 2.89 cm at 3.0).
  motion_threshold: 2.0
