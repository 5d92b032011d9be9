# TUM RGB-D (fr1/fr2/fr3): intrinsics and distortion come from the per-sequence table.
data:
  kind: tum
  size: [320, 240]
  # The Kinect's colour camera has a rolling shutter (seconds from the first row to the last): 20 ms is
  # what fr1/rpy's own video says without GT (`python -m bench.rolling_shutter`); measured on fr1 only.
  # On fr1/rpy's 200 shared frames it takes `fgslam run --tracking-only` from 2.88 cm to under 2 cm.
  rolling_shutter: 0.02
tracking:
  # 30 Hz handheld video: fewer, further-apart keyframes give each edge more parallax, which is what limits
  # translation accuracy here (fr1/rpy 200 frames: ATE 2.84 cm at 2.0 against 3.57 cm at the base 1.0).
  motion_threshold: 2.0
