# The procedural scene written by `fgslam synth` (TUM layout with camera.yaml); `fgslam demo` runs it.
data:
  kind: synthetic
  size: null
mapping:
  iters_per_keyframe: 30   # CPU demo budget: the whole demo within 5 minutes on 2 cores
  final_iters: 300
