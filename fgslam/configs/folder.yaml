# A plain folder of images or a video: give data.intrinsics=[fx,fy,cx,cy] (native resolution).
data:
  kind: folder
  size: [320, 240]
