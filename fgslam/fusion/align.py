"""Local alignment of the monocular prior to the trusted multi-view depth (a smooth scale field).

DSPO aligns the prior with one (theta, gamma) per keyframe. That removes the prior's unknown global
scale and shift but not its low-frequency warp (a network's depth is right in shape, wrong by a
slowly varying factor), so where the multi-view depth is inconsistent and the prior takes over, it
is off by that warp. Here the prior is rescaled by a smooth per-pixel factor fitted to the
multi-view depth on the pixels that enough neighbours confirm, so that the prior replacing an
inconsistent pixel is right for its neighbourhood. On the synthetic scene with the simulated
prior (bench/fusion.py) the prior's low-frequency error is about half its error; this alignment
cuts the prior's own L1 by about 40% (34% on pixels no neighbour confirms), which matters more for
the proxy depth than the choice of blend weights.

The factor is exp(c), c a smooth field of the log-ratio r = log(D_mv / D_mono) on trusted pixels,
built by coarse-to-fine normalised convolution: the coarsest level is the trusted pixels' mean r
(a global rescale), and each finer level (Gaussian sigma = fraction * width) is
    c_s = (G_s * (w r) + SUPPORT * c_coarser) / (G_s * w + SUPPORT),
so a neighbourhood follows its own trusted pixels once they cover about SUPPORT of it and falls
back to the coarser estimate where they are sparse. A multiplicative correction keeps depth
positive and matches the prior's error model (relative, in inverse depth). Normalised convolution
was chosen over a regularised grid least squares because it gives the same kind of field (smooth,
data-driven where supported, coarser elsewhere) in closed form with a few OpenCV blurs.
"""
from __future__ import annotations

import cv2
import numpy as np

SCALES = (1 / 4, 1 / 16, 1 / 64)   # Gaussian sigmas of the levels, fractions of the image width
SUPPORT = 0.05                      # share of trusted pixels at which a level follows its own data


def local_scale_field(mv_depth: np.ndarray, mono_depth: np.ndarray, trusted: np.ndarray,
                      scales=SCALES, support: float = SUPPORT) -> np.ndarray:
    """Log-scale correction c (H, W) with mono * exp(c) ~ mv near trusted pixels (0 without any)."""
    use = trusted & (mv_depth > 0) & (mono_depth > 0)
    if not use.any():
        return np.zeros(mv_depth.shape)
    ratio = np.zeros(mv_depth.shape)
    ratio[use] = np.log(mv_depth[use] / mono_depth[use])
    weight = use.astype(np.float64)
    field = np.full(mv_depth.shape, ratio[use].mean())
    width = mv_depth.shape[1]
    for fraction in scales:
        sigma = fraction * width
        num = cv2.GaussianBlur(weight * ratio, (0, 0), sigma)
        den = cv2.GaussianBlur(weight, (0, 0), sigma)
        field = (num + support * field) / (den + support)
    return field


def locally_aligned(mono_depth: np.ndarray, mv_depth: np.ndarray, trusted: np.ndarray) -> np.ndarray:
    """The (globally aligned) prior depth rescaled by `local_scale_field`; 0 stays invalid."""
    field = local_scale_field(mv_depth, mono_depth, trusted)
    return np.where(mono_depth > 0, mono_depth * np.exp(field), 0.0).astype(np.float32)
