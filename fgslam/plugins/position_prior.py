"""Built-in plug-in `position_prior`: position fixes (GPS, motion capture) from a TUM trajectory file, as
`gtsam.GPSFactor`s on the keyframes' positions.

A keyframe gets the fix interpolated linearly between the two fixes around its timestamp when they are
at most `max_gap` seconds apart, with the standard deviation of that interpolation of two independent
fixes of standard deviation `sigma` (keyframes between the same two fixes share their errors, which the
factors do not model). The orientation columns of the file are not used.

Gauge: the fixes live in their own frame. Once the keyframes' fixes spread over `min_spread` x sigma,
the run's world is mapped onto them by the Sim(3) fit of the keyframe positions to the fixes (`world`),
and from then on the factors are in every problem and hold position and scale (`fixes`); the global
BA keeps keyframe 0's orientation as the rotation gauge. Before that the plug-in adds nothing.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from evo.core.geometry import GeometryException, umeyama_alignment

from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.geometry import Sim3
from fgslam.plugins.base import GraphPlugin, RunView
from fgslam.settings import bounded


@dataclass(frozen=True)
class PositionPriorSettings:
    """`graph.position_prior:` (defaults and meanings: configs/base.yaml)."""

    file: str | None
    sigma: float = bounded(gt=0.0)
    max_gap: float = bounded(gt=0.0)
    min_spread: float = bounded(ge=0.0)


class PositionPrior(GraphPlugin):
    Settings = PositionPriorSettings

    def __init__(self, run: RunView, settings: PositionPriorSettings):
        if not settings.file:
            raise DatasetError("graph.position_prior.file is not set (a TUM trajectory of position fixes)")
        self.path = Path(settings.file)
        self.sigma, self.max_gap, self.min_spread = settings.sigma, settings.max_gap, settings.min_spread
        self.times, poses = read_tum_trajectory(self.path)
        self.positions = poses[:, :3, 3]
        self.aligned = False
        span = run.timestamps
        if not any(self.fix_at(t) is not None for t in span):
            raise DatasetError(f"{self.path}: no fix within the run's time span {span[0]:.6f}-{span[-1]:.6f} s "
                               f"(the fixes span {self.times[0]:.6f}-{self.times[-1]:.6f} s, "
                               f"graph.position_prior.max_gap={self.max_gap:g} s)")

    def fix_at(self, t: float) -> tuple[np.ndarray, float] | None:
        """(position, standard deviation) interpolated at time `t`; None without fixes close around it."""
        after = int(np.searchsorted(self.times, t, side="left"))
        if after < len(self.times) and self.times[after] == t:
            return self.positions[after], self.sigma
        if after == 0 or after == len(self.times) or self.times[after] - self.times[after - 1] > self.max_gap:
            return None
        alpha = (t - self.times[after - 1]) / (self.times[after] - self.times[after - 1])
        position = (1 - alpha) * self.positions[after - 1] + alpha * self.positions[after]
        return position, self.sigma * float(np.hypot(1 - alpha, alpha))

    def fixes(self) -> frozenset[str]:
        return frozenset({"scale", "position"}) if self.aligned else frozenset()

    def pose_factors(self, run: RunView, keyframes: list[int]) -> list[gtsam.NonlinearFactor]:
        if not self.aligned:
            return []
        factors = []
        for i in keyframes:
            kf = run.keyframe(i)
            fix = self.fix_at(kf.timestamp)
            if fix is not None:
                factors.append(gtsam.GPSFactor(kf.pose_key, fix[0], gtsam.noiseModel.Isotropic.Sigma(3, fix[1])))
        return factors

    def world(self, run: RunView) -> Sim3 | None:
        pairs = [(kf.pose[:3, 3], fix[0]) for kf in run.keyframes()
                 if (fix := self.fix_at(kf.timestamp)) is not None]
        if len(pairs) < 3:
            return None
        estimate, fixes = (np.stack(side) for side in zip(*pairs))
        spread = np.sqrt(np.mean(np.sum((fixes - fixes.mean(axis=0)) ** 2, axis=1)))
        if spread < self.min_spread * self.sigma:
            return None
        try:
            rotation, translation, scale = umeyama_alignment(estimate.T, fixes.T, with_scale=True)
        except GeometryException:            # collinear: no unique rotation yet
            return None
        self.aligned = True
        return Sim3(rotation, translation, float(scale))
