# The procedural scene written by `fgslam synth` (TUM layout with camera.yaml).
data:
  kind: synthetic
  size: null
