"""Scale+shift alignment of a relative prior to reference depth, and the usual depth errors.

A relative prior is only defined up to scale and shift in the space it declares (`depth` or
`disparity`), so alignment is a 2-parameter least-squares fit in that space; errors are then
measured on depth. Used by the benchmark, the simulated prior's self-check and the stability
measure.
"""
from __future__ import annotations

import numpy as np


def fit_scale_shift(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares (s, t) minimising ||s * x + t - y||^2 over the given samples."""
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.size < 2:
        raise ValueError(f"scale+shift fit needs at least 2 samples, got {x.size}")
    a = np.stack([x, np.ones_like(x)], axis=1)
    (s, t), *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(s), float(t)


def align_to_depth(value: np.ndarray, kind: str, gt_depth: np.ndarray,
                   mask: np.ndarray | None = None) -> np.ndarray:
    """Depth from `value` after a scale+shift fit to `gt_depth` in the space `kind` names.

    `disparity` values are fitted to 1/gt_depth, `depth` values to gt_depth. The aligned depth is
    clipped to the reference's range on the mask, as depth benchmarks cap predictions at the
    sensor range; this also keeps disparities that the shift pushed below zero finite.
    """
    valid = (gt_depth > 0) & np.isfinite(value)
    if mask is not None:
        valid &= mask
    if valid.sum() < 2:
        raise ValueError("alignment needs at least 2 pixels with reference depth")
    gt = gt_depth[valid].astype(np.float64)
    if kind == "disparity":
        s, t = fit_scale_shift(value[valid], 1.0 / gt)
        aligned_disp = np.clip(s * value.astype(np.float64) + t, 1.0 / gt.max(), 1.0 / gt.min())
        return (1.0 / aligned_disp).astype(np.float32)
    if kind == "depth":
        s, t = fit_scale_shift(value[valid], gt)
        return np.clip(s * value.astype(np.float64) + t, gt.min(), gt.max()).astype(np.float32)
    raise ValueError(f"alignment space must be 'depth' or 'disparity', got {kind!r}")


def depth_errors(pred: np.ndarray, gt_depth: np.ndarray) -> dict[str, float]:
    """abs-rel = mean |pred - gt| / gt and delta1 = share with max(pred/gt, gt/pred) < 1.25."""
    valid = gt_depth > 0
    p = pred[valid].astype(np.float64)
    g = gt_depth[valid].astype(np.float64)
    ratio = np.maximum(p / g, g / p)
    return {"absrel": float(np.mean(np.abs(p - g) / g)), "delta1": float(np.mean(ratio < 1.25))}


def best_constant_depth(gt_depth: np.ndarray) -> float:
    """The constant c minimising abs-rel: the median of gt weighted by 1/gt.

    The trivial baseline a prior must beat (sum |c - g| / g is piecewise linear in c with
    slope sum(sign(c - g) / g), so the optimum is the 1/g-weighted median).
    """
    g = np.sort(gt_depth[gt_depth > 0].astype(np.float64))
    if g.size == 0:
        raise ValueError("no valid reference depth for the constant baseline")
    w = np.cumsum(1.0 / g)
    return float(g[np.searchsorted(w, 0.5 * w[-1])])
