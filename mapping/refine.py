"""A finished map refined against views at any resolution, optionally with the camera poses.

The streaming mapper fits each keyframe for tens of steps at the mapping resolution; this stage fits
the whole map against a list of views (the keyframes, or every frame, usually at the camera's own
resolution) for a step budget or a time budget, whichever ends first. With `refine_poses`, each view's
world-to-camera transform carries a twist correction (mapping/pose.py) that the colour loss moves
through the rasterizer's projection, so pose errors the map would otherwise blur into the Gaussians are
taken out of the cameras instead. The first view keeps its pose (it holds the gauge together with the
map), and its exposure stays the identity (the colour gauge).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from mapping.losses import colour_loss, isotropic_loss
from mapping.pose import corrected_pose, se3_exp


@dataclass
class RefineView:
    """One image the map is refined against."""
    view_id: int                 # the id of the mapper's exposure for this image (a keyframe's, or the caller's own)
    image: torch.Tensor          # (3, H, W) uint8 or float32 in [0, 1]
    T_wc: np.ndarray             # (4, 4) camera-to-world at the start of the refinement
    intrinsics: tuple            # (fx, fy, cx, cy) of this image, data convention

    @property
    def target(self) -> torch.Tensor:
        return self.image.to(torch.float32) / 255.0 if self.image.dtype == torch.uint8 else self.image


@dataclass(frozen=True)
class RefineSettings:
    iterations: int                   # steps (one view each) at most
    budget_s: float | None = None     # wall-clock seconds at most; None: the steps decide
    refine_poses: bool = False
    lr_pose: float = 1.0e-4           # Adam step on the twist: radians, and scene-scale units for translation
    lr_decay: float = 0.1             # the Gaussians' learning rates fall exponentially to this fraction by the end

    def validate(self) -> None:
        if self.iterations < 0:
            raise ValueError(f"refine: iterations must be >= 0, got {self.iterations}")
        if self.budget_s is not None and self.budget_s <= 0:
            raise ValueError(f"refine: budget_s must be > 0 or None, got {self.budget_s}")
        if not 0.0 < self.lr_decay <= 1.0:
            raise ValueError(f"refine: lr_decay must be in (0, 1], got {self.lr_decay}")


@dataclass
class RefineReport:
    steps: int
    seconds: float
    stopped_by_budget: bool
    loss_first: float                 # mean loss of the first and the last pass over the views
    loss_last: float
    losses: list = field(default_factory=list, repr=False)


class Refinement:
    def __init__(self, mapper, views: list[RefineView], settings: RefineSettings, seed: int = 0):
        settings.validate()
        if not views:
            raise ValueError("refine: no views to refine against")
        if mapper.scene_scale is None or not mapper.num_gaussians:
            raise ValueError("refine: the map is empty")
        self.mapper, self.views, self.settings = mapper, list(views), settings
        self.rng = np.random.default_rng(seed)
        self.optimizer = mapper.make_optimizer()
        self.base_lrs = [group["lr"] for group in self.optimizer.adam.param_groups]
        self._exposures(mapper)
        self.twists: dict[int, torch.Tensor] = {}
        if settings.refine_poses:
            self.twists = {v.view_id: torch.zeros(6, requires_grad=True) for v in self.views[1:]}
            self.pose_adam = torch.optim.Adam(list(self.twists.values()), lr=settings.lr_pose, eps=1e-15)

    def _exposures(self, mapper) -> None:
        """Every view's exposure is trained with the map, except the first view's (the colour gauge)."""
        first = self.views[0].view_id
        for view in self.views:
            if view.view_id not in mapper.exposures.params:
                raise KeyError(f"refine: the map has no exposure for view {view.view_id}")
            param = mapper.exposures.params[view.view_id]
            if view.view_id != first and not param.requires_grad:
                param.requires_grad_(True)
                self.optimizer.add_exposure(param, mapper.config.lr_exposure)

    def run(self, on_step=None) -> RefineReport:
        """Steps over the views in random passes until the step or the time budget is spent; `on_step()`
        after each (progress, stop requests)."""
        s = self.settings
        start = time.perf_counter()
        losses, stopped = [], False
        order: list[int] = []
        while len(losses) < s.iterations:
            if s.budget_s is not None and time.perf_counter() - start >= s.budget_s:
                stopped = True
                break
            if not order:
                order = list(self.rng.permutation(len(self.views)))
            self._set_learning_rates(len(losses) / max(1, s.iterations))
            losses.append(self._step(self.views[order.pop()]))
            if on_step is not None:
                on_step()
        n = len(self.views)
        return RefineReport(steps=len(losses), seconds=time.perf_counter() - start, stopped_by_budget=stopped,
                            loss_first=float(np.mean(losses[:n])) if losses else float("nan"),
                            loss_last=float(np.mean(losses[-n:])) if losses else float("nan"), losses=losses)

    def _set_learning_rates(self, progress: float) -> None:
        factor = self.settings.lr_decay ** progress
        for group, lr in zip(self.optimizer.adam.param_groups, self.base_lrs):
            if group["name"] in ("means", "log_scales"):
                group["lr"] = lr * factor

    def _step(self, view: RefineView) -> float:
        mapper, cfg = self.mapper, self.mapper.config
        target = view.target
        height, width = target.shape[1:]
        twist = self.twists.get(view.view_id)
        correction = None if twist is None else se3_exp(self._scaled(twist))
        out = mapper.render_differentiable(view.T_wc, view.intrinsics, width, height, correction)
        color = mapper.exposures.apply(view.view_id, out.color)
        loss = colour_loss(color, target, cfg.lambda_ssim)
        loss = loss + cfg.lambda_iso * isotropic_loss(mapper.model.params["log_scales"], mapper.scene_scale)
        self.optimizer.zero_grad()
        if twist is not None:
            self.pose_adam.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if twist is not None:
            self.pose_adam.step()
        return float(loss.detach())

    def _scaled(self, twist: torch.Tensor) -> torch.Tensor:
        """The twist in world units: its translation part is optimised in scene-scale units."""
        return torch.cat([twist[:3], twist[3:] * self.mapper.scene_scale])

    def poses(self) -> dict[int, np.ndarray]:
        """Every view's camera-to-world pose after the refinement."""
        return {v.view_id: corrected_pose(v.T_wc, self._scaled(self.twists[v.view_id])) if v.view_id in self.twists
                else v.T_wc for v in self.views}
