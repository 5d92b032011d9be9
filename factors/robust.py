"""Per-observation robust kernels for the dense factors.

GTSAM's robust noise models act on a factor's whole residual vector; a dense factor holds thousands of
observations, so the kernel is applied here per (edge, pixel) 2-vector of weighted flow residuals and
enters the Gauss-Newton system as IRLS weights computed from the current residuals.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("huber", "cauchy")


@dataclass(frozen=True)
class RobustKernel:
    """`kind` is 'huber' or 'cauchy'; `threshold` is in the units of the weighted residual norm."""

    kind: str
    threshold: float

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"RobustKernel.kind must be one of {KINDS}, got {self.kind!r}")
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f"RobustKernel.threshold must be a positive number, got {self.threshold!r}")

    def loss(self, s: np.ndarray) -> np.ndarray:
        """rho(s) for residual norms s >= 0; rho(s) ~ s^2 / 2 near zero."""
        k = self.threshold
        if self.kind == "huber":
            return np.where(s <= k, 0.5 * s * s, k * s - 0.5 * k * k)
        return 0.5 * k * k * np.log1p((s / k) ** 2)

    def weight(self, s: np.ndarray) -> np.ndarray:
        """IRLS weight rho'(s) / s, so that the cost gradient is weight * J^T r."""
        k = self.threshold
        if self.kind == "huber":
            return np.where(s <= k, 1.0, k / np.maximum(s, k))
        return 1.0 / (1.0 + (s / k) ** 2)

