"""The `tracking:` config section as a typed object (keys and meanings: configs/base.yaml)."""
from __future__ import annotations

from dataclasses import dataclass, fields

MODES = ("dba", "dspo", "joint")
NONKEYFRAME_MODES = ("smooth", "refine", "interpolate")
WARMUP_INITS = ("flow", "essential", "auto")


@dataclass(frozen=True)
class TrackerSettings:
    stride: int
    flow_border: int
    motion_threshold: float
    min_confidence: float
    keyframe_before_loss: bool
    warmup: int
    warmup_init: str
    window: int
    mode: str
    radius: int
    proximity_max_flow: float
    proximity_nms: int
    max_proximity_edges: int
    parallax_edges: int
    refine_rounds: int
    warmup_rounds: int
    iterations: int
    warmup_iterations: int
    dspo_rounds: int
    fixed_keyframes: int
    depth_anchor: float
    depth_damping: float
    posed_depth_prior: float
    robust: float
    alpha1: float
    alpha2: float
    consistency_eta: float
    consistency_min: int
    consistency_neighbours: tuple[int, ...]
    min_valid_fraction: float
    max_cost_ratio: float
    nonkeyframes: str

    @classmethod
    def from_config(cls, section: dict) -> TrackerSettings:
        """Pick the tracker's keys from the `tracking:` section (source, flow and flow_* keys belong to the
        pipeline and the flow backend); a missing or bad key names itself."""
        values = {}
        for f in fields(cls):
            if f.name not in section:
                raise KeyError(f"tracking.{f.name} is missing from the config (see configs/base.yaml)")
            values[f.name] = tuple(section[f.name]) if f.name == "consistency_neighbours" else section[f.name]
        settings = cls(**values)
        settings._validate()
        return settings

    def _validate(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"tracking.mode must be one of {MODES}, got {self.mode!r}")
        if self.nonkeyframes not in NONKEYFRAME_MODES:
            raise ValueError(f"tracking.nonkeyframes must be one of {NONKEYFRAME_MODES}, got {self.nonkeyframes!r}")
        if self.warmup_init not in WARMUP_INITS:
            raise ValueError(f"tracking.warmup_init must be one of {WARMUP_INITS}, got {self.warmup_init!r}")
        if self.flow_border < 0:
            raise ValueError(f"tracking.flow_border must be >= 0, got {self.flow_border!r}")
        for name in ("stride", "warmup", "window", "radius", "iterations", "warmup_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"tracking.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.warmup < 2 or self.window < self.fixed_keyframes + 1:
            raise ValueError("tracking.warmup must be >= 2 and tracking.window > tracking.fixed_keyframes")
        if not 1 <= self.fixed_keyframes <= 2:
            raise ValueError(f"tracking.fixed_keyframes must be 1 or 2, got {self.fixed_keyframes!r}")
