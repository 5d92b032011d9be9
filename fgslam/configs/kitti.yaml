# KITTI odometry (left grayscale camera, 10 Hz, a car driving forward ~1 m per frame): an image folder
# (`--data .../image_l`), its GT poses from `data.groundtruth` where there are any.
data:
  kind: folder
  # P0 of the snippet's calib.txt (KITTI sequences 04-12; 00-02 and 03 have other calibrations)
  intrinsics: [707.0912, 707.0912, 601.8873, 183.1104]
  size: [640, 192]      # 1226x370 resized to 640 wide, centre-cropped to 192 rows (a multiple of the stride)
tracking:
  # Every frame moves ~1.2 m: the mean grid flow never drops under the motion threshold, so every frame
  # is a keyframe (as with the base threshold) and the warm-up spans the first 8 frames (~9 m).
  # Against the warm-up's constant initial depths a forward step reads as a sideways one (snippet: 44 deg
  # off and 2.5 deg of yaw per frame, then 7.7 m ATE); the essential matrix needs no depth.
  warmup_init: essential
  # The flow of a forward step grows fastest at the border, so a frame can outrun the flow before the mean
  # crosses the threshold: the frame before it becomes a keyframe instead.
  keyframe_before_loss: true
