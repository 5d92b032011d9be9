# Handheld phone video (a video file or a folder of its frames), 16:9 or 4:3, about 30 fps.
# Without data.intrinsics=[fx,fy,cx,cy] of the native frames (or a camera.yaml) the focal length is estimated
# from the opening frames' flow (data.intrinsics: auto): a phone turning in the hand determines it best.
data:
  kind: folder
  pixels: 76800        # the whole field of view at 320x240's pixel count (370x208 for 16:9)
  rolling_shutter: 0.0 # phones read out in roughly 10-30 ms: measure yours with `python -m bench.rolling_shutter`
tracking:
  # Handheld 30 Hz video, like TUM's: fewer, further-apart keyframes give each edge more parallax.
  motion_threshold: 2.0
  warmup_init: auto    # walking forward with the phone: the warm-up takes the two-view motion (configs/folder.yaml)
  keyframe_before_loss: true
