"""The DSPO monocular prior: prior inverse depth `theta / D_mono + gamma` per pixel of one keyframe."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class MonoPrior:
    """Prior residual `alpha(p) * (d(p) - (theta / mono_depth(p) + gamma))`.

    `alpha = alpha2` on `low_error` pixels (multi-view consistent), `alpha1` elsewhere. `(theta, gamma)` is
    the 2-vector variable at `scale_key`; with `scale_key=None` it is the constant `theta_gamma`.
    Pixels whose `mono_depth` is not finite and positive carry no prior.
    """

    scale_key: int | None
    mono_depth: np.ndarray
    low_error: np.ndarray
    alpha1: float = 0.01
    alpha2: float = 1.0
    theta_gamma: tuple[float, float] = (1.0, 0.0)

    def __post_init__(self):
        self.mono_depth = np.asarray(self.mono_depth, dtype=np.float64)
        self.low_error = np.asarray(self.low_error, dtype=bool)
        if self.mono_depth.ndim != 2:
            raise ValueError(f"MonoPrior.mono_depth must be (H, W), got shape {self.mono_depth.shape}")
        if self.low_error.shape != self.mono_depth.shape:
            raise ValueError(f"MonoPrior.low_error must have shape {self.mono_depth.shape}, "
                             f"got {self.low_error.shape}")
        if not (self.alpha1 >= 0 and self.alpha2 >= 0):
            raise ValueError(f"MonoPrior alphas must be >= 0, got {self.alpha1}, {self.alpha2}")
        theta_gamma = np.asarray(self.theta_gamma, dtype=np.float64)
        if theta_gamma.shape != (2,) or not np.all(np.isfinite(theta_gamma)):
            raise ValueError(f"MonoPrior.theta_gamma must be two finite numbers, got {self.theta_gamma!r}")
        self.theta_gamma = (float(theta_gamma[0]), float(theta_gamma[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return self.mono_depth.shape

    def inverse_mono(self) -> np.ndarray:
        """1 / D_mono, 0 where the mono depth is invalid."""
        ok = np.isfinite(self.mono_depth) & (self.mono_depth > 0)
        return np.where(ok, 1.0 / np.where(ok, self.mono_depth, 1.0), 0.0)

    def alpha(self) -> np.ndarray:
        """Per-pixel residual multiplier, 0 where the mono depth is invalid."""
        ok = np.isfinite(self.mono_depth) & (self.mono_depth > 0)
        return np.where(self.low_error, self.alpha2, self.alpha1) * ok


def init_scale_shift(disparity: np.ndarray, mono_depth: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Least-squares (theta, gamma) with `disparity ~ theta / mono_depth + gamma` on the `mask` pixels."""
    disparity = np.asarray(disparity, dtype=np.float64)
    mono_depth = np.asarray(mono_depth, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if not (disparity.shape == mono_depth.shape == mask.shape):
        raise ValueError(f"init_scale_shift: shapes differ: disparity {disparity.shape}, "
                         f"mono_depth {mono_depth.shape}, mask {mask.shape}")
    ok = mask & np.isfinite(disparity) & np.isfinite(mono_depth) & (mono_depth > 0)
    inv = 1.0 / mono_depth[ok]
    if ok.sum() < 2 or np.ptp(inv) <= 1e-12 * np.abs(inv).max():
        raise ValueError(f"init_scale_shift: need >= 2 masked pixels with distinct mono depths, "
                         f"got {int(ok.sum())}")
    design = np.stack([inv, np.ones_like(inv)], axis=1)
    (theta, gamma), *_ = np.linalg.lstsq(design, disparity[ok], rcond=None)
    return float(theta), float(gamma)
