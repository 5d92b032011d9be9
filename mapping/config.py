"""Mapper settings: the `mapping:` section of fgslam's `configs/base.yaml` as a typed dataclass.

The keys, their defaults and what each means are base.yaml's (this package does not read it: fgslam reads the
section through its settings loader, which checks the `Literal` fields and calls `check`). The defaults are the
CPU budget (a 20-30 keyframe demo at 160x120-320x240 maps in a few minutes on two idle cores). Learning rates
for colour and scale are 4-8x those of 3DGS because each keyframe gets only tens of steps, not thousands.
Lengths are fractions of the scene scale (median depth of the first keyframe), never metres, because
monocular scale is arbitrary.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal


class MapConfigError(ValueError):
    """A mapper setting that cannot be used (the message names the key)."""


@dataclass(frozen=True)
class MapperConfig:
    enabled: bool                     # pipeline switch; the Mapper itself ignores it
    backend: Literal["torch", "cpu", "gsplat"]    # rasterizer
    sh_degree: int                    # 0 = view-independent colour (the CPU default)
    exposure: bool                    # per-keyframe affine colour correction (3x3 + 3)
    iters_per_keyframe: int           # Mapper.optimize() budget for a keyframe the map does not explain at all
    explained_iters_fraction: float   # its fraction for one the map explains fully (Mapper.optimize)
    downsample: int                   # optimisation views at 1/downsample resolution (seeding and renders:
                                      # full; the refinement: see final_full_resolution)
    window: int                       # most recent keyframes in every optimisation window
    random_older: int                 # plus this many random older keyframes
    final_iters: int                  # Mapper.finalize() default (colour refinement)
    final_full_resolution: float      # its last steps at full resolution, this fraction of them; the rest
                                      # at 1/downsample (coarse to fine: the same PSNR in less time)
    lr_means: float                   # times the scene scale
    lr_log_scales: float
    lr_quats: float
    lr_opacity: float
    lr_sh_dc: float
    lr_sh_rest: float
    lr_exposure: float
    lambda_ssim: float
    lambda_depth: float
    lambda_iso: float
    init_stride: int                  # one candidate pixel per stride x stride cell
    init_opacity: float
    init_alpha_threshold: float       # a pixel is unexplained where the map's alpha is below this
    init_depth_tolerance: float       # ... or the observed surface lies this much (relative) in front
    densify_every: int                # optimisation steps between densify/prune (0 = never)
    densify_grad_threshold: float     # mean view-space gradient, NDC units (see densify.py)
    split_scale: float                # Gaussians larger than this (x scene scale) split, smaller clone
    prune_opacity: float
    prune_scale: float                # Gaussians larger than this (x scene scale) are pruned
    # global steps between opacity resets; 0 = never, the CPU default: with ~40 steps per keyframe
    # a reset wipes the whole window at once (measured: loss 0.05 -> 0.23 on the synthetic scene)
    opacity_reset_every: int
    opacity_reset_value: float
    near: float                       # near plane, times the scene scale

    @classmethod
    def from_dict(cls, section: Mapping, prefix: str = "mapping") -> MapperConfig:
        """From a complete `mapping:` section (base.yaml's keys); MapConfigError naming an unknown or missing
        key or a value `check` refuses."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(section) - set(names))
        if unknown:
            raise MapConfigError(f"{prefix}: unknown key(s) {', '.join(unknown)} (known: {', '.join(names)})")
        missing = [name for name in names if name not in section]
        if missing:
            raise MapConfigError(f"{prefix}: missing key(s) {', '.join(missing)} (configs/base.yaml has them all)")
        config = cls(**section)
        config.check(prefix)
        return config

    def check(self, prefix: str = "mapping") -> None:
        """MapConfigError naming the first value out of its range."""
        ranges = {"sh_degree": (0, 3), "iters_per_keyframe": (0, None), "explained_iters_fraction": (0.0, 1.0),
                  "downsample": (1, None), "window": (1, None), "random_older": (0, None), "final_iters": (0, None),
                  "final_full_resolution": (0.0, 1.0), "init_stride": (1, None), "densify_every": (0, None),
                  "opacity_reset_every": (0, None)}
        for name, (low, high) in ranges.items():
            value = getattr(self, name)
            if value < low or (high is not None and value > high):
                expected = f">= {low}" if high is None else f"in [{low}, {high}]"
                raise MapConfigError(f"{prefix}.{name}={value!r}: must be {expected}")
        if not 0.0 < self.init_opacity < 1.0:
            raise MapConfigError(f"{prefix}.init_opacity={self.init_opacity!r}: must be in (0, 1)")
