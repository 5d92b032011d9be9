"""Two-view relative motion from grid flow: essential matrix (five-point RANSAC) and triangulation.

The warm-up has no depths yet (every keyframe starts at inverse depth 1), and against a constant depth
the flow of a forward-moving camera is explained about as well by a sideways step plus a turn: on the
KITTI snippet, motion-only placement on constant depths put the first step 44 degrees off the driving
direction with 2.5 degrees of spurious yaw, and the warm-up optimisation kept that minimum. The
essential matrix needs no depth, so it gives the rotation and the direction of travel directly; the
triangulated inverse depths at unit baseline then say how long the step is in the units of the
keyframe's depths.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fgslam.geometry import pixel_grid


@dataclass
class TwoView:
    pose: np.ndarray            # T_ref_new (4x4): the new camera in the reference camera's frame, |t| = 1
    median_disparity: float     # median inverse depth of the triangulated inliers at that unit baseline
    inliers: float              # fraction of the weighted grid pixels that fit the essential matrix


def triangulate_inverse_depth(rays_ref: np.ndarray, rays_new: np.ndarray, rotation: np.ndarray,
                              translation: np.ndarray) -> np.ndarray:
    """Inverse depth in the reference camera of each correspondence (N,) for `x_new ~ R x_ref + t`.

    `rays_*` (N, 3) are normalised image coordinates [x, y, 1]. Least squares on the two linear
    projection equations in the depth z: z (a_x - x' a_z) = x' t_z - t_x (and y), a = R ray_ref.
    Negative or non-finite where the point would lie behind the reference camera.
    """
    a = rays_ref @ rotation.T
    c = np.stack([a[:, 0] - rays_new[:, 0] * a[:, 2], a[:, 1] - rays_new[:, 1] * a[:, 2]], axis=1)
    b = np.stack([rays_new[:, 0] * translation[2] - translation[0],
                  rays_new[:, 1] * translation[2] - translation[1]], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (c * c).sum(1) / (b * c).sum(1)


def two_view_motion(targets: np.ndarray, weight: np.ndarray, intrinsics, min_weight: float = 0.2,
                    threshold: float = 0.25, min_pixels: int = 30) -> TwoView | None:
    """Relative motion of the frame a keyframe's grid pixels flow to (targets in grid coordinates).

    Pixels with pooled flow confidence of at least `min_weight` are the correspondences; `threshold` is
    RANSAC's epipolar distance (grid pixels). None when too few pixels or inliers remain (a blank or
    a purely rotating view has no translation to find).
    """
    fx, fy, cx, cy = intrinsics
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    use = (weight >= min_weight) & np.isfinite(targets).all(-1)
    if use.sum() < min_pixels:
        return None
    src = pixel_grid(*targets.shape[:2])[use].astype(np.float64)
    dst = targets[use].astype(np.float64)
    essential, mask = cv2.findEssentialMat(src, dst, K, cv2.RANSAC, 0.999, threshold)
    if essential is None or essential.shape != (3, 3):
        return None
    _, rotation, translation, mask = cv2.recoverPose(essential, src, dst, K, mask=mask)
    translation = translation[:, 0]

    def rays(points):
        return np.column_stack([(points[:, 0] - cx) / fx, (points[:, 1] - cy) / fy, np.ones(len(points))])

    disparity = triangulate_inverse_depth(rays(src), rays(dst), rotation, translation)
    inlier = (mask[:, 0] > 0) & np.isfinite(disparity) & (disparity > 0)
    if inlier.sum() < min_pixels:
        return None
    new_in_ref = np.eye(4)
    new_in_ref[:3, :3] = rotation.T
    new_in_ref[:3, 3] = -rotation.T @ translation
    return TwoView(new_in_ref, float(np.median(disparity[inlier])), float(inlier.mean()))
