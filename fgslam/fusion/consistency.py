"""Multi-view consistency count n_i(p): in how many neighbour keyframes a pixel's 3D point agrees.

Shared by the tracker (DSPO high/low-error pixels) and the fusion module (w_mv = n_i / N_key).
A pixel of keyframe i is lifted with its depth, projected into each neighbour k, and compared with
k's own reconstruction at the projected (sub-pixel) location: the neighbour's depth is sampled
bilinearly there and lifted along the same ray, so the 3D distance measures depth disagreement and
carries no pixel-rounding error (which at the 1/8 grid would exceed eta * mean depth by itself).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from fgslam.geometry import pixel_grid, unproject


def neighbour_indices(i: int, count: int, offsets: Sequence[int]) -> list[int]:
    """Keyframe indices i + offset that exist in a sequence of `count` keyframes (order kept)."""
    return [i + o for o in offsets if o != 0 and 0 <= i + o < count]


def consistency_count(pose_i: torch.Tensor, depth_i: torch.Tensor, poses_k: torch.Tensor,
                      depths_k: torch.Tensor, intrinsics, eta: float = 0.01) -> tuple[torch.Tensor, int]:
    """Count neighbours that reconstruct keyframe i's pixels within eta * mean(D_i).

    pose_i (4,4) and poses_k (K,4,4) are camera-to-world; depth_i (H,W) and depths_k (K,H,W) are
    depths (not inverse depths) of the same camera `intrinsics` (fx, fy, cx, cy); values <= 0 or
    non-finite are invalid and never count. Returns (n_i (H,W) int64, N_key = K).
    """
    if depth_i.ndim != 2 or depths_k.ndim != 3 or depths_k.shape[1:] != depth_i.shape:
        raise ValueError(f"consistency_count: depth_i must be (H,W) and depths_k (K,H,W) of the same size, "
                         f"got {tuple(depth_i.shape)} and {tuple(depths_k.shape)}")
    if poses_k.shape != (depths_k.shape[0], 4, 4):
        raise ValueError(f"consistency_count: poses_k must be ({depths_k.shape[0]},4,4), got {tuple(poses_k.shape)}")
    dtype = torch.float64
    depth_i, depths_k = depth_i.to(dtype), depths_k.to(dtype)
    pose_i, poses_k = pose_i.to(dtype), poses_k.to(dtype)
    n_key, (height, width) = depths_k.shape[0], depth_i.shape
    valid_i = torch.isfinite(depth_i) & (depth_i > 0)
    count = torch.zeros(height, width, dtype=torch.int64)
    if n_key == 0 or not bool(valid_i.any()):
        return count, n_key
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    threshold = eta * depth_i[valid_i].mean()

    safe_depth_i = torch.where(valid_i, depth_i, torch.ones_like(depth_i))
    points_cam = unproject(pixel_grid(height, width, like=depth_i), safe_depth_i, intrinsics)
    points_w = points_cam @ pose_i[:3, :3].T + pose_i[:3, 3]                       # (H,W,3)

    # World points in every neighbour's camera frame: R_k^T (X - t_k).
    rot_k, trans_k = poses_k[:, :3, :3], poses_k[:, :3, 3]
    in_k = torch.einsum("kji,hwj->khwi", rot_k, points_w) - torch.einsum("kji,kj->ki", rot_k, trans_k)[:, None, None]
    z = in_k[..., 2]
    in_front = z > 1e-9
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    u = fx * in_k[..., 0] / z_safe + cx
    v = fy * in_k[..., 1] / z_safe + cy
    inside = in_front & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)

    # Bilinear depth of neighbour k at (u, v); a sample touching an invalid pixel is invalid.
    valid_k = (torch.isfinite(depths_k) & (depths_k > 0)).to(dtype)
    clean_k = torch.where(valid_k > 0, depths_k, torch.zeros_like(depths_k))
    grid = torch.stack([2 * u / max(width - 1, 1) - 1, 2 * v / max(height - 1, 1) - 1], dim=-1)
    sampled = F.grid_sample(torch.stack([clean_k, valid_k], dim=1), grid, mode="bilinear",
                            padding_mode="border", align_corners=True)
    depth_at, valid_at = sampled[:, 0], sampled[:, 1]
    usable = inside & (valid_at > 1 - 1e-9)

    # k's reconstruction along the same ray: the point scaled to k's depth; distance = |dz| * |ray|.
    ray_norm = torch.linalg.norm(in_k, dim=-1) / z_safe
    distance = (depth_at - z).abs() * ray_norm
    agrees = usable & (distance < threshold) & valid_i[None]
    return agrees.sum(dim=0), n_key
