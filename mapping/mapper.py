"""The 3DGS mapper: keyframes in, an optimised Gaussian map out.

Per new keyframe the pipeline calls `add_keyframe` (seed Gaussians where the map does not explain
the view yet) and `optimize` (Adam over a window of the most recent keyframes plus a few random
older ones, with densify/prune and periodic opacity reset). Pose or depth updates from the back end
arrive through `update_keyframes`, which deforms the map. `finalize` runs the closing colour
refinement over all keyframes. Everything is seeded: two runs with the same inputs are identical.

Intrinsics follow the data convention (`fgslam.data.Camera`: pixel (u, v) is centred at (u, v)).
The rasterizer centres pixels at (u + 0.5, v + 0.5), so the mapper shifts the principal point by
half a pixel whenever it rasterizes; callers never see that convention.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from mapping.atomic import atomic_path
from mapping.config import MapperConfig
from mapping.deform import deform_keyframe
from mapping.densify import densify_and_prune, reset_opacity, view_space_gradient
from mapping.exposure import Exposures
from mapping.gaussians import GaussianModel
from mapping.initialize import seed_from_depth, unexplained_mask
from mapping.losses import colour_loss, depth_loss, isotropic_loss
from mapping.optim import MapOptimizer
from mapping.ply import load_ply, save_ply
from mapping.rasterize import DEFAULT_FAR, RenderOutput, rasterize, visible_rows


@dataclass
class View:
    """What one optimisation step fits: a keyframe's image and proxy depth at the mapping resolution."""
    image: torch.Tensor        # (3, h, w) float32 in [0, 1]
    depth: torch.Tensor | None # (h, w) proxy depth, 0 = invalid; None: not kept (full-resolution colour steps)
    intrinsics: tuple          # (fx, fy, cx, cy) of this resolution, data convention

    @property
    def size(self) -> tuple[int, int]:
        return self.image.shape[2], self.image.shape[1]


@dataclass
class Keyframe:
    kf_id: int
    stored_image: torch.Tensor # (3, H, W) float32 in [0, 1] or uint8 (a quarter of the memory, what 8-bit video
                               # holds); may be a view of the caller's (H, W, 3) array
    depth: torch.Tensor | None # (H, W) proxy depth, 0 = invalid; None once seeded, unless the view is the keyframe
    T_wc: np.ndarray           # (4, 4) float64 camera-to-world
    intrinsics: tuple          # (fx, fy, cx, cy)
    factor: int = 1            # the optimisation view's downsampling (`Mapper` sets it) ...
    view_depth: torch.Tensor | None = None   # ... and its proxy depth, (H / factor, W / factor)

    @property
    def size(self) -> tuple[int, int]:
        return self.stored_image.shape[2], self.stored_image.shape[1]

    @property
    def image(self) -> torch.Tensor:
        """(3, H, W) float32 in [0, 1]; made from 8-bit storage when a step asks for it (a fraction of a
        millisecond)."""
        if self.stored_image.dtype == torch.uint8:
            return self.stored_image.to(torch.float32) / 255.0
        return self.stored_image

    @property
    def view(self) -> View:
        """What an optimisation step fits: the image is block-averaged when a step asks for it (a fraction of
        a millisecond) rather than stored, so a keyframe keeps one image."""
        return downsampled_view(self, self.factor, self.view_depth)


@dataclass
class MapRender:
    color: torch.Tensor   # (3, H, W), exposure-corrected when rendered for a keyframe
    depth: torch.Tensor   # (H, W) expected depth sum(w z) / alpha; 0 where alpha < 1e-3
    alpha: torch.Tensor   # (H, W)


