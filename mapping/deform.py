"""Map deformation after keyframe pose / depth updates (loop closure, global BA, fusion).

Gaussians anchored to keyframe k were placed from k's pose and depth. When those change, the
Gaussians follow: first a rescale about k's old camera centre by the depth ratio (points slide
along their rays, scales grow with them, so k's view of them is unchanged up to the depth ratio),
then the rigid motion `T_k_new * T_k_old^-1` on means and rotations. Higher-order SH coefficients
are not rotated (the DC colour, the CPU default, is direction-free).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from mapping.gaussians import GaussianModel
from mapping.quaternion import matrix_to_quat, quat_multiply


def deform_keyframe(model: GaussianModel, kf_id: int, T_old: np.ndarray, T_new: np.ndarray,
                    depth_ratio: float = 1.0) -> int:
    """Move the Gaussians anchored to `kf_id` in place; returns how many moved."""
    if not depth_ratio > 0 or not math.isfinite(depth_ratio):
        raise ValueError(f"deform: keyframe {kf_id} depth ratio must be finite and > 0, "
                         f"got {depth_ratio}")
    mask = model.anchor == kf_id
    count = int(mask.sum())
    if count == 0:
        return 0
    T_old = np.asarray(T_old, dtype=np.float64)
    T_new = np.asarray(T_new, dtype=np.float64)
    relative = T_new @ np.linalg.inv(T_old)
    R = torch.from_numpy(relative[:3, :3])
    t = torch.from_numpy(relative[:3, 3])
    centre = torch.from_numpy(T_old[:3, 3])
    q = matrix_to_quat(relative[:3, :3])
    params = model.params
    with torch.no_grad():
        means = params["means"][mask].to(torch.float64)
        means = centre + depth_ratio * (means - centre)
        params["means"][mask] = (means @ R.T + t).to(torch.float32)
        params["log_scales"][mask] += math.log(depth_ratio)
        quats = params["quats"][mask].to(torch.float64)
        params["quats"][mask] = quat_multiply(q, quats).to(torch.float32)
    return count
