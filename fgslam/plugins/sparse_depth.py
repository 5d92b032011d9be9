"""Built-in plug-in `sparse_depth`: metric depth at a few pixels of each keyframe (a depth camera, a
LiDAR scan projected into the image) as terms on its inverse depths, which gives the monocular
trajectory metric scale.

Samples: at most `samples` grid pixels per keyframe, drawn at random (seeded by `seed` and the frame)
among the grid pixels whose stride x stride cell of the depth image is one surface: every pixel of it
valid, and their spread (max - min) at most CELL_SPREAD of the cell's median, which is the sample (a
plane slanted up to ~70 degrees spreads less across an 8-pixel cell at a 260-pixel focal length). A grid pixel's inverse
depth is that of its cell's pooled flow, so a cell across a depth edge (or a depth image a few pixels off
the colour image, as a Kinect's is at speed) would pin it to a depth the flow does not see. Depth comes
from the dataset's GT depth (TUM, Replica, ScanNet) or from `folder` (one image per frame in metres:
`.npy`, or 16-bit `.png` / `png_scale`, named by frame index or timestamp like mono.path's files). Term
`(d - 1/z) / sigma_d` with `sigma_d = sigma / z`, the inverse-depth standard deviation of a depth with
relative standard deviation `sigma`.

Gauge: the samples fix the scale (`fixes`), so where the run would normalise it, the world is scaled to
the samples instead: by the median ratio of the keyframes' inverse depths to the sampled ones.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from factors import DepthTerms
from fgslam.errors import ConfigError
from fgslam.geometry import Sim3
from fgslam.plugins.base import GraphPlugin, RunView
from fgslam.settings import bounded

CELL_SPREAD = 0.1


@dataclass(frozen=True)
class SparseDepthSettings:
    """`graph.sparse_depth:` (defaults and meanings: configs/base.yaml)."""

    samples: int = bounded(ge=1)
    sigma: float = bounded(gt=0.0)
    folder: str | None
    png_scale: float = bounded(gt=0.0)
    seed: int


class SparseDepth(GraphPlugin):
    Settings = SparseDepthSettings

    def __init__(self, run: RunView, settings: SparseDepthSettings):
        self.samples, self.sigma, self.seed = settings.samples, settings.sigma, settings.seed
        self.stride = run.stride
        self._files = None
        if settings.folder:
            from fgslam.priors.files import FilesPrior
            self._files = FilesPrior(settings.folder, "depth", metric=True, png_scale=settings.png_scale)
        elif not run.dataset.has_gt_depth:
            raise ConfigError(f"graph.sparse_depth: dataset {run.dataset.name} has no depth: set "
                              "graph.sparse_depth.folder to a folder of depth images")
        self._terms: dict[int, DepthTerms | None] = {}     # frame index -> its samples (None: no depth there)

    def fixes(self) -> frozenset[str]:
        return frozenset({"scale"})

    def depth_terms(self, run: RunView, keyframe: int) -> DepthTerms | None:
        kf = run.keyframe(keyframe)
        if kf.frame not in self._terms:
            self._terms[kf.frame] = self._sample(run, kf.frame, kf.disparity.shape)
        return self._terms[kf.frame]

    def world(self, run: RunView) -> Sim3 | None:
        ratios = []
        for kf in run.keyframes():
            terms = self.depth_terms(run, kf.id)
            if terms is not None:
                used = terms.weight > 0
                ratios.append(kf.disparity[used] / terms.inverse_depth[used])
        if not ratios:
            return None
        return Sim3(np.eye(3), np.zeros(3), float(np.median(np.concatenate(ratios))))

    def _depth(self, run: RunView, index: int) -> np.ndarray | None:
        """Frame `index`'s depth in metres at the image size (0 or non-finite: none)."""
        frame = run.dataset[index]
        if self._files is None:
            return frame.depth
        depth = np.asarray(self._files.predict(None, frame), dtype=np.float32)
        size = (run.camera.width, run.camera.height)
        return depth if depth.shape[::-1] == size else cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)

    def _sample(self, run: RunView, index: int, shape: tuple[int, int]) -> DepthTerms | None:
        depth = self._depth(run, index)
        if depth is None:
            return None
        s = self.stride
        cells = depth[:shape[0] * s, :shape[1] * s].astype(np.float64).reshape(shape[0], s, shape[1], s)
        cells = cells.transpose(0, 2, 1, 3).reshape(shape[0], shape[1], s * s)
        cells = np.where(np.isfinite(cells) & (cells > 0), cells, np.nan)
        with np.errstate(invalid="ignore"):
            z = np.median(cells, axis=2)           # NaN where any pixel is invalid
            one_surface = np.ptp(cells, axis=2) <= CELL_SPREAD * z
        valid = np.flatnonzero(one_surface)
        if valid.size == 0:
            return None
        rng = np.random.default_rng([self.seed, index])
        chosen = rng.choice(valid, size=min(self.samples, valid.size), replace=False)
        inverse = np.zeros(shape)
        weight = np.zeros(shape)
        inverse.flat[chosen] = 1.0 / z.flat[chosen]
        weight.flat[chosen] = z.flat[chosen] / self.sigma          # 1 / sigma_d, sigma_d = sigma / z
        return DepthTerms(inverse, weight)
