"""Monocular depth priors: one interface over real networks, precomputed files and a simulation.

Contract::

    from fgslam.priors import make_prior, PriorOutput, CachedPrior
    prior = make_prior(kind, weights=None, device="cpu", **options)
    out = prior(image, frame=None)      # image HxWx3 float32 RGB in [0, 1] -> PriorOutput
    out.value     # (H, W) float32 at the input resolution, as the backend produced it
    out.kind      # "depth" | "disparity": the space the prior is affine-invariant in
    out.metric    # True only for metric outputs
    out.simulated # True for the GT-derived `simulated` prior (label it in every report)
    out.depth()   # (H, W) positive relative depth (1/disparity, clipped): what the tracker uses
    CachedPrior(prior, run_dir)         # run_dir/mono_priors/NNNNN.npy, each frame predicted once

`frame` is a fgslam.data.base.Frame; `files` needs its index/timestamp, `simulated` its GT
depth, CachedPrior its index. kind="none" gives None: no prior, callers skip prior terms.

Kinds and their options (config section `mono`, see prior_from_config):
  pydnet          PyDNet++ TFLite; its raw output rises with depth, so it is returned as
                  disparity = 1/raw (measured on TUM, see pydnet.py). weights: the .tflite
                  (default: fgslam/runtime/weights.py finds it).
  dpt             transformers DPTForDepthEstimation; weights: local dir or hub id;
  depth_anything  transformers Depth Anything. Options allow_download, output (see hf.py).
  files           per-frame .npy / 16-bit .png; options path, output, metric, png_scale.
  simulated       from GT depth with seeded network-like distortions; options: the fields of
                  SimulatedDistortion (seed, warp, noise, ...).
Errors name the missing file and the config key, a wrong model type, or the extra to install
(`pip install fgslam[models]`) for a missing optional package.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from fgslam.errors import ConfigError
from fgslam.settings import bounded, settings_from

from .align import align_to_depth, best_constant_depth, depth_errors, fit_scale_shift
from .base import MissingPackageError, MonoPrior, PriorOutput
from .cache import CachedPrior
from .simulated import SimulatedDistortion
from .stability import temporal_stability

Kind = Literal["none", "pydnet", "dpt", "depth_anything", "files", "simulated"]
KINDS = get_args(Kind)

__all__ = ["KINDS", "CachedPrior", "MissingPackageError", "MonoPrior", "MonoSettings", "PriorOutput",
           "align_to_depth", "best_constant_depth", "depth_errors", "fit_scale_shift",
           "make_prior", "prior_from_config", "temporal_stability"]


@dataclass(frozen=True)
class MonoSettings:
    """The `mono:` config section (keys, defaults and meanings: configs/base.yaml)."""

    kind: Kind
    weights: str | None
    path: str | None
    cache: bool
    allow_download: bool
    output: Literal["depth", "disparity"] | None
    metric: bool
    png_scale: float = bounded(gt=0.0)
    simulated: SimulatedDistortion

    def check(self, prefix: str) -> None:
        if self.kind == "files" and not self.path:
            raise ConfigError(f"{prefix}.kind=files needs {prefix}.path: the folder of per-frame priors")
        if self.kind in ("dpt", "depth_anything") and not self.weights:
            raise ConfigError(f"{prefix}.kind={self.kind} needs {prefix}.weights: a local checkpoint directory or "
                              "a hub id")


def make_prior(kind: str, weights: str | Path | None = None, device: str = "cpu",
               **options) -> MonoPrior | None:
    """Build the prior backend `kind` (one of KINDS); None for "none"."""
    if kind == "none":
        return None
    if kind == "pydnet":
        from .pydnet import PydnetPrior
        return PydnetPrior(weights, **options)
    if kind in ("dpt", "depth_anything"):
        from .hf import TransformersDepthPrior
        return TransformersDepthPrior(kind, weights, device=device, **options)
    if kind == "files":
        from .files import FilesPrior
        return FilesPrior(**options)
    if kind == "simulated":
        from .simulated import SimulatedPrior
        return SimulatedPrior(**options)
    raise ConfigError(f"mono.kind must be one of {KINDS}, got {kind!r}")


def prior_from_config(cfg: dict, run_dir: str | Path | None = None):
    """The prior a resolved config asks for, cached in `run_dir` when given and mono.cache."""
    mono = settings_from(cfg["mono"], MonoSettings, "mono")
    options = {
        "none": {}, "pydnet": {},
        "dpt": {"allow_download": mono.allow_download, "output": mono.output},
        "files": {"path": mono.path, "output": mono.output, "metric": mono.metric, "png_scale": mono.png_scale},
        "simulated": dataclasses.asdict(mono.simulated),
    }
    options["depth_anything"] = options["dpt"]
    prior = make_prior(mono.kind, weights=mono.weights, device=cfg.get("device", "cpu"), **options[mono.kind])
    if prior is not None and run_dir is not None and mono.cache:
        return CachedPrior(prior, run_dir)
    return prior
