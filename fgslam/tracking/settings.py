"""The `tracking:` config section as a typed object (keys, defaults and meanings: configs/base.yaml).

The tracker reads its own keys; the pose source (`source`, `trajectory_*`), the flow backend (`flow`,
`weights`, `flow_*`, `allow_download`) and self-calibration (`refine_intrinsics`) read theirs from the same
object. Read through `fgslam.settings.settings_from(section, TrackerSettings, "tracking")`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from fgslam.errors import ConfigError
from fgslam.settings import bounded, settings_from


@dataclass(frozen=True)
class TrackerSettings:
    refine_intrinsics: bool
    source: Literal["slam", "gt", "file"]
    trajectory_file: str | None
    trajectory_max_diff: float = bounded(gt=0.0)
    flow: Literal["dis", "spynet", "raft"]
    weights: str | None
    flow_preset: Literal["ultrafast", "fast", "medium", "fine"]
    flow_levels: int | None = bounded(ge=1, le=6)
    flow_model: Literal["small", "large"]
    allow_download: bool
    flow_iters: int = bounded(ge=1)
    flow_fb_check: bool
    stride: int = bounded(ge=1)
    flow_border: int = bounded(ge=0)
    motion_threshold: float = bounded(gt=0.0)
    warmup: int = bounded(ge=2)
    warmup_init: Literal["flow", "essential", "auto"]
    window: int = bounded(ge=2)
    mode: Literal["dba", "dspo", "joint"]
    min_confidence: float = bounded(ge=0.0, le=1.0)
    keyframe_before_loss: bool
    radius: int = bounded(ge=1)
    proximity_max_flow: float = bounded(gt=0.0)
    proximity_nms: int = bounded(ge=0)
    max_proximity_edges: int = bounded(ge=0)
    parallax_edges: int = bounded(ge=0)
    refine_rounds: int = bounded(ge=0)
    warmup_rounds: int = bounded(ge=0)
    iterations: int = bounded(ge=1)
    warmup_iterations: int = bounded(ge=1)
    dspo_rounds: int = bounded(ge=1)
    fixed_keyframes: int = bounded(ge=1, le=2)
    depth_anchor: float = bounded(ge=0.0)
    depth_damping: float = bounded(ge=0.0)
    posed_depth_prior: float = bounded(ge=0.0)
    robust: float = bounded(gt=0.0)
    alpha1: float = bounded(ge=0.0)
    alpha2: float = bounded(ge=0.0)
    consistency_eta: float = bounded(gt=0.0)
    consistency_min: int = bounded(ge=0)
    consistency_neighbours: tuple[int, ...]
    min_valid_fraction: float = bounded(ge=0.0, le=1.0)
    max_cost_ratio: float = bounded(gt=0.0)
    nonkeyframes: Literal["smooth", "refine", "interpolate"]

    @classmethod
    def from_config(cls, section: dict) -> TrackerSettings:
        """The `tracking:` section read and checked (ConfigError naming the key)."""
        return settings_from(section, cls, "tracking")

    def check(self, prefix: str) -> None:
        if self.fixed_keyframes >= self.window:
            raise ConfigError(f"{prefix}.fixed_keyframes={self.fixed_keyframes}: must be < {prefix}.window "
                              f"({self.window})")
        if self.source == "file" and not self.trajectory_file:
            raise ConfigError(f"{prefix}.source=file needs {prefix}.trajectory_file (a TUM trajectory: "
                              "'timestamp tx ty tz qx qy qz qw' per line)")
