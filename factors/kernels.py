"""Fused numba kernels for DenseFlowFactor's two hot loops: the per-pixel depth solve and the reduction
of its linearisation.

Why our own kernels: the vectorised numpy form (`FlowBundle.terms`, kept as the readable reference the
tests compare these against) spends its time on array temporaries, not arithmetic: on the tracker's
grids (~1200 pixels, 2-8 edges) one depth iteration is ~30 small numpy calls. Here each pixel iterates
in registers and stops on its own convergence, and the linearisation accumulates the per-edge 6x6
blocks without materialising the (E, 6, 2, P) pose Jacobians. Single-threaded: GTSAM calls factors one
at a time and the machine's cores are better spent elsewhere.

Residual, Jacobians, validity and the robust IRLS weights are exactly those of `FlowBundle.terms` and
`RobustKernel` (reprojection.py, robust.py); `robust_arguments` maps a kernel to the code used here.
"""
from __future__ import annotations

import numpy as np
from numba import njit

ROBUST_CODES = {None: 0, "huber": 1, "cauchy": 2}


def robust_arguments(robust) -> tuple[int, float]:
    """(code, threshold) the kernels take for a `RobustKernel` or None (plain least squares)."""
    return (ROBUST_CODES[None], 1.0) if robust is None else (ROBUST_CODES[robust.kind], float(robust.threshold))


@njit(cache=True, nogil=True)
def _irls(code, threshold, s):
    """(IRLS weight rho'(s)/s, loss rho(s)) of a residual norm s (code 0: plain least squares)."""
    if code == 1:
        if s <= threshold:
            return 1.0, 0.5 * s * s
        return threshold / s, threshold * s - 0.5 * threshold * threshold
    if code == 2:
        ratio = s / threshold
        return 1.0 / (1.0 + ratio * ratio), 0.5 * threshold * threshold * np.log1p(ratio * ratio)
    return 1.0, 0.5 * s * s


@njit(cache=True, nogil=True)
def _rotate_rays(rot, rays):
    """(E, 3, P) rays rotated into each camera j: R_ji K^-1 [p; 1]."""
    q = np.empty((rot.shape[0], 3, rays.shape[1]))
    for e in range(rot.shape[0]):
        for c in range(3):
            for p in range(rays.shape[1]):
                q[e, c, p] = rot[e, c, 0] * rays[0, p] + rot[e, c, 1] * rays[1, p] + rot[e, c, 2] * rays[2, p]
    return q


@njit(cache=True, nogil=True)
def _observation(q, t, target, weight, observed, intrinsics, near_depth, e, p, d):
    """Weighted residual (ru, rv), depth Jacobian (ju, jv) and the projection (x, y, 1/Z_j, fu, fv) of
    pixel p on edge e at inverse depth d; `valid` False means the observation contributes nothing."""
    if not observed[e, p]:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    zh = q[e, 2, p] + t[e, 2] * d
    if not zh > near_depth * d:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    izh = 1.0 / zh
    x = (q[e, 0, p] + t[e, 0] * d) * izh
    y = (q[e, 1, p] + t[e, 1] * d) * izh
    wu, wv = weight[e, 0, p], weight[e, 1, p]
    ru = wu * (target[e, 0, p] - (fx * x + cx))
    rv = wv * (target[e, 1, p] - (fy * y + cy))
    fu, fv = wu * fx, wv * fy
    ju = -fu * (t[e, 0] - x * t[e, 2]) * izh
    jv = -fv * (t[e, 1] - y * t[e, 2]) * izh
    return True, ru, rv, ju, jv, x, y, d * izh, fu, fv


