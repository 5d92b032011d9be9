"""A dataset whose images carry additive Gaussian noise: how robust tracking is to sensor noise, measured
on scenes whose own images are noise-free (the synthetic room)."""
from __future__ import annotations

import numpy as np

from fgslam.data.base import Frame, WrappedDataset


class NoisyDataset(WrappedDataset):
    """`dataset` with zero-mean Gaussian noise of `sigma` (in [0, 1] image units) added to every image and
    clipped to [0, 1]. Frame i's noise is drawn from its own generator, seeded by (`seed`, i): the same
    frame gets the same noise however often and in whatever order it is read. Everything else (camera,
    timestamps, GT) is the wrapped dataset's."""

    def __init__(self, dataset, sigma: float, seed: int = 0):
        if not sigma >= 0:
            raise ValueError(f"NoisyDataset: sigma must be >= 0, got {sigma!r}")
        self._dataset, self.sigma, self.seed = dataset, float(sigma), int(seed)

    def __getitem__(self, index: int) -> Frame:
        frame = self._dataset[index]
        if self.sigma == 0:
            return frame
        rng = np.random.default_rng([self.seed, frame.index])
        noise = rng.normal(0.0, self.sigma, frame.image.shape).astype(np.float32)
        image = np.clip(frame.image + noise, 0.0, 1.0)
        return Frame(frame.index, frame.timestamp, image, frame.depth, frame.pose)
