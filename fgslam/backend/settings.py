"""The `backend:` config section as a typed object (keys and meanings: configs/base.yaml)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class BackendSettings:
    loop: bool                    # detect loop closures and add their flow edges
    global_ba: bool               # Levenberg-Marquardt over all keyframes on the schedule and at the end
    incremental: bool             # iSAM2 update when a loop is added between scheduled global BAs
    every: int                    # keyframes between scheduled runs
    window: int                   # newest keyframes a streaming BA moves, the rest held (0: all of them)
    loop_window: int              # newest keyframes the BA after a loop moves (at most `window`)
    iterations: int               # LM iterations of a scheduled global BA
    final_iterations: int         # LM iterations of the final global BA
    final_loop_rounds: int        # final BA re-runs, each after re-measuring every loop edge from the current geometry
    isam_iterations: int          # extra iSAM2 update() calls after adding a loop
    robust: float                 # Huber threshold of the weighted flow residual (grid px)
    loop_min_gap: int             # keyframe-id gap above which a pair is a loop candidate
    loop_recent: int              # loop sources: the newest this-many keyframes
    loop_max_flow: float          # a candidate's predicted mean grid flow must be below this (grid px)
    loop_nms: int                 # an accepted pair suppresses pairs within this many ids on both sides
    max_loops: int                # loop pairs added per detection (each gives two directed edges)
    loop_min_confidence: float    # appearance check: mean pooled flow confidence of a loop edge
    loop_inlier_px: float         # residual test: a pixel is an inlier below this reprojection error (grid px)
    loop_min_inliers: float       # residual test: least inlier fraction of a loop edge's observed pixels
    max_cost_ratio: float         # an update multiplying the cost by more than this is rejected
    min_gain: float               # an LM BA lowering the cost by less than this fraction of it is not applied
    min_valid_fraction: float     # an update leaving fewer constrained pixels in a keyframe is rejected
    refit_steps: int              # map re-fit steps per keyframe an update bent (0: deformation only)
    refit_rotation_deg: float     # a keyframe rotated by more than this is bent
    refit_shift: float            # ... or whose centre or depth moved beyond the common rescaling
                                  # by more than this x its median depth

    @classmethod
    def from_config(cls, section: dict) -> BackendSettings:
        """Read every key of `backend:`; a missing or bad key names itself."""
        values = {}
        for f in fields(cls):
            if f.name not in section:
                raise KeyError(f"backend.{f.name} is missing from the config (see configs/base.yaml)")
            values[f.name] = section[f.name]
        unknown = sorted(set(section) - set(values))
        if unknown:
            raise KeyError(f"backend: unknown key(s) {unknown}")
        settings = cls(**values)
        settings._validate()
        return settings

    def as_dict(self) -> dict:
        """For metrics.json: the switches and thresholds a run used."""
        return asdict(self)

    def _validate(self) -> None:
        if int(self.window) < 0 or (0 < int(self.window) < 2):
            raise ValueError(f"backend.window must be 0 (every keyframe) or >= 2, got {self.window!r}")
        if int(self.loop_window) < 2:
            raise ValueError(f"backend.loop_window must be >= 2, got {self.loop_window!r}")
        for name in ("every", "iterations", "final_iterations", "loop_min_gap", "loop_recent", "max_loops"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"backend.{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("robust", "loop_max_flow", "loop_inlier_px", "max_cost_ratio"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"backend.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("loop_min_confidence", "loop_min_inliers", "min_valid_fraction", "min_gain"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise ValueError(f"backend.{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("isam_iterations", "final_loop_rounds", "loop_nms", "refit_steps", "refit_rotation_deg",
                     "refit_shift"):
            if getattr(self, name) < 0:
                raise ValueError(f"backend.{name} must be >= 0, got {getattr(self, name)!r}")
