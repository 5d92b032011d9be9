# Replica in the NICE-SLAM layout (results/, traj.txt, cam_params.json).
data:
  kind: replica
  size: [320, 180]
