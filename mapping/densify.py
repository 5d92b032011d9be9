"""Adaptive density control (3DGS): clone small Gaussians and split large ones where the
view-space positional gradient is high, prune transparent or huge ones, reset opacity.

The rasterizer does not hand out the 2D means, so the view-space gradient is recovered from the
3D mean gradient: for camera point p = R m + t and pixel u = f p_xy / p_z + c, the gradient that
reaches p through u is dL/dp_xy = (f / z) dL/du, hence dL/du = (z / f) (R dL/dm)_xy. It is scaled by
half the image size, the NDC units of 3DGS. 3DGS's threshold (2e-4) is tuned for megapixel images
where a Gaussian covers a tiny part of the view; at the CPU sizes here each one covers far more of
the (mean) loss, so the default is 5x higher (1e-3: against 2e-3 the demo scene's map holds 1.8x the
Gaussians and gains 1.2 dB; the numbers are in docs/RESULTS.md).

Each function returns `(params, anchor, source)` for `MapOptimizer.remap`: the new rows and, per
row, the old row whose Adam state it keeps (-1: fresh state, as 3DGS does for new Gaussians).
"""
from __future__ import annotations

import math

import torch

from mapping.gaussians import PARAM_NAMES, GaussianModel
from mapping.quaternion import quat_to_matrix


def view_space_gradient(means_grad: torch.Tensor, means: torch.Tensor, viewmat: torch.Tensor,
                        intrinsics, width: int, height: int) -> torch.Tensor:
    """Norm of dL/d(2D mean) per Gaussian, in 3DGS NDC units."""
    fx, fy = float(intrinsics[0]), float(intrinsics[1])
    R, t = viewmat[:3, :3].to(means.dtype), viewmat[:3, 3].to(means.dtype)
    z = (means @ R[2] + t[2]).clamp_min(1e-12)
    grad_camera = means_grad @ R.T
    gx = grad_camera[:, 0] * z / fx * (0.5 * width)
    gy = grad_camera[:, 1] * z / fy * (0.5 * height)
    return torch.sqrt(gx * gx + gy * gy)


def densify_and_prune(model: GaussianModel, mean_grad: torch.Tensor, grad_threshold: float,
                      split_size: float, prune_opacity: float, prune_size: float,
                      generator: torch.Generator):
    """Clone (max scale <= split_size) or split in two (larger) every Gaussian whose mean
    view-space gradient reaches `grad_threshold`; drop those with opacity < prune_opacity or
    max scale > prune_size. Sizes are world lengths."""
    p = {k: v.detach() for k, v in model.params.items()}
    n = len(model)
    max_scale = torch.exp(p["log_scales"]).max(dim=1).values
    prune = (torch.sigmoid(p["opacity_logits"]) < prune_opacity) | (max_scale > prune_size)
    grow = (mean_grad >= grad_threshold) & ~prune
    split = grow & (max_scale > split_size)
    clone = grow & ~split
    keep = ~prune & ~split
    rows = torch.arange(n)
    split_rows = rows[split].repeat(2)
    children = {k: v[split_rows].clone() for k, v in p.items()}
    if len(split_rows):
        scales = torch.exp(children["log_scales"])
        offsets = torch.randn(scales.shape, generator=generator) * scales
        rotation = quat_to_matrix(children["quats"])
        children["means"] = children["means"] + (rotation @ offsets.unsqueeze(-1)).squeeze(-1)
        children["log_scales"] = children["log_scales"] - math.log(1.6)
    clone_rows = rows[clone]
    params = {k: torch.cat([p[k][keep], p[k][clone_rows], children[k]]) for k in PARAM_NAMES}
    anchor = torch.cat([model.anchor[keep], model.anchor[clone_rows], model.anchor[split_rows]])
    source = torch.cat([rows[keep], torch.full((len(clone_rows) + len(split_rows),), -1)])
    return params, anchor, source


def reset_opacity(model: GaussianModel, value: float) -> None:
    """Clamp every opacity to at most `value` (3DGS's periodic reset against floaters)."""
    limit = math.log(value / (1.0 - value))
    with torch.no_grad():
        model.params["opacity_logits"].clamp_(max=limit)
