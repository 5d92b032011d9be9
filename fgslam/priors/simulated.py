"""A SIMULATED monocular prior made from ground-truth depth, for benchmarks and ablations.

Real monocular networks are wrong in structured ways; this prior reproduces the main ones on
GT inverse depth z = 1/D (holes filled from the nearest valid pixel), in this order:
  1. a few wrong planar regions (ellipses replaced by a plane at the wrong inverse depth),
  2. blurred depth edges (Gaussian blur of z: discontinuities smear as in a network),
  3. a smooth low-frequency warp (z * exp(w), w a cubic upsampling of a coarse random grid),
  4. multiplicative per-pixel noise (z * exp(n)),
  5. a global affine change z -> s * z + t (s log-uniform, t >= 0): the unknown scale/shift
     every relative prior has, removed exactly by alignment.
The output is a relative disparity (kind "disparity", simulated=True). Randomness is seeded by
(seed, frame.index), so a frame always gets the same prior. `absrel_target` is the range that
abs-rel after alignment is meant to land in with the default strengths (checked by the tests);
it is carried here so reports can state what the simulation aimed at.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy import ndimage

from fgslam.data.errors import DatasetError
from fgslam.errors import ConfigError
from fgslam.settings import bounded, settings_from

from .base import MonoPrior


@dataclass(frozen=True)
class SimulatedDistortion:
    """The `mono.simulated:` config section (defaults: configs/base.yaml)."""

    seed: int
    scale_range: tuple[float, float]
    max_shift: float = bounded(ge=0.0)      # t up to this fraction of the median inverse depth
    warp: float = bounded(ge=0.0)           # std of the low-frequency log warp
    warp_cells: int = bounded(ge=1)         # coarse grid rows (columns follow the aspect ratio)
    noise: float = bounded(ge=0.0)          # std of the per-pixel log noise
    edge_blur: float = bounded(ge=0.0)      # Gaussian sigma as a fraction of the image width
    planes: int = bounded(ge=0)             # wrong planar regions per frame
    plane_size: tuple[float, float]         # ellipse semi-axes, fraction of the width
    plane_error: float = bounded(ge=0.0)    # the plane's inverse depth is off by up to this fraction
    absrel_target: tuple[float, float]

    def check(self, prefix: str) -> None:
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ConfigError(f"{prefix}.scale_range={list(self.scale_range)}: must be 0 < lo <= hi")


def fill_holes(depth: np.ndarray) -> np.ndarray:
    """Invalid (<= 0 or non-finite) pixels take the nearest valid pixel's depth."""
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise DatasetError("mono.kind=simulated: the frame's GT depth has no valid pixel")
    if valid.all():
        return depth
    _, (rows, cols) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return depth[rows, cols]


class SimulatedPrior(MonoPrior):
    kind = "disparity"
    metric = False
    simulated = True
    name = "simulated"

    def __init__(self, **options):
        """`options`: every key of the `mono.simulated:` section."""
        self.params = settings_from(options, SimulatedDistortion, "mono.simulated")

    def predict(self, image: np.ndarray, frame) -> np.ndarray:
        if frame is None or frame.depth is None:
            raise ConfigError("mono.kind=simulated needs frames with GT depth (frame.depth): the dataset has none")
        p = self.params
        rng = np.random.default_rng([p.seed, int(frame.index)])
        z = 1.0 / fill_holes(np.asarray(frame.depth, dtype=np.float64))
        h, w = z.shape
        z = self._wrong_planes(z, rng)
        sigma = p.edge_blur * w
        if sigma > 0:
            z = cv2.GaussianBlur(z, (0, 0), sigma)
        cells = (p.warp_cells, max(1, round(p.warp_cells * w / h)))
        coarse = rng.normal(0.0, p.warp, size=(cells[0] + 1, cells[1] + 1))
        z = z * np.exp(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC))
        z = z * np.exp(rng.normal(0.0, p.noise, size=z.shape))
        scale = np.exp(rng.uniform(*np.log(p.scale_range)))
        shift = rng.uniform(0.0, p.max_shift) * np.median(z)
        return (scale * z + shift).astype(np.float32)

    def _wrong_planes(self, z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        p = self.params
        h, w = z.shape
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        z = z.copy()
        for _ in range(p.planes):
            cy, cx = rng.uniform(0, h), rng.uniform(0, w)
            ay, ax = rng.uniform(*p.plane_size, size=2) * w
            inside = ((yy - cy) / ay) ** 2 + ((xx - cx) / ax) ** 2 < 1.0
            if not inside.any():
                continue
            level = np.median(z[inside]) * (1.0 + rng.choice([-1, 1]) * rng.uniform(0.5, 1.0)
                                            * p.plane_error)
            gy, gx = rng.normal(0.0, 0.1 * level / w, size=2)
            z[inside] = np.maximum(level + gy * (yy[inside] - cy) + gx * (xx[inside] - cx),
                                   0.1 * level)
        return z

    def describe(self) -> dict:
        return {**super().describe(), **asdict(self.params)}