class Mapper:
    def __init__(self, config: MapperConfig | Mapping, seed: int = 0):
        self.config = config if isinstance(config, MapperConfig) else MapperConfig.from_dict(config)
        self.model = GaussianModel(self.config.sh_degree)
        self.exposures = Exposures()
        self.keyframes: dict[int, Keyframe] = {}
        self.scene_scale: float | None = None    # median depth of the first keyframe
        self.steps = 0                           # optimisation steps so far (opacity reset clock)
        self.last_novelty = 1.0                  # unexplained fraction of the newest keyframe's valid pixels
        self._optimizer: MapOptimizer | None = None
        self._rng = np.random.default_rng(seed)
        self._generator = torch.Generator().manual_seed(seed)
        self._grad_sum = torch.zeros(0)
        self._grad_count = torch.zeros(0)

    # ----------------------------------------------------------------------------------- inputs
    def add_keyframe(self, kf_id: int, image, depth, T_wc, intrinsics) -> int:
        """Register a keyframe and seed Gaussians where the map does not explain it yet.
        `image` (3, H, W) float in [0, 1] or uint8 (kept as given), `depth` (H, W) proxy depth (0 = invalid),
        `T_wc` (4, 4).
        Returns the number of new Gaussians."""
        kf = _make_keyframe(kf_id, image, depth, T_wc, intrinsics)
        if kf_id in self.keyframes:
            raise ValueError(f"Mapper.add_keyframe: keyframe {kf_id} was already added")
        if self.scene_scale is None:
            valid = kf.depth[kf.depth > 0]
            if valid.numel() == 0:
                raise ValueError(f"Mapper.add_keyframe: keyframe {kf_id} (the first) has no valid depth")
            self.scene_scale = float(valid.median())
            self._optimizer = self.make_optimizer()
        kf.factor = self.config.downsample
        kf.view_depth = downsampled_view(kf, kf.factor).depth
        self.keyframes[kf_id] = kf
        trainable = self.config.exposure and len(self.keyframes) > 1
        exposure = self.exposures.add(kf_id, trainable)
        if trainable:
            self._optimizer.add_exposure(exposure, self.config.lr_exposure)
        count = self._seed(kf)
        if self.config.downsample > 1:
            kf.depth = None     # the steps fit `view.depth`; the full-resolution depth only seeds (memory per keyframe)
        return count

    def update_keyframes(self, poses: dict | None = None, depth_ratios: dict | None = None) -> int:
        """Apply back-end updates: new `T_wc` per keyframe id and/or a depth scale ratio
        (new / old) per keyframe id. Gaussians anchored to each keyframe follow (see deform.py)
        and the stored proxy depth is rescaled. Returns the number of Gaussians moved."""
        poses, depth_ratios = dict(poses or {}), dict(depth_ratios or {})
        unknown = sorted(k for k in set(poses) | set(depth_ratios) if k not in self.keyframes)
        if unknown:
            raise KeyError(f"Mapper.update_keyframes: unknown keyframe ids {unknown}")
        moved = 0
        for kf_id in sorted(set(poses) | set(depth_ratios)):
            kf = self.keyframes[kf_id]
            new_pose = _check_pose(poses.get(kf_id, kf.T_wc), f"poses[{kf_id}]")
            ratio = float(depth_ratios.get(kf_id, 1.0))
            moved += deform_keyframe(self.model, kf_id, kf.T_wc, new_pose, ratio)
            kf.T_wc = new_pose
            kf.view_depth = kf.view_depth * ratio
            if kf.depth is not None:
                kf.depth = kf.view_depth
        return moved

    def refit(self, kf_ids, steps_per_keyframe: int, on_step=None) -> float:
        """Short re-fit after a large update: `steps_per_keyframe` optimisation steps (colour + depth,
        no densification) per keyframe of `kf_ids`, in random order; returns the mean loss.

        Why: deformation moves each Gaussian with the keyframe that created it, but a Gaussian is seen
        from many keyframes (the first keyframe's Gaussians cover most views of a small scene). When an
        update changes the relative geometry of keyframes that see the same Gaussians (a loop closure
        bends the trajectory), no per-anchor motion keeps every view aligned; the views that moved are
        re-fitted instead. `on_step` as in `optimize`."""
        ids = sorted(set(int(k) for k in kf_ids))
        unknown = [k for k in ids if k not in self.keyframes]
        if unknown:
            raise KeyError(f"Mapper.refit: unknown keyframe ids {unknown}")
        order = self._schedule(ids, steps_per_keyframe * len(ids)) if ids else []
        return self._plain_steps(order, on_step, use_depth=True)

    # ----------------------------------------------------------------------------- optimisation
    def optimize(self, iters: int | None = None, on_step=None) -> float:
        """Optimise the window (recent + random older keyframes); returns the mean loss. `on_step()`, if
        given, is called after every whole step: an exception it raises (a stop request) ends the
        optimisation there, with the map consistent.

        Without `iters`, the budget follows what the newest keyframe brought: `iters_per_keyframe` times
        `explained_iters_fraction` for a view the map explained fully, the whole budget for one it did not
        explain at all (the first keyframe), in proportion to the unexplained fraction of its valid pixels
        in between. A keyframe that sees an already mapped part of the scene (most of a handheld video of
        one room) then costs a few steps, one that opens a new part the full budget."""
        if iters is None:
            cfg = self.config
            share = cfg.explained_iters_fraction + (1.0 - cfg.explained_iters_fraction) * self.last_novelty
            iters = max(1, round(cfg.iters_per_keyframe * share))
        window = self._window()
        losses = []
        for view in self._schedule(window, iters):
            losses.append(self._step(view, use_depth=True, track_gradients=True))
            cfg = self.config
            if cfg.densify_every and self.steps % cfg.densify_every == 0:
                self._densify()
            if cfg.opacity_reset_every and self.steps % cfg.opacity_reset_every == 0:
                reset_opacity(self.model, cfg.opacity_reset_value)
                self._optimizer.reset_state("opacity_logits")
            if on_step is not None:
                on_step()
        return float(np.mean(losses)) if losses else float("nan")

    def finalize(self, iters: int | None = None, on_step=None) -> float:
        """Colour refinement over all keyframes (colour + isotropic loss, no depth term: the
        proxy depth has done its job of placing the geometry); returns the mean loss of its
        full-resolution steps (of all, when none is). Coarse to fine: the last `final_full_resolution`
        of the steps fit the full images, the ones before them the optimisation resolution, at a
        quarter of the cost each. `on_step()`, if given, is called after every step (progress display)."""
        cfg = self.config
        iters = cfg.final_iters if iters is None else iters
        order = self._schedule(list(self.keyframes), iters)
        fine = iters if cfg.downsample == 1 else round(iters * cfg.final_full_resolution)
        coarse = self._plain_steps(order[:iters - fine], on_step, use_depth=False)
        return self._plain_steps(order[iters - fine:], on_step, use_depth=False, full_resolution=True) if fine \
            else coarse

    # ---------------------------------------------------------------------------------- outputs
    def render(self, T_wc, intrinsics, width: int, height: int, kf_id: int | None = None) -> MapRender:
        """Render the map from any camera; `kf_id` applies that keyframe's exposure."""
        if self.scene_scale is None:
            raise RuntimeError("Mapper.render: the map is empty (add a keyframe first)")
        T_wc = _check_pose(T_wc, "T_wc")
        with torch.no_grad():
            out = self._rasterize(T_wc, tuple(float(v) for v in intrinsics), int(width), int(height))
            color = self.exposures.apply(kf_id, out.color) if kf_id is not None else out.color
            alpha = out.alpha[0]
            depth = torch.where(alpha > 1e-3, out.depth[0] / alpha.clamp_min(1e-3),
                                torch.zeros_like(alpha))
        return MapRender(color=color.clamp(0.0, 1.0), depth=depth, alpha=alpha)

    def render_differentiable(self, T_wc, intrinsics, width: int, height: int,
                              pose_correction: torch.Tensor | None = None) -> RenderOutput:
        """The raw render (accumulated depth, no exposure) with gradients, for an optimisation of the
        caller's own (mapping/refine.py); `pose_correction` as in `_rasterize`."""
        return self._rasterize(_check_pose(T_wc, "T_wc"), tuple(float(v) for v in intrinsics), int(width),
                               int(height), pose_correction)

    @property
    def num_gaussians(self) -> int:
        return len(self.model)

    def save(self, path, state_path) -> None:
        """The map as a 3DGS PLY at `path` (mapping/ply.py) and what its renders need besides, at `state_path`
        (.npz: scene scale, SH degree, each keyframe's exposure). The state is written first, so a PLY always
        has its state beside it."""
        if self.scene_scale is None:
            raise RuntimeError("Mapper.save: the map is empty (add a keyframe first)")
        ids = sorted(self.exposures.params)
        exposures = (np.stack([self.exposures.params[k].detach().numpy() for k in ids]) if ids
                     else np.zeros((0, 3, 4), np.float32))
        with atomic_path(state_path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, scene_scale=self.scene_scale, sh_degree=self.model.sh_degree,
                         exposure_ids=np.array(ids, np.int64), exposures=exposures)
        save_ply(path, self.model)

    @classmethod
    def load(cls, path, state_path, config: MapperConfig | Mapping, seed: int = 0) -> Mapper:
        """A mapper holding the map `save` wrote, rendering as the saved one did (same `config`), with no
        keyframes (their images and depths are the caller's); its exposures are fixed until a refinement
        trains them. A state without an SH degree (written before it was kept) takes the PLY's."""
        with np.load(state_path) as state:
            degree = int(state["sh_degree"]) if "sh_degree" in state.files else None
            scene_scale = float(state["scene_scale"])
            exposures = dict(zip(state["exposure_ids"].tolist(), state["exposures"]))
        mapper = cls(config, seed)
        mapper.model = load_ply(path, degree)
        mapper.scene_scale = scene_scale
        for kf_id, exposure in exposures.items():
            mapper.exposures.add(int(kf_id), trainable=False, value=torch.from_numpy(exposure))
        return mapper

    # -------------------------------------------------------------------------------- internals
    def make_optimizer(self) -> MapOptimizer:
        """Adam over the Gaussians at the configured learning rates (the mapper's own, or a refinement's)."""
        cfg = self.config
        return MapOptimizer(self.model, {
            "means": cfg.lr_means * self.scene_scale, "log_scales": cfg.lr_log_scales,
            "quats": cfg.lr_quats, "opacity_logits": cfg.lr_opacity, "sh_dc": cfg.lr_sh_dc,
            "sh_rest": cfg.lr_sh_rest})

    def _rasterize(self, T_wc: np.ndarray, intrinsics, width: int, height: int,
                   pose_correction: torch.Tensor | None = None) -> RenderOutput:
        """Render the active set: only the Gaussians that may touch this view are gathered, activated and
        projected (same image and gradients as the whole map, at a cost that follows the view).
        `pose_correction` (4, 4), if given, left-multiplies the world-to-camera transform and receives its
        gradient (mapping/pose.py; the refinement's pose steps)."""
        fx, fy, cx, cy = intrinsics
        intrinsics = (fx, fy, cx + 0.5, cy + 0.5)
        near = self.config.near * self.scene_scale
        viewmat = torch.from_numpy(np.linalg.inv(T_wc)).to(torch.float32)
        if pose_correction is not None:
            viewmat = pose_correction.to(torch.float32) @ viewmat
        params = self.model.params
        rows = visible_rows(params["means"].detach(), params["log_scales"].detach().exp(), viewmat.detach(),
                            intrinsics, width, height, near, DEFAULT_FAR)
        act = self.model.activated(rows)
        centre = torch.from_numpy(T_wc[:3, 3]).to(torch.float32)
        out = rasterize(act.means, act.quats, act.scales, act.opacities, self.model.colors(centre, rows),
                        viewmat, intrinsics, width, height, backend=self.config.backend, near=near, far=DEFAULT_FAR)
        radii = torch.zeros(len(self.model), dtype=out.radii.dtype)
        radii[rows] = out.radii
        return RenderOutput(color=out.color, depth=out.depth, alpha=out.alpha, radii=radii)

    def _seed(self, kf: Keyframe) -> int:
        cfg = self.config
        width, height = kf.size
        if len(self.model):
            with torch.no_grad():
                out = self._rasterize(kf.T_wc, kf.intrinsics, width, height)
            mask = unexplained_mask(kf.depth, out.alpha, out.depth, cfg.init_alpha_threshold,
                                    cfg.init_depth_tolerance)
        else:
            mask = kf.depth > 0
        self.last_novelty = float(mask.sum()) / max(1, int((kf.depth > 0).sum()))
        new = seed_from_depth(kf.image, kf.depth, torch.from_numpy(kf.T_wc), kf.intrinsics, mask,
                              cfg.init_stride, cfg.init_opacity, self._generator,
                              existing_means=self.model.params["means"])
        count = new["means"].shape[0]
        if count == 0:
            return 0
        new = self.model.new_tensors(**new)
        n = len(self.model)
        params = {k: torch.cat([v.detach(), new[k]]) for k, v in self.model.params.items()}
        anchor = torch.cat([self.model.anchor, torch.full((count,), kf.kf_id, dtype=torch.int64)])
        source = torch.cat([torch.arange(n), torch.full((count,), -1)])
        self._install(params, anchor, source)
        return count

    def _install(self, params: dict, anchor: torch.Tensor, source: torch.Tensor) -> None:
        """Replace the Gaussian set; Adam state and gradient statistics follow `source`."""
        self._optimizer.remap(params, anchor, source)
        inherit = source >= 0
        idx = source.clamp_min(0)
        if len(self._grad_sum):
            self._grad_sum = torch.where(inherit, self._grad_sum[idx], 0.0)
            self._grad_count = torch.where(inherit, self._grad_count[idx], 0.0)
        else:
            self._grad_sum = torch.zeros(len(source))
            self._grad_count = torch.zeros(len(source))

    def _window(self) -> list[int]:
        ids = list(self.keyframes)
        recent, older = ids[-self.config.window:], ids[:-self.config.window]
        if older and self.config.random_older:
            picks = self._rng.choice(len(older), min(self.config.random_older, len(older)),
                                     replace=False)
            recent += [older[i] for i in sorted(picks)]
        return recent

    def _schedule(self, ids: list[int], iters: int) -> list[int]:
        """`iters` views: the ids in random order, repeated (every view gets its turn)."""
        order: list[int] = []
        while len(order) < iters:
            order += [ids[i] for i in self._rng.permutation(len(ids))]
        return order[:iters]

    def _plain_steps(self, order: list[int], on_step, **step_options) -> float:
        """One step per keyframe id of `order` (no densification), `on_step()` after each; the mean loss."""
        losses = []
        for kf_id in order:
            losses.append(self._step(kf_id, track_gradients=False, **step_options))
            if on_step is not None:
                on_step()
        return float(np.mean(losses)) if losses else float("nan")

    def _step(self, kf_id: int, use_depth: bool, track_gradients: bool, full_resolution: bool = False) -> float:
        cfg = self.config
        kf = self.keyframes[kf_id]
        view = downsampled_view(kf, 1) if full_resolution else kf.view
        width, height = view.size
        out = self._rasterize(kf.T_wc, view.intrinsics, width, height)
        color = self.exposures.apply(kf_id, out.color)
        loss = colour_loss(color, view.image, cfg.lambda_ssim)
        loss = loss + cfg.lambda_iso * isotropic_loss(self.model.params["log_scales"], self.scene_scale)
        if use_depth:
            loss = loss + cfg.lambda_depth * depth_loss(out.depth[0], out.alpha[0], view.depth,
                                                        self.scene_scale)
        self._optimizer.zero_grad()
        loss.backward()
        if track_gradients:
            means = self.model.params["means"]
            visible = out.radii > 0
            viewmat = torch.from_numpy(np.linalg.inv(kf.T_wc))
            grad = view_space_gradient(means.grad, means.detach(), viewmat, view.intrinsics,
                                       width, height)
            self._grad_sum += torch.where(visible, grad, 0.0)
            self._grad_count += visible.to(torch.float32)
        self._optimizer.step()
        self.steps += 1
        return float(loss.detach())

    def _densify(self) -> None:
        cfg = self.config
        mean_grad = self._grad_sum / self._grad_count.clamp_min(1.0)
        params, anchor, source = densify_and_prune(
            self.model, mean_grad, cfg.densify_grad_threshold, cfg.split_scale * self.scene_scale,
            cfg.prune_opacity, cfg.prune_scale * self.scene_scale, self._generator)
        self._install(params, anchor, source)
        self._grad_sum.zero_()
        self._grad_count.zero_()


