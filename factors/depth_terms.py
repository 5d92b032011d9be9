"""Per-pixel inverse-depth measurements of one keyframe (a depth camera, a LiDAR scan projected into it)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class DepthTerms:
    """Residual `weight(p) * (d(p) - inverse_depth(p))` on the keyframe's inverse depths d.

    The targets are constants: the terms have no GTSAM variable and enter the `DenseFlowFactor`'s
    per-pixel depth solve and its depth elimination only, as the mono prior does. Pixels with weight 0
    carry no term. Metric targets give the keyframe's depths, and so the poses around them, metric scale.
    """

    inverse_depth: np.ndarray
    weight: np.ndarray

    def __post_init__(self):
        self.inverse_depth = np.asarray(self.inverse_depth, dtype=np.float64)
        self.weight = np.asarray(self.weight, dtype=np.float64)
        if self.inverse_depth.ndim != 2 or self.weight.shape != self.inverse_depth.shape:
            raise ValueError(f"DepthTerms: inverse_depth and weight must be (H, W) of one shape, got "
                             f"{self.inverse_depth.shape} and {self.weight.shape}")
        if not (np.all(np.isfinite(self.weight)) and np.all(self.weight >= 0)):
            raise ValueError("DepthTerms: weights must be finite and >= 0")
        used = self.weight > 0
        if not (np.all(np.isfinite(self.inverse_depth[used])) and np.all(self.inverse_depth[used] > 0)):
            raise ValueError("DepthTerms: inverse depths must be finite and > 0 where the weight is > 0")
        self.inverse_depth = np.where(used, self.inverse_depth, 0.0)

    @property
    def shape(self) -> tuple[int, int]:
        return self.inverse_depth.shape

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.weight))

    @staticmethod
    def combine(terms: list[DepthTerms]) -> DepthTerms | None:
        """One set of terms with the same minimiser and curvature as the sum of `terms` (None for none).
        The sum's constant is lost: combine only terms whose cost need not be compared with the sum's."""
        if not terms:
            return None
        if len(terms) == 1:
            return terms[0]
        w2 = sum(t.weight ** 2 for t in terms)
        safe = np.where(w2 > 0, w2, 1.0)
        target = sum(t.weight ** 2 * t.inverse_depth for t in terms) / safe
        return DepthTerms(np.where(w2 > 0, target, 0.0), np.sqrt(w2))
