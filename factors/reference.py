"""Explicit reference formulation of DenseFlowFactor, the test oracle.

Depths are GTSAM Vector variables in chunks of `chunk` pixels; every (edge, chunk) pair is one
CustomFactor and every chunk with a mono prior one more. The residuals are the same as DenseFlowFactor's,
written out plainly with point-space chain rules (no homogeneous tricks, no adjoint shortcut) so that
the two implementations check each other. As in DenseFlowFactor, an inverse depth below the lower
bound acts as the bound (flat cost there). Robust kernels use the exact-cost form per pixel: residual
scaled to `sqrt(2 rho(s)) / s`, Jacobian to `rho'(s) / sqrt(2 rho(s))`, which keeps the cost rho and the
gradient rho'(s) / s * J^T r exact. Slow by design: it is for tests and the benchmark baseline.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from .prior import MonoPrior
from .reprojection import MAX_DISPARITY_RATIO, MIN_DISPARITY_RATIO, FlowEdge, pixel_rays
from .robust import RobustKernel


@dataclass
class ReferenceGraph:
    graph: gtsam.NonlinearFactorGraph     # flow and prior factors (poses and scale are the caller's)
    initial: gtsam.Values                 # the depth chunks' initial values
    depth_keys: list[int]
    shape: tuple[int, int]

    def disparity(self, values: gtsam.Values) -> np.ndarray:
        return np.concatenate([values.atVector(k) for k in self.depth_keys]).reshape(self.shape)


def _skew(x: np.ndarray) -> np.ndarray:
    """(n, 3, 3) cross-product matrices of (n, 3) vectors."""
    out = np.zeros((len(x), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -x[:, 2], x[:, 1], -x[:, 0]
    return out - out.transpose(0, 2, 1)


def _pose(values, fixed, key):
    return fixed[key] if key in fixed else values.atPose3(key)


def _robust_scales(robust: RobustKernel | None, r: np.ndarray):
    """Per-pixel factors (residual, Jacobian) of the exact-cost robust form; ones without a kernel."""
    if robust is None:
        return np.ones(len(r)), np.ones(len(r))
    s = np.linalg.norm(r, axis=1)
    small = s < 1e-12
    root = np.sqrt(2.0 * robust.loss(s))
    residual_scale = np.where(small, 1.0, root / np.where(small, 1.0, s))
    jacobian_scale = np.where(small, 1.0, robust.weight(s) * s / np.where(small, 1.0, root))
    return residual_scale, jacobian_scale


def _flow_factor(i_key, j_key, depth_key, rays, target, weight, intrinsics, shape, near, bounds,
                 fixed, robust):
    fx, fy, cx, cy = intrinsics
    keys = [k for k in (i_key, j_key) if k not in fixed] + [depth_key]
    height, width = shape
    target_inside = ((target[:, 0] > -0.5) & (target[:, 0] < width - 0.5)
                     & (target[:, 1] > -0.5) & (target[:, 1] < height - 0.5))

    def error(_factor, values, jacobians):
        pose_i, pose_j = _pose(values, fixed, i_key), _pose(values, fixed, j_key)
        value = values.atVector(depth_key)
        free = (value > bounds[0]) & (value < bounds[1])         # beyond a bound d acts as the bound
        d = np.clip(value, *bounds)
        relative = pose_j.between(pose_i)                        # T_j^-1 T_i
        rot, t = relative.rotation().matrix(), relative.translation()
        x_i = (rays / d).T                                       # (n, 3) points in camera i
        x_j = x_i @ rot.T + t                                    # (n, 3) points in camera j
        z = x_j[:, 2]
        valid = np.any(weight > 0, axis=1) & (z > near) & target_inside
        z_safe = np.where(valid, z, 1.0)
        proj = np.stack([fx * x_j[:, 0] / z_safe + cx, fy * x_j[:, 1] / z_safe + cy], axis=1)
        w = weight * valid[:, None]
        r = w * (target - np.where(valid[:, None], proj, 0.0))
        residual_scale, jacobian_scale = _robust_scales(robust, r)
        if jacobians is not None:
            dproj = np.zeros((len(d), 2, 3))                     # d proj / d X_j
            dproj[:, 0, 0] = fx / z_safe
            dproj[:, 0, 2] = -fx * x_j[:, 0] / z_safe ** 2
            dproj[:, 1, 1] = fy / z_safe
            dproj[:, 1, 2] = -fy * x_j[:, 1] / z_safe ** 2
            dr_dx = -(w * jacobian_scale[:, None])[:, :, None] * dproj      # d r / d X_j
            eye = np.broadcast_to(np.eye(3), (len(d), 3, 3))
            d_xi_i = rot @ np.concatenate([-_skew(x_i), eye], axis=2)     # X_j(T_i Exp(xi))
            d_xi_j = np.concatenate([_skew(x_j), -eye], axis=2)           # X_j(T_j Exp(xi))
            d_depth = -(x_i / d[:, None]) @ rot.T * free[:, None]         # d X_j / d d
            blocks = {i_key: dr_dx @ d_xi_i, j_key: dr_dx @ d_xi_j}
            index = 0
            for key in (i_key, j_key):
                if key not in fixed:
                    jacobians[index] = blocks[key].reshape(-1, 6)
                    index += 1
            depth_jacobian = np.zeros((len(d), 2, len(d)))
            depth_jacobian[np.arange(len(d)), :, np.arange(len(d))] = np.einsum("nab,nb->na", dr_dx, d_depth)
            jacobians[index] = depth_jacobian.reshape(-1, len(d))
        return (r * residual_scale[:, None]).ravel()

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * len(rays[0])), keys, error)


def _prior_factor(depth_key, prior: MonoPrior, alpha, inverse_mono):
    keys = [depth_key] + ([prior.scale_key] if prior.scale_key is not None else [])

    def error(_factor, values, jacobians):
        theta, gamma = (values.atVector(prior.scale_key) if prior.scale_key is not None else prior.theta_gamma)
        d = values.atVector(depth_key)
        if jacobians is not None:
            jacobians[0] = np.diag(alpha)
            if prior.scale_key is not None:
                jacobians[1] = np.stack([-alpha * inverse_mono, -alpha], axis=1)
        return alpha * (d - (theta * inverse_mono + gamma))

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(alpha)), keys, error)


def build_reference_graph(pose_key_i: int, edges: list[FlowEdge], intrinsics, disparity: np.ndarray,
                          prior: MonoPrior | None = None, robust: RobustKernel | None = None,
                          fixed_poses: dict[int, gtsam.Pose3] | None = None, *, first_depth_key: int,
                          chunk: int = 64, near_ratio: float = 1e-2) -> ReferenceGraph:
    """The explicit graph for the same inputs as DenseFlowFactor; depth chunk c has key first_depth_key + c."""
    disparity = np.asarray(disparity, dtype=np.float64)
    shape = disparity.shape
    fixed = dict(fixed_poses or {})
    rays = pixel_rays(intrinsics, shape)
    near = near_ratio / float(np.median(disparity))
    bounds = (MIN_DISPARITY_RATIO * float(np.median(disparity)), MAX_DISPARITY_RATIO * float(np.median(disparity)))
    flat = disparity.ravel()
    graph, initial, depth_keys = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
    for c, start in enumerate(range(0, flat.size, chunk)):
        pixels = slice(start, min(start + chunk, flat.size))
        depth_key = first_depth_key + c
        depth_keys.append(depth_key)
        initial.insert(depth_key, flat[pixels].copy())
        for edge in edges:
            graph.add(_flow_factor(pose_key_i, edge.j_key, depth_key, rays[:, pixels],
                                   edge.target.reshape(-1, 2)[pixels], edge.weight.reshape(-1, 2)[pixels],
                                   intrinsics, shape, near, bounds, fixed, robust))
        if prior is not None:
            graph.add(_prior_factor(depth_key, prior, prior.alpha().ravel()[pixels],
                                    prior.inverse_mono().ravel()[pixels]))
    return ReferenceGraph(graph, initial, depth_keys, shape)
