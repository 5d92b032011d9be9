"""Differentiable Gaussian-splat rasterizer with interchangeable backends.

Contract (the mapper codes against this)::

    from mapping.rasterize import rasterize, RenderOutput, available_backends
    out = rasterize(means, quats, scales, opacities, colors, viewmat, intrinsics, width, height,
                    backend="cpu", near=1e-3, far=1e10, background=None, tile_size=16)

Inputs (torch tensors, one dtype, float32 normally): means (N,3) world; quats (N,4) wxyz (normalised
here, so any non-zero quaternion works); scales (N,3) > 0 (linear, not log); opacities (N,) in (0,1);
colors (N,3); viewmat (4,4) world->camera (= inverse of T_wc; a viewmat that requires grad receives the
pose gradient through the projection's autograd, `cpu` and `torch` backends); intrinsics
(fx, fy, cx, cy) of the rendered image; width, height in pixels; near/far: Gaussians whose camera z is
not strictly inside (near, far) are culled -- pass `near` relative to the scene scale (e.g. a fraction of the
median depth), monocular maps have no metric scale; background (3,) composited behind the splats, or None
(black); tile_size: square screen tiles used for binning.

Output `RenderOutput` (inputs' dtype and device): color (3,H,W); depth (1,H,W) = sum_i w_i z_i, the
accumulated camera-z depth, NOT normalised (expected depth = depth / alpha where alpha > 0); alpha (1,H,W)
= sum_i w_i; radii (N,) screen radius in pixels, 0 for Gaussians that touched no tile (culled or
off-screen; useful for densification statistics). color, depth and alpha are differentiable w.r.t. means,
quats, scales, opacities, colors and (cpu, torch) viewmat.

Model (3DGS EWA splatting, see `projection.py`): 2D covariance J W Sigma W^T J^T + 0.3 I, pixel centres at
(u + 0.5, v + 0.5), w_i = alpha_i T_i with alpha_i = min(0.99, o_i exp(-0.5 d^T Sigma_i^-1 d)), Gaussians
with alpha < 1/255 skipped, a pixel stops before the transmittance would fall below 1e-4, per-tile lists
sorted front to back by camera z, a Gaussian is binned to every tile its 3-sigma square touches.

Backends: `torch` -- plain torch reference with autograd (slow; the test oracle); `cpu` -- numba kernels
parallel over tiles with an analytic backward, equal to `torch` to float32 precision; `gsplat` -- the
gsplat CUDA library (optional extra `cuda`), same conventions.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from .cpu_backend import composite_cpu
from .gsplat_backend import gsplat_unavailable_reason, rasterize_gsplat
from .projection import project_gaussians, visible_rows
from .tiling import bin_gaussians
from .torch_backend import composite_torch

__all__ = ["rasterize", "visible_rows", "RenderOutput", "available_backends", "BACKENDS", "DEFAULT_FAR"]

BACKENDS = ("torch", "cpu", "gsplat")
DEFAULT_FAR = 1e10


@dataclass
class RenderOutput:
    color: torch.Tensor   # (3,H,W)
    depth: torch.Tensor   # (1,H,W) accumulated sum_i w_i z_i
    alpha: torch.Tensor   # (1,H,W) sum_i w_i
    radii: torch.Tensor   # (N,) pixels, 0 where the Gaussian touched no tile


def available_backends() -> list[str]:
    """Backends that can run in this process (`gsplat` only with CUDA torch and gsplat installed)."""
    return ["torch", "cpu"] + (["gsplat"] if gsplat_unavailable_reason() is None else [])


def _check_inputs(means, quats, scales, opacities, colors, viewmat, intrinsics, width, height,
                  backend, near, far, background, tile_size):
    if backend not in BACKENDS:
        raise ValueError(f"rasterize: unknown backend {backend!r}; expected one of {BACKENDS}")
    if means.dim() != 2 or means.shape[1] != 3:
        raise ValueError(f"rasterize: means must be (N,3), got {tuple(means.shape)}")
    n = means.shape[0]
    for name, tensor, shape in (("quats", quats, (n, 4)), ("scales", scales, (n, 3)),
                                ("opacities", opacities, (n,)), ("colors", colors, (n, 3)),
                                ("viewmat", viewmat, (4, 4))):
        if tuple(tensor.shape) != shape:
            raise ValueError(f"rasterize: {name} must have shape {shape}, got {tuple(tensor.shape)}")
    for name, tensor in (("quats", quats), ("scales", scales), ("opacities", opacities), ("colors", colors)):
        if tensor.dtype != means.dtype:
            raise ValueError(f"rasterize: {name} has dtype {tensor.dtype}, means have {means.dtype}")
    if len(intrinsics) != 4:
        raise ValueError(f"rasterize: intrinsics must be (fx, fy, cx, cy), got {intrinsics!r}")
    if int(width) != width or int(height) != height or width <= 0 or height <= 0:
        raise ValueError(f"rasterize: width and height must be positive integers, got {width}x{height}")
    if int(tile_size) != tile_size or tile_size <= 0:
        raise ValueError(f"rasterize: tile_size must be a positive integer, got {tile_size}")
    if not 0.0 < near < far:
        raise ValueError(f"rasterize: need 0 < near < far, got near={near}, far={far}")
    if background is not None and tuple(background.shape) != (3,):
        raise ValueError(f"rasterize: background must be (3,) or None, got {tuple(background.shape)}")
    if backend == "cpu" and means.device.type != "cpu":
        raise ValueError(f"rasterize: backend 'cpu' needs CPU tensors, got means on {means.device}")
    if backend == "gsplat" and means.device.type != "cuda" and gsplat_unavailable_reason() is None:
        raise ValueError(f"rasterize: backend 'gsplat' needs CUDA tensors, got means on {means.device}")


def rasterize(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
              colors: torch.Tensor, viewmat: torch.Tensor, intrinsics: Sequence[float], width: int,
              height: int, backend: str = "torch", near: float = 1e-3, far: float = DEFAULT_FAR,
              background: torch.Tensor | None = None, tile_size: int = 16) -> RenderOutput:
    """Render N Gaussians into one pinhole view; see the module docstring for the full contract."""
    _check_inputs(means, quats, scales, opacities, colors, viewmat, intrinsics, width, height,
                  backend, near, far, background, tile_size)
    width, height, tile_size = int(width), int(height), int(tile_size)
    if backend == "gsplat":
        reason = gsplat_unavailable_reason()
        if reason is not None:
            raise RuntimeError(reason)
        color, depth, alpha, radii = rasterize_gsplat(means, quats, scales, opacities, colors, viewmat,
                                                      intrinsics, width, height, near, far, background,
                                                      tile_size)
        return RenderOutput(color=color, depth=depth, alpha=alpha, radii=radii)

    viewmat = viewmat.to(means.dtype)
    bg = torch.zeros(3, dtype=means.dtype, device=means.device) if background is None \
        else background.to(means)
    proj = project_gaussians(means, quats, scales, viewmat, intrinsics, width, height, near, far)
    bins = bin_gaussians(proj.means2d.detach().cpu().numpy(), proj.radii.cpu().numpy(),
                         proj.depths.detach().cpu().numpy(), width, height, tile_size)
    composite = composite_cpu if backend == "cpu" else composite_torch
    color, depth, alpha = composite(proj.means2d, proj.conics, opacities[proj.indices], colors[proj.indices],
                                    proj.depths, bins, width, height, tile_size, bg)

    touched = np.zeros(proj.indices.shape[0], dtype=bool)
    touched[bins.gauss_ids] = True
    radii = torch.zeros(means.shape[0], dtype=means.dtype, device=means.device)
    radii[proj.indices] = torch.where(torch.from_numpy(touched).to(means.device), proj.radii,
                                      torch.zeros_like(proj.radii))
    return RenderOutput(color=color, depth=depth, alpha=alpha, radii=radii)
