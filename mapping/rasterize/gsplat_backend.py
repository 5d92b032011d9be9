"""`gsplat` backend: the CUDA rasterizer of the field (optional extra `cuda`), same output convention.

gsplat's "RGB+D" mode returns the accumulated (unnormalised) depth sum_i w_i z_i, which is our `depth`.
The background is composited here as `color + (1 - alpha) * background`, which equals our
`T_final * background` and avoids gsplat applying it to the depth channel as well.
"""
from __future__ import annotations

import importlib.util

import torch

INSTALL_HINT = "install the optional extra: pip install 'fgslam[cuda]' (gsplat) with a CUDA build of torch"


def gsplat_unavailable_reason() -> str | None:
    """None when the backend can run, else why not."""
    if not torch.cuda.is_available():
        return f"backend 'gsplat' needs torch with CUDA, but torch.cuda.is_available() is False; {INSTALL_HINT}"
    if importlib.util.find_spec("gsplat") is None:
        return f"backend 'gsplat' needs the gsplat package, which is not installed; {INSTALL_HINT}"
    return None


def rasterize_gsplat(means, quats, scales, opacities, colors, viewmat, intrinsics, width, height,
                     near, far, background, tile_size):
    """-> color (3,H,W), depth (1,H,W), alpha (1,H,W), radii (N,) on the inputs' (CUDA) device."""
    reason = gsplat_unavailable_reason()
    if reason is not None:
        raise RuntimeError(reason)
    from gsplat import rasterization

    device = means.device
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    ks = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=means.dtype, device=device)
    render, render_alpha, meta = rasterization(
        means=means, quats=quats, scales=scales, opacities=opacities, colors=colors,
        viewmats=viewmat.to(device=device, dtype=means.dtype)[None], Ks=ks[None],
        width=width, height=height, near_plane=near, far_plane=far, eps2d=0.3,
        packed=False, tile_size=tile_size, render_mode="RGB+D", rasterize_mode="classic")
    color = render[0, ..., :3].permute(2, 0, 1)
    depth = render[0, ..., 3][None]
    alpha = render_alpha[0, ..., 0][None]
    if background is not None:
        color = color + (1.0 - alpha) * background.to(color)[:, None, None]
    radii = meta["radii"][0]
    if radii.dim() == 2:                  # gsplat >= 1.5 reports (x, y) radii
        radii = radii.max(dim=-1).values
    return color, depth, alpha, radii.to(means.dtype)
