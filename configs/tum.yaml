# TUM RGB-D (fr1/fr2/fr3): intrinsics and distortion come from the per-sequence table.
data:
  kind: tum
  size: [320, 240]