def downsampled_view(kf: Keyframe, factor: int, depth: torch.Tensor | None = None) -> View:
    """The keyframe at 1/factor resolution: factor x factor blocks averaged (depth over its valid pixels
    only, unless `depth` gives the view's depth already), the intrinsics of the block centres (pixel (u, v)
    centred at (u, v): a block's centre is at factor * u' + (factor - 1) / 2 in the full image). Factor 1
    shares the keyframe's own tensors."""
    if factor == 1:
        return View(kf.image, kf.depth if depth is None else depth, kf.intrinsics)
    image = torch.nn.functional.avg_pool2d(kf.image[None], factor)[0]    # every step asks: the fastest block mean
    if depth is None:
        width, height = kf.size[0] // factor, kf.size[1] // factor
        cropped = kf.depth[:height * factor, :width * factor]
        blocks = cropped.unflatten(-1, (width, factor)).unflatten(-3, (height, factor))
        valid = (blocks > 0).to(blocks.dtype)
        depth = ((blocks * valid).sum(dim=(-3, -1)) / valid.sum(dim=(-3, -1)).clamp_min(1.0)).contiguous()
    fx, fy, cx, cy = kf.intrinsics
    half = (factor - 1) / 2
    return View(image.contiguous(), depth, (fx / factor, fy / factor, (cx - half) / factor, (cy - half) / factor))


def _check_pose(T_wc, name: str) -> np.ndarray:
    T = np.asarray(T_wc, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"Mapper: {name} must be a finite 4x4 camera-to-world matrix, got shape {T.shape}")
    return T


def _make_keyframe(kf_id, image, depth, T_wc, intrinsics) -> Keyframe:
    image = torch.as_tensor(image)
    if image.dtype != torch.uint8:
        image = image.to(torch.float32)
    depth = torch.as_tensor(depth, dtype=torch.float32)
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"Mapper: keyframe {kf_id} image must be (3, H, W), got {tuple(image.shape)}")
    if tuple(depth.shape) != tuple(image.shape[1:]):
        raise ValueError(f"Mapper: keyframe {kf_id} depth must be (H, W) = {tuple(image.shape[1:])}, "
                         f"got {tuple(depth.shape)}")
    if len(intrinsics) != 4:
        raise ValueError(f"Mapper: keyframe {kf_id} intrinsics must be (fx, fy, cx, cy)")
    depth = torch.where(torch.isfinite(depth) & (depth > 0), depth, torch.zeros_like(depth))
    return Keyframe(int(kf_id), image, depth, _check_pose(T_wc, f"keyframe {kf_id} T_wc"),
                    tuple(float(v) for v in intrinsics))
