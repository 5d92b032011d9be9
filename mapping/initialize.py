"""Seeding new Gaussians from a keyframe's (proxy) depth where the map does not yet explain it.

One candidate pixel per `stride x stride` cell (at a seeded random offset, so successive keyframes
do not seed the same lattice) is back-projected with its depth. A Gaussian starts isotropic, with
a radius equal to the root-mean-square distance to its three nearest neighbours (the 3DGS rule),
found with scipy's cKDTree over the new points together with the existing map, and never smaller
than the pixel footprint at that depth (so a lone point still covers its pixel).
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from mapping.sh import rgb_to_dc


def unexplained_mask(depth: torch.Tensor, rendered_alpha: torch.Tensor,
                     rendered_depth: torch.Tensor, alpha_threshold: float,
                     depth_tolerance: float) -> torch.Tensor:
    """Pixels (H, W) with valid depth that the map leaves empty (alpha below the threshold) or
    where the observed surface lies in front of the rendered one (something new appeared).

    `rendered_depth` is the accumulated depth sum(w z) and is normalised by alpha here.
    """
    alpha = rendered_alpha.reshape(depth.shape)
    expected = rendered_depth.reshape(depth.shape) / alpha.clamp_min(1e-6)
    empty = alpha < alpha_threshold
    in_front = depth * (1.0 + depth_tolerance) < expected
    return (depth > 0) & (empty | in_front)


def seed_from_depth(image: torch.Tensor, depth: torch.Tensor, T_wc: torch.Tensor,
                    intrinsics, mask: torch.Tensor, stride: int, opacity: float,
                    generator: torch.Generator, existing_means: torch.Tensor | None = None) -> dict:
    """New Gaussian parameters (dict of tensors, PARAM_NAMES without sh_rest) for the masked
    pixels of one keyframe. `image` (3, H, W), `depth` (H, W), `T_wc` (4, 4), all torch."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    height, width = depth.shape
    offset = torch.randint(0, stride, (2,), generator=generator)
    v = torch.arange(int(offset[0]), height, stride)
    u = torch.arange(int(offset[1]), width, stride)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    vv, uu = vv.reshape(-1), uu.reshape(-1)
    keep = mask[vv, uu]
    vv, uu = vv[keep], uu[keep]
    z = depth[vv, uu].to(torch.float64)
    # data convention: pixel (u, v) has its centre at (u, v) (see Mapper._raster_intrinsics)
    camera_points = torch.stack([(uu - cx) / fx * z, (vv - cy) / fy * z, z], dim=-1)
    T = T_wc.to(torch.float64)
    world = camera_points @ T[:3, :3].T + T[:3, 3]
    radius = _neighbour_radius(world.numpy(), None if existing_means is None
                               else existing_means.detach().to(torch.float64).numpy())
    footprint = z.numpy() / min(fx, fy)
    radius = np.maximum(radius, footprint)
    n = world.shape[0]
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    logit = float(np.log(opacity / (1.0 - opacity)))
    return {"means": world.to(torch.float32),
            "log_scales": torch.from_numpy(np.log(radius)).to(torch.float32)[:, None].repeat(1, 3),
            "quats": quats,
            "opacity_logits": torch.full((n,), logit),
            "sh_dc": rgb_to_dc(image[:, vv, uu].T.to(torch.float32))}


def _neighbour_radius(points: np.ndarray, existing: np.ndarray | None, k: int = 3) -> np.ndarray:
    """RMS distance from each of `points` to its k nearest other points (new or existing)."""
    if len(points) == 0:
        return np.zeros(0)
    cloud = points if existing is None or len(existing) == 0 else np.concatenate([points, existing])
    kk = min(k + 1, len(cloud))
    if kk < 2:
        return np.zeros(len(points))   # no neighbour: the pixel footprint decides
    distances, _ = cKDTree(cloud).query(points, k=kk)
    distances = distances[:, 1:]   # the first neighbour is the point itself
    return np.sqrt(np.mean(distances ** 2, axis=1))
