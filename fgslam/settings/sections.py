"""Which settings class reads which config section: what `load_config` (and `pipeline.run`, for a config built
or edited in Python) checks a config against, before a run folder is claimed.

Every key of configs/base.yaml is a field of one of these classes, and every field a key there (tests/
test_config.py walks both). A section's class lives beside what reads it, or here where that module reads config
files itself or imports what does (pipeline, refine, evaluate, viz): nothing imported from here may import
fgslam.config, which imports this module to check what it loads. A new key: a line in base.yaml (its default and
meaning) and a field in its section's class (its type, bounds, and in the class's `check` what it needs of other
keys). A new section: its class here.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from fgslam.backend.settings import BackendSettings
from fgslam.data.settings import DataSettings
from fgslam.errors import ConfigError
from fgslam.fusion.fuse import FusionSettings
from fgslam.plugins.loading import check_graph
from fgslam.priors import MonoSettings
from fgslam.settings import bounded, settings_from
from fgslam.tracking.settings import TrackerSettings
from mapping.config import MapperConfig


@dataclass(frozen=True)
class RunSettings:
    """The top-level keys of configs/base.yaml."""

    seed: int
    device: Literal["cpu", "cuda"]
    out: str | None


@dataclass(frozen=True)
class PipelineSettings:
    """`pipeline:` (fgslam/pipeline.py, fgslam/session/__init__.py)."""

    refine: bool
    mode: Literal["sequential", "async"]
    realtime: bool


@dataclass(frozen=True)
class RefinementSettings:
    """`refine:` (fgslam/refine.py); what one refinement runs with is `mapping.refine.RefineSettings`."""

    resolution: Literal["native", "run"]
    poses: Literal["fixed", "refine"]
    lr_pose: float = bounded(gt=0.0)
    views: Literal["keyframes", "all"]
    iterations_per_view: int = bounded(ge=1)
    budget_s: float = bounded(gt=0.0)


@dataclass(frozen=True)
class VizSettings:
    """`viz:` (fgslam/viz/recording.py)."""

    rerun: str
    image_stride: int = bounded(ge=1)
    max_points: int = bounded(ge=0)

    def check(self, prefix: str) -> None:
        if self.rerun not in ("off", "save", "spawn") and not self.rerun.startswith("connect"):
            raise ConfigError(f"{prefix}.rerun={self.rerun!r}: expected off | save | spawn | connect ADDR")


@dataclass(frozen=True)
class EvalSettings:
    """`eval:` (fgslam/eval/run.py)."""

    align: Literal["sim3", "se3", "none"]
    max_diff: float = bounded(gt=0.0)
    lpips_net: Literal["alex", "vgg", "squeeze"]
    mesh_samples: int = bounded(ge=1)
    mesh_threshold: float = bounded(gt=0.0)


SECTIONS: dict[str, type] = {
    "data": DataSettings, "tracking": TrackerSettings, "mono": MonoSettings, "fusion": FusionSettings,
    "mapping": MapperConfig, "backend": BackendSettings, "pipeline": PipelineSettings, "refine": RefinementSettings,
    "viz": VizSettings, "eval": EvalSettings,
}
PLUGINS_SECTION = "graph"     # read by fgslam.plugins.loading.check_graph: its plug-ins' settings vary


def check_config(cfg: Mapping, plugins=()) -> None:
    """Read every section of `cfg` into its settings (and `graph`'s plug-ins' settings, `plugins` being those
    given in Python besides `graph.plugins`); ConfigError naming the first key that is missing, unknown or bad."""
    sections = (*SECTIONS, PLUGINS_SECTION)
    missing = [name for name in sections if not isinstance(cfg.get(name), Mapping)]
    if missing:
        raise ConfigError(f"{missing[0]}: expected a section of key: value, got {cfg.get(missing[0])!r}")
    settings_from({key: value for key, value in cfg.items() if key not in sections}, RunSettings, "")
    read = {name: settings_from(cfg[name], cls, name) for name, cls in SECTIONS.items()}
    check_graph(cfg[PLUGINS_SECTION], plugins)
    if read["fusion"].mode == "mono" and read["mono"].kind == "none":
        raise ConfigError("fusion.mode=mono needs a monocular prior: set mono.kind (it is none)")
