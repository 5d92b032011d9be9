# A plain folder of images or a video: give data.intrinsics=[fx,fy,cx,cy] (native resolution).
data:
  kind: folder
  pixels: 76800        # keep the footage's aspect ratio (and field of view) at 320x240's pixel count
