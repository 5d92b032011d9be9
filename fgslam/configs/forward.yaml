# The synthetic forward paths (`fgslam synth --path corridor | street`): the synthetic scene's settings plus
# the two that forward motion needs (configs/kitti.yaml says why).
data:
  kind: synthetic
  size: null
tracking:
  warmup_init: essential
  keyframe_before_loss: true
