"""Mapper settings: the `mapping:` section of `configs/base.yaml` as a typed dataclass.

Defaults are the CPU budget (a 20-30 keyframe demo at 160x120-320x240 maps in a few minutes on two
idle cores). Learning rates for colour and scale are 4-8x those of 3DGS because each keyframe gets
only tens of steps, not thousands. Lengths are fractions of the scene scale (median depth of the first
keyframe), never metres, because monocular scale is arbitrary.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class MapperConfig:
    enabled: bool = True              # pipeline switch; the Mapper itself ignores it
    backend: str = "cpu"              # rasterizer backend: torch | cpu | gsplat
    sh_degree: int = 0                # 0 = view-independent colour (the CPU default)
    exposure: bool = True             # per-keyframe affine colour correction (3x3 + 3)
    iters_per_keyframe: int = 30      # Mapper.optimize() budget for a keyframe the map does not explain at all
    explained_iters_fraction: float = 0.25  # its fraction for one the map explains fully (Mapper.optimize)
    downsample: int = 2               # optimisation views at 1/downsample resolution (seeding and renders:
                                      # full; the refinement: see final_full_resolution)
    window: int = 5                   # most recent keyframes in every optimisation window
    random_older: int = 2             # plus this many random older keyframes
    final_iters: int = 200            # Mapper.finalize() default (colour refinement)
    final_full_resolution: float = 0.25  # its last steps at full resolution, this fraction of them; the rest
                                         # at 1/downsample (coarse to fine: the same PSNR in less time)
    lr_means: float = 1.6e-4          # times the scene scale
    lr_log_scales: float = 2.0e-2
    lr_quats: float = 1.0e-3
    lr_opacity: float = 5.0e-2
    lr_sh_dc: float = 2.0e-2
    lr_sh_rest: float = 2.5e-4
    lr_exposure: float = 1.0e-3
    lambda_ssim: float = 0.2
    lambda_depth: float = 0.2
    lambda_iso: float = 10.0
    init_stride: int = 2              # one candidate pixel per stride x stride cell
    init_opacity: float = 0.5
    init_alpha_threshold: float = 0.5   # a pixel is unexplained where the map's alpha is below this
    init_depth_tolerance: float = 0.1   # ... or the observed surface lies this much (relative) in front
    densify_every: int = 20           # optimisation steps between densify/prune (0 = never)
    densify_grad_threshold: float = 1.0e-3   # mean view-space gradient, NDC units (see densify.py)
    split_scale: float = 0.01         # Gaussians larger than this (x scene scale) split, smaller clone
    prune_opacity: float = 0.005
    prune_scale: float = 0.5          # Gaussians larger than this (x scene scale) are pruned
    # global steps between opacity resets; 0 = never, the CPU default: with ~40 steps per keyframe
    # a reset wipes the whole window at once (measured: loss 0.05 -> 0.23 on the synthetic scene)
    opacity_reset_every: int = 0
    opacity_reset_value: float = 0.01
    near: float = 0.01                # near plane, times the scene scale

    @classmethod
    def from_dict(cls, section: dict | None, origin: str = "mapping") -> MapperConfig:
        """Build from a config section; unknown keys are an error that names them."""
        section = dict(section or {})
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(section) - set(known))
        if unknown:
            raise KeyError(f"{origin}: unknown key(s) {', '.join(unknown)} "
                           f"(known: {', '.join(known)})")
        values = {}
        for name, value in section.items():
            default = known[name].default
            if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value) is not type(default):
                raise TypeError(f"{origin}.{name}: expected {type(default).__name__}, got {value!r}")
            values[name] = value
        cfg = cls(**values)
        cfg.validate(origin)
        return cfg

    def validate(self, origin: str = "mapping") -> None:
        if self.backend not in ("torch", "cpu", "gsplat"):
            raise ValueError(f"{origin}.backend: expected torch | cpu | gsplat, got {self.backend!r}")
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"{origin}.sh_degree: expected 0..3, got {self.sh_degree}")
        if not 0.0 <= self.explained_iters_fraction <= 1.0:
            raise ValueError(f"{origin}.explained_iters_fraction: expected in [0, 1], got "
                             f"{self.explained_iters_fraction}")
        if not 0.0 <= self.final_full_resolution <= 1.0:
            raise ValueError(f"{origin}.final_full_resolution: expected in [0, 1], got {self.final_full_resolution}")
        if self.downsample < 1:
            raise ValueError(f"{origin}.downsample: expected an integer >= 1, got {self.downsample}")
        if self.init_stride < 1 or self.window < 1 or self.random_older < 0:
            raise ValueError(f"{origin}: init_stride and window must be >= 1, random_older >= 0")
        if not 0.0 < self.init_opacity < 1.0:
            raise ValueError(f"{origin}.init_opacity: expected in (0, 1), got {self.init_opacity}")