@njit(cache=True, nogil=True)
def solve_depths(rot, rays, t, d0, target, weight, observed, intrinsics, near_depth, robust_code, threshold,
                 prior_d, alpha2, min_disparity, max_disparity, iterations, tolerance):
    """Per-pixel 1-D Gauss-Newton (IRLS) on the inverse depths; returns (d, H_dd, cost).

    rot (E, 3, 3) rotations R_ji, rays (3, P) K^-1 [p; 1], t (E, 3) translations t_ji, d0 (P,) warm start;
    prior_d / alpha2 (P,), or empty arrays for no prior. Each step is clamped to
    [max(d/2, min_disparity), min(2d, max_disparity)]; a pixel stops when its step is below `tolerance * d`
    or after `iterations` evaluations, keeping the depth it was last evaluated at, so that the returned
    information and cost belong to the returned depths.
    """
    num_edges, num_pixels = rot.shape[0], rays.shape[1]
    q = _rotate_rays(rot, rays)
    has_prior = prior_d.size > 0
    d_out = np.empty(num_pixels)
    information = np.empty(num_pixels)
    cost = 0.0
    for p in range(num_pixels):
        d = d0[p]
        for iteration in range(iterations):
            hdd, gd, pixel_cost = 0.0, 0.0, 0.0
            for e in range(num_edges):
                valid, ru, rv, ju, jv, _x, _y, _izt, _fu, _fv = _observation(
                    q, t, target, weight, observed, intrinsics, near_depth, e, p, d)
                if not valid:
                    continue
                w, loss = _irls(robust_code, threshold, np.sqrt(ru * ru + rv * rv))
                hdd += w * (ju * ju + jv * jv)
                gd += w * (ju * ru + jv * rv)
                pixel_cost += loss
            if has_prior:
                residual = d - prior_d[p]
                hdd += alpha2[p]
                gd += alpha2[p] * residual
                pixel_cost += 0.5 * alpha2[p] * residual * residual
            step = -gd / hdd if hdd > 0.0 else 0.0
            new_d = min(max(d + step, max(0.5 * d, min_disparity)), min(2.0 * d, max_disparity))
            if iteration == iterations - 1 or abs(new_d - d) <= tolerance * d:
                break
            d = new_d
        d_out[p] = d
        information[p] = hdd
        cost += pixel_cost
    return d_out, information, cost


@njit(cache=True, nogil=True)
def linear_blocks(rot, rays, t, d, target, weight, observed, intrinsics, near_depth, robust_code, threshold):
    """The flow terms of the Gauss-Newton system at depths d (robust weights included):
    H_jj (E, 6, 6) and g_j (E, 6) of each pose j, the pose-depth couplings B_j (E, 6, P), and the
    depth diagonal H_dd (P,) and gradient g_d (P,)."""
    num_edges, num_pixels = rot.shape[0], rays.shape[1]
    q = _rotate_rays(rot, rays)
    h_jj = np.zeros((num_edges, 6, 6))
    g_j = np.zeros((num_edges, 6))
    b_j = np.zeros((num_edges, 6, num_pixels))
    hdd = np.zeros(num_pixels)
    gd = np.zeros(num_pixels)
    ju_pose = np.zeros(6)
    jv_pose = np.zeros(6)
    for e in range(num_edges):
        for p in range(num_pixels):
            valid, ru, rv, ju, jv, x, y, izt, fu, fv = _observation(
                q, t, target, weight, observed, intrinsics, near_depth, e, p, d[p])
            if not valid:
                continue
            w, _loss = _irls(robust_code, threshold, np.sqrt(ru * ru + rv * rv))
            ju_pose[0], ju_pose[1], ju_pose[2] = -fu * x * y, fu * (1.0 + x * x), -fu * y
            ju_pose[3], ju_pose[4], ju_pose[5] = fu * izt, 0.0, -fu * x * izt
            jv_pose[0], jv_pose[1], jv_pose[2] = -fv * (1.0 + y * y), fv * x * y, fv * x
            jv_pose[3], jv_pose[4], jv_pose[5] = 0.0, fv * izt, -fv * y * izt
            for a in range(6):
                wu_a, wv_a = w * ju_pose[a], w * jv_pose[a]
                g_j[e, a] += wu_a * ru + wv_a * rv
                b_j[e, a, p] = wu_a * ju + wv_a * jv
                for b in range(a, 6):
                    h_jj[e, a, b] += wu_a * ju_pose[b] + wv_a * jv_pose[b]
            hdd[p] += w * (ju * ju + jv * jv)
            gd[p] += w * (ju * ru + jv * rv)
        for a in range(6):
            for b in range(a):
                h_jj[e, a, b] = h_jj[e, b, a]
    return h_jj, g_j, b_j, hdd, gd
