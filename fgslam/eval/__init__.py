"""Evaluation against ground truth: trajectories (`trajectory`), rendered images (`image`), depth maps
(`depth`) and meshes (`mesh`). Each submodule is imported on its own so a trajectory check does not load
open3d or torch."""
