# ScanNet export layout (color/, depth/, pose/, intrinsic/).
data:
  kind: scannet
  size: [320, 240]
