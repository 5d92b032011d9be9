"""The `backend:` config section as a typed object (keys, defaults and meanings: configs/base.yaml).

Read through `fgslam.settings.settings_from(section, BackendSettings, "backend")`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from fgslam.errors import ConfigError
from fgslam.settings import bounded, settings_from


@dataclass(frozen=True)
class BackendSettings:
    loop: bool                    # detect loop closures and add their flow edges
    global_ba: bool               # Levenberg-Marquardt over all keyframes on the schedule and at the end
    incremental: bool             # iSAM2 update when a loop is added between scheduled global BAs
    every: int = bounded(ge=1)    # keyframes between scheduled runs
    window: int = bounded(ge=0)   # newest keyframes a streaming BA moves, the rest held (0: all of them)
    loop_window: int = bounded(ge=2)          # newest keyframes the BA after a loop moves (at most `window`)
    iterations: int = bounded(ge=1)           # LM iterations of a scheduled global BA
    final_iterations: int = bounded(ge=1)     # LM iterations of the final global BA
    final_loop_rounds: int = bounded(ge=0)    # final BA re-runs, each after re-measuring every loop edge from the
                                              # current geometry
    isam_iterations: int = bounded(ge=0)      # extra iSAM2 update() calls after adding a loop
    robust: float = bounded(gt=0.0)           # Huber threshold of the weighted flow residual (grid px)
    loop_min_gap: int = bounded(ge=1)         # keyframe-id gap above which a pair is a loop candidate
    loop_recent: int = bounded(ge=1)          # loop sources: the newest this-many keyframes
    loop_max_flow: float = bounded(gt=0.0)    # a candidate's predicted mean grid flow must be below this (grid px)
    loop_nms: int = bounded(ge=0)             # an accepted pair suppresses pairs within this many ids on both sides
    max_loops: int = bounded(ge=1)            # loop pairs added per detection (each gives two directed edges)
    loop_min_confidence: float = bounded(ge=0.0, le=1.0)  # appearance check: mean pooled flow confidence of an edge
    loop_inlier_px: float = bounded(gt=0.0)   # residual test: a pixel is an inlier below this error (grid px)
    loop_min_inliers: float = bounded(ge=0.0, le=1.0)     # residual test: least inlier fraction of an edge's pixels
    max_cost_ratio: float = bounded(gt=0.0)   # an update multiplying the cost by more than this is rejected
    min_gain: float = bounded(ge=0.0, le=1.0)  # an LM BA lowering the cost by less than this fraction is not applied
    min_valid_fraction: float = bounded(ge=0.0, le=1.0)   # an update leaving fewer constrained pixels is rejected
    refit_steps: int = bounded(ge=0)          # map re-fit steps per keyframe an update bent (0: deformation only)
    refit_rotation_deg: float = bounded(ge=0.0)   # a keyframe rotated by more than this is bent
    refit_shift: float = bounded(ge=0.0)      # ... or whose centre or depth moved beyond the common rescaling
                                              # by more than this x its median depth

    @classmethod
    def from_config(cls, section: dict) -> BackendSettings:
        """The `backend:` section read and checked (ConfigError naming the key)."""
        return settings_from(section, cls, "backend")

    def as_dict(self) -> dict:
        """For metrics.json: the switches and thresholds a run used."""
        return asdict(self)

    def check(self, prefix: str) -> None:
        if self.window == 1:
            raise ConfigError(f"{prefix}.window=1: must be 0 (every keyframe) or >= 2")
