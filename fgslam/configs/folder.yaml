# A plain folder of images or a video, any camera, any motion. Without data.intrinsics ([fx,fy,cx,cy] of the
# native frames) or a camera.yaml beside the images, the focal length is estimated from the opening frames'
# flow (data.intrinsics: auto; fgslam/tracking/self_calibration.py says when the footage cannot determine it).
data:
  kind: folder
  pixels: 76800        # keep the footage's aspect ratio (and field of view) at 320x240's pixel count
tracking:
  # Driving, walking and turning footage alike: a warm-up step the two-view motion finds to run forward is
  # placed by the essential matrix, any other by the flow (fgslam/tracking/tracker.py is_forward_step).
  warmup_init: auto
  # Forward motion outruns the flow at the border first: the last trackable frame becomes a keyframe.
  keyframe_before_loss: true
