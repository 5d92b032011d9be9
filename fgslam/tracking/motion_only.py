"""Motion-only pose refinement: one camera pose against a keyframe's fixed inverse depths and flow.

Used to place a new keyframe before the window optimisation and to give every non-keyframe a pose.
A 6-DoF Gauss-Newton with Cauchy weights (redescending: a gross flow outlier loses its pull) on at most a
few thousand grid pixels is a few milliseconds in numpy; a GTSAM graph for it would cost more in Python
factor calls than the solve itself.
Tangent order and perturbation follow GTSAM: xi = [omega, v], T <- T * Exp(xi).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors import RobustKernel
from fgslam.geometry import pixel_grid, unproject_inverse_depth


@dataclass
class MotionOnlyResult:
    pose: np.ndarray        # refined T_wc of the target frame
    rms: float              # weighted RMS residual (grid pixels) at the solution
    inliers: int            # pixels with a residual under the robust scale
    converged: bool


def _skew(p: np.ndarray) -> np.ndarray:
    """(N,3) -> (N,3,3) matrices [p]_x with [p]_x w = p x w."""
    z = np.zeros(len(p))
    return np.stack([np.stack([z, -p[:, 2], p[:, 1]], -1),
                     np.stack([p[:, 2], z, -p[:, 0]], -1),
                     np.stack([-p[:, 1], p[:, 0], z], -1)], axis=1)


def refine_pose(pose_ref: np.ndarray, disparity_ref: np.ndarray, targets: np.ndarray, weight: np.ndarray,
                intrinsics, pose_init: np.ndarray, iterations: int = 10, robust: float = 1.0,
                min_pixels: int = 30) -> MotionOnlyResult:
    """Pose of the frame that the reference keyframe's grid pixels flow to (targets in its grid coords).

    Minimises sum_p rho(w_p * |target_p - Proj(T^-1 T_ref X_ref(p))|) over T (camera-to-world), rho the
    Cauchy loss with scale `robust` (grid pixels).
    Fails soft: returns converged=False (pose = best found) if too few pixels constrain it.
    """
    fx, fy, cx, cy = intrinsics
    valid = (disparity_ref > 0) & (weight > 1e-6) & np.isfinite(targets).all(-1)
    if valid.sum() < min_pixels:
        return MotionOnlyResult(pose_init.copy(), float("inf"), 0, False)
    points_ref = unproject_inverse_depth(pixel_grid(*disparity_ref.shape)[valid], disparity_ref[valid], intrinsics)
    points_w = points_ref @ pose_ref[:3, :3].T + pose_ref[:3, 3]
    target, w = targets[valid], weight[valid]
    pose = gtsam.Pose3(pose_init)
    kernel = RobustKernel("cauchy", robust)

    def residuals(p: gtsam.Pose3):
        T = p.matrix()
        pc = (points_w - T[:3, 3]) @ T[:3, :3]           # R^T (X - t)
        z = pc[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        proj = np.stack([fx * pc[:, 0] / zs + cx, fy * pc[:, 1] / zs + cy], -1)
        return pc, zs, front, (target - proj) * w[:, None]

    converged = False
    for _ in range(iterations):
        pc, zs, front, r = residuals(pose)
        norm = np.linalg.norm(r, axis=1)
        irls = kernel.weight(norm) * front
        d_proj = np.zeros((len(pc), 2, 3))
        d_proj[:, 0, 0] = fx / zs
        d_proj[:, 0, 2] = -fx * pc[:, 0] / zs ** 2
        d_proj[:, 1, 1] = fy / zs
        d_proj[:, 1, 2] = -fy * pc[:, 1] / zs ** 2
        d_point = np.concatenate([_skew(pc), -np.broadcast_to(np.eye(3), (len(pc), 3, 3))], axis=2)
        J = -(d_proj @ d_point) * w[:, None, None]                           # d r / d xi, (N,2,6)
        H = np.einsum("n,nai,naj->ij", irls, J, J) + 1e-9 * np.eye(6)
        g = np.einsum("n,nai,na->i", irls, J, r)
        step = -np.linalg.solve(H, g)
        if not np.all(np.isfinite(step)):
            break
        pose = pose.compose(gtsam.Pose3.Expmap(step))
        if np.linalg.norm(step) < 1e-7:
            converged = True
            break
    else:
        converged = True
    _, _, front, r = residuals(pose)
    norm = np.linalg.norm(r, axis=1)
    inliers = int(((norm <= robust) & front).sum())
    rms = float(np.sqrt(np.mean(norm[front] ** 2))) if front.any() else float("inf")
    ok = converged and inliers >= min_pixels and np.isfinite(rms)
    return MotionOnlyResult(pose.matrix(), rms, inliers, ok)
