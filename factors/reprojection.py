"""Vectorised flow reprojection residuals of one source keyframe against all of its out-edges.

Residual for edge (i, j) and pixel p: `r = w * (target - Proj(T_ji * (K^-1 [p; 1] / d(p))))`, with
`T_ji = T_wj^-1 T_wi`. Points are kept in the homogeneous form `d * X_j = R_ji K^-1 [p; 1] + t_ji d`, whose
rotated rays `R_ji K^-1 [p; 1]` do not depend on depth: a depth iteration only redoes cheap per-pixel
arithmetic. Arrays are laid out (edge, component, pixel) so that every operation covers all edges at once.

Jacobians are w.r.t. GTSAM right-perturbation tangents `[omega, v]` of T_wj, and w.r.t. d; the tangent of
T_wi follows as `J_i = -J_j Ad(T_ji)` since `T_j^-1 T_i Exp(xi) = Exp(Ad(T_ji) xi) T_ji`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Inverse depths are kept >= this fraction of the keyframe's initial median (points at most 1000x the
# median depth away): a fit that wants a point "beyond infinity" stops there instead of flipping behind.
MIN_DISPARITY_RATIO = 1e-3
# ... and <= this multiple of it (points at least 1/1000 of the median depth away). A pixel whose flow
# is best explained by a point at camera i's centre (a target near the epipole) otherwise doubles its
# inverse depth every iteration: TUM fr1/rpy reached 5e31, which wrecked the mean-depth normalisation.
MAX_DISPARITY_RATIO = 1e3


@dataclass
class FlowEdge:
    """Observations of keyframe i's grid pixels in keyframe `j_key`.

    `target` (H, W, 2): pixel coordinates (x, y) in keyframe j, on the same grid as keyframe i.
    `weight` (H, W) or (H, W, 2) >= 0: residual multiplier (information = weight^2). Non-finite targets
    are ignored (their weight is set to 0).
    """

    j_key: int
    target: np.ndarray
    weight: np.ndarray

    def __post_init__(self):
        self.target = np.asarray(self.target, dtype=np.float64)
        weight = np.asarray(self.weight, dtype=np.float64)
        if self.target.ndim != 3 or self.target.shape[2] != 2:
            raise ValueError(f"FlowEdge(j_key={self.j_key}).target must be (H, W, 2), got {self.target.shape}")
        if weight.shape == self.target.shape[:2]:
            weight = np.repeat(weight[:, :, None], 2, axis=2)
        if weight.shape != self.target.shape:
            raise ValueError(f"FlowEdge(j_key={self.j_key}).weight must be (H, W) or (H, W, 2) matching "
                             f"target {self.target.shape}, got {np.shape(self.weight)}")
        if np.any(~np.isfinite(weight)) or np.any(weight < 0):
            raise ValueError(f"FlowEdge(j_key={self.j_key}).weight must be finite and >= 0")
        bad = ~np.all(np.isfinite(self.target), axis=2)
        self.weight = np.where(bad[:, :, None], 0.0, weight)
        self.target = np.where(bad[:, :, None], 0.0, self.target)

    @property
    def shape(self) -> tuple[int, int]:
        return self.target.shape[:2]


def inside_image(target: np.ndarray, shape) -> np.ndarray:
    """Whether pixel coordinates (..., 2, P) lie on the (H, W) image, pixel centres at integers."""
    height, width = shape
    return ((target[..., 0, :] > -0.5) & (target[..., 0, :] < width - 0.5)
            & (target[..., 1, :] > -0.5) & (target[..., 1, :] < height - 0.5))


def pixel_rays(intrinsics, shape) -> np.ndarray:
    """(3, H*W) rays K^-1 [u, v, 1] of the grid pixels, row-major."""
    fx, fy, cx, cy = intrinsics
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    return np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(u.size)])


class FlowBundle:
    """The out-edges of one keyframe as (E, 2, P) arrays, with residuals and Jacobians for given poses.

    A pixel is valid for an edge when its weight is > 0, its target lies inside the image and its point
    lies more than `near_depth` in front of camera j; invalid pixels have zero residual and Jacobian.
    Validity deliberately does not depend on where the point currently projects: a depth solve could
    otherwise "explain" an observation by pushing its prediction out of the image.

    `terms` is the readable, vectorised definition; DenseFlowFactor runs the fused kernels of
    kernels.py, which tests/test_factors.py checks against it.
    """

    def __init__(self, edges: list[FlowEdge], intrinsics, shape: tuple[int, int], near_depth: float):
        self.fx, self.fy, self.cx, self.cy = (float(c) for c in intrinsics)
        self.shape = shape
        self.near_depth = near_depth
        self.rays = pixel_rays(intrinsics, shape)
        self.target = np.stack([e.target.reshape(-1, 2).T for e in edges])   # (E, 2, P)
        self.weight = np.stack([e.weight.reshape(-1, 2).T for e in edges])   # (E, 2, P)
        self.weight *= inside_image(self.target, shape)[:, None]
        self.observed = np.any(self.weight > 0, axis=1)                       # (E, P)

    def rotate_rays(self, R: np.ndarray) -> np.ndarray:
        """(E, 3, P) rays rotated into each camera j, R: (E, 3, 3) rotations R_ji."""
        return R @ self.rays

    def terms(self, q: np.ndarray, t: np.ndarray, d: np.ndarray, pose_jacobians: bool):
        """Residuals r (E, 2, P), depth Jacobians (E, 2, P) and, if asked, pose-j Jacobians (E, 6, 2, P).

        q: rotated rays from `rotate_rays`, t: (E, 3) translations t_ji, d: (P,) inverse depths > 0.
        """
        t = t[:, :, None]
        xh = q[:, 0] + t[:, 0] * d
        yh = q[:, 1] + t[:, 1] * d
        zh = q[:, 2] + t[:, 2] * d                        # = d * Z_j
        valid = self.observed & (zh > self.near_depth * d)
        izh = np.divide(1.0, zh, out=np.zeros_like(zh), where=valid)
        x = xh * izh
        y = yh * izh
        u = self.fx * x + self.cx
        v = self.fy * y + self.cy
        wu = self.weight[:, 0] * valid
        wv = self.weight[:, 1] * valid
        r = np.stack([wu * (self.target[:, 0] - u), wv * (self.target[:, 1] - v)], axis=1)
        fu = wu * self.fx
        fv = wv * self.fy
        jd = np.stack([-fu * (t[:, 0] - x * t[:, 2]) * izh, -fv * (t[:, 1] - y * t[:, 2]) * izh], axis=1)
        if not pose_jacobians:
            return r, jd
        izt = d * izh                                      # 1 / Z_j
        xy = x * y
        jj = np.zeros((q.shape[0], 6, 2, q.shape[2]))
        jj[:, 0, 0] = -fu * xy
        jj[:, 1, 0] = fu * (1.0 + x * x)
        jj[:, 2, 0] = -fu * y
        jj[:, 3, 0] = fu * izt
        jj[:, 5, 0] = -fu * x * izt
        jj[:, 0, 1] = -fv * (1.0 + y * y)
        jj[:, 1, 1] = fv * xy
        jj[:, 2, 1] = fv * x
        jj[:, 4, 1] = fv * izt
        jj[:, 5, 1] = -fv * y * izt
        return r, jd, jj
