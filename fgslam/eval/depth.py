"""Depth-map errors against GT depth, and least-squares scale / scale+shift fits.

Monocular depth (rendered, proxy or a mono prior) has an arbitrary scale, so errors are taken after a
scale: the global one from the trajectory's Sim(3) alignment (the protocol in DESIGN), or one fitted to
the map itself with `fit_scale` / `fit_scale_shift` (mono-prior benchmarks; those fits also serve in
inverse-depth space, they only see two arrays). Valid GT pixels are finite and > 0 (0 = no reading).
Estimated depth is scored on every valid GT pixel, holes included: a render that leaves a pixel empty
(depth 0) is charged the full GT depth there rather than being excused.
"""

from __future__ import annotations

import numpy as np


def valid_gt_mask(gt: np.ndarray) -> np.ndarray:
    """Pixels with a GT reading: finite and > 0."""
    gt = np.asarray(gt)
    return np.isfinite(gt) & (gt > 0)


def depth_l1(est: np.ndarray, gt: np.ndarray, scale: float = 1.0) -> float:
    """Mean |scale * est - gt| in GT units (metres) over valid GT pixels."""
    est, gt, valid = _check_pair(est, gt)
    return float(np.mean(np.abs(scale * est[valid] - gt[valid])))


def fit_scale(x: np.ndarray, y: np.ndarray, mask: np.ndarray | None = None) -> float:
    """`argmin_s sum (s x - y)^2` over `mask` (default: both finite and y > 0)."""
    x, y = _fit_samples(x, y, mask)
    denom = float(x @ x)
    if denom == 0.0:
        raise ValueError("fit_scale: the estimate is zero on every fitted pixel, no scale fits")
    return float(x @ y) / denom


def fit_scale_shift(x: np.ndarray, y: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, float]:
    """`argmin_(s, t) sum (s x + t - y)^2` over `mask` (default: both finite and y > 0)."""
    x, y = _fit_samples(x, y, mask)
    if len(x) < 2 or np.ptp(x) == 0.0:
        raise ValueError("fit_scale_shift: needs at least two distinct estimate values on the fitted pixels")
    design = np.stack([x, np.ones_like(x)], axis=1)
    (scale, shift), *_ = np.linalg.lstsq(design, y, rcond=None)
    return float(scale), float(shift)


def _check_pair(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape:
        raise ValueError(f"estimated depth {est.shape} and GT depth {gt.shape} must have the same shape")
    valid = valid_gt_mask(gt)
    if not valid.any():
        raise ValueError("GT depth has no valid pixel (all 0 or non-finite)")
    if not np.isfinite(est[valid]).all():
        raise ValueError("estimated depth is not finite on some valid GT pixels")
    return est, gt, valid


def _fit_samples(x: np.ndarray, y: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"fit: arrays must have the same shape, got {x.shape} and {y.shape}")
    mask = np.isfinite(x) & valid_gt_mask(y) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != x.shape:
        raise ValueError(f"fit: mask shape {mask.shape} differs from the data's {x.shape}")
    if not mask.any():
        raise ValueError("fit: no pixel to fit (mask empty)")
    if not (np.isfinite(x[mask]).all() and np.isfinite(y[mask]).all()):
        raise ValueError("fit: non-finite values inside the mask")
    return x[mask], y[mask]
