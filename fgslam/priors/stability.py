"""Temporal stability of a monocular prior: do neighbouring keyframes' priors agree in 3-D?

The paper judges monocular priors by temporal consistency; the fusion module uses this map to
see where the prior of keyframe i is confirmed by keyframe j's prior.
"""
from __future__ import annotations

import cv2
import numpy as np


def _median_scale(prior: np.ndarray, reference: np.ndarray, name: str) -> np.ndarray:
    valid = (reference > 0) & (prior > 0) & np.isfinite(reference) & np.isfinite(prior)
    if valid.sum() < 10:
        raise ValueError(f"{name}: fewer than 10 pixels to scale-align the prior to its reference")
    return prior * np.float32(np.median(reference[valid] / prior[valid]))


def temporal_stability(depth_i: np.ndarray, depth_j: np.ndarray, T_wi: np.ndarray,
                       T_wj: np.ndarray, intrinsics, reference_i: np.ndarray | None = None,
                       reference_j: np.ndarray | None = None, tol: float = 0.05
                       ) -> tuple[np.ndarray, float]:
    """Agreement of prior depth i with prior depth j after reprojecting i into j.

    depth_i, depth_j: (H, W) positive prior depths (PriorOutput.depth()). They are scale-aligned
    (median ratio) to `reference_i` / `reference_j` when given: depths in the poses' units, such
    as the tracker's depths or GT, 0 where unknown. Without references the priors must already
    be in the poses' units (e.g. after the DSPO scale/shift). Each pixel of i is back-projected
    with i's aligned depth, moved into camera j (T_wc poses, 4x4) and compared with j's aligned
    depth at the (nearest) pixel it lands on: it agrees when |D_j - z_ij| < tol * z_ij.

    Returns the (H, W) float32 map - 1 agrees, 0 disagrees, NaN not comparable (behind camera j,
    outside its image, or invalid) - and the share of comparable pixels that agree (NaN if none).
    """
    depth_i = np.asarray(depth_i, dtype=np.float32)
    depth_j = np.asarray(depth_j, dtype=np.float32)
    if depth_i.shape != depth_j.shape or depth_i.ndim != 2:
        raise ValueError(f"depth_i {depth_i.shape} and depth_j {depth_j.shape} must be equal (H, W)")
    if reference_i is not None:
        depth_i = _median_scale(depth_i, np.asarray(reference_i, np.float32), "reference_i")
    if reference_j is not None:
        depth_j = _median_scale(depth_j, np.asarray(reference_j, np.float32), "reference_j")
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    h, w = depth_i.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = depth_i.astype(np.float64)
    pts_i = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    T_ji = np.linalg.inv(np.asarray(T_wj, np.float64)) @ np.asarray(T_wi, np.float64)
    pts_j = pts_i @ T_ji[:3, :3].T + T_ji[:3, 3]
    zj = pts_j[..., 2]
    front = zj > 1e-9
    safe = np.where(front, zj, 1.0)
    uj = fx * pts_j[..., 0] / safe + cx
    vj = fy * pts_j[..., 1] / safe + cy
    inside = front & (uj >= -0.5) & (uj <= w - 0.5) & (vj >= -0.5) & (vj <= h - 0.5)
    sampled = cv2.remap(depth_j, np.where(inside, uj, -1).astype(np.float32),
                        np.where(inside, vj, -1).astype(np.float32), cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    comparable = inside & (sampled > 0) & (depth_i > 0) & np.isfinite(sampled)
    agree = np.abs(sampled - zj) < tol * zj
    out = np.where(comparable, agree.astype(np.float32), np.float32(np.nan)).astype(np.float32)
    score = float(np.nanmean(out)) if comparable.any() else float("nan")
    return out, score
