"""Reference compositor in plain torch (autograd backward): the test oracle for the `cpu` kernel.

For every tile it evaluates all of the tile's Gaussians at all of its pixels at once, then applies the
3DGS compositing rules with a cumulative product. Readable, slow, and exactly the rules the fused kernel
implements (see `composite_tile`).
"""
from __future__ import annotations

import torch

from .tiling import TileBins

MAX_ALPHA = 0.99
MIN_ALPHA = 1.0 / 255.0
MIN_TRANSMITTANCE = 1e-4


def gaussian_power(pixels: torch.Tensor, means2d: torch.Tensor, conics: torch.Tensor) -> torch.Tensor:
    """-0.5 d^T Sigma^-1 d for pixels (P,2) x Gaussians (K,2) -> (P,K), d = pixel - mean."""
    d = pixels[:, None, :] - means2d[None, :, :]
    a, b, c = conics[:, 0], conics[:, 1], conics[:, 2]
    return -0.5 * (a * d[..., 0] ** 2 + c * d[..., 1] ** 2) - b * d[..., 0] * d[..., 1]


def composite_tile(power: torch.Tensor, opacities: torch.Tensor):
    """Front-to-back weights (P,K) and final transmittance (P,) for one tile.

    Rules (as 3DGS): alpha = min(0.99, o exp(power)); a Gaussian with power > 0 or alpha < 1/255 is
    skipped; compositing stops *before* the first Gaussian that would bring the transmittance below 1e-4.
    """
    alpha = torch.clamp(opacities[None, :] * torch.exp(power), max=MAX_ALPHA)
    alpha = torch.where((power <= 0) & (alpha >= MIN_ALPHA), alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        keep = torch.cumprod(1.0 - alpha, dim=1) >= MIN_TRANSMITTANCE
    alpha = alpha * keep
    transmittance = torch.cumprod(1.0 - alpha, dim=1)
    t_before = torch.cat([torch.ones_like(transmittance[:, :1]), transmittance[:, :-1]], dim=1)
    return alpha * t_before, transmittance[:, -1]


def composite_torch(means2d, conics, opacities, colors, depths, bins: TileBins,
                    width: int, height: int, tile_size: int, background: torch.Tensor):
    """-> color (3,H,W), depth (1,H,W) accumulated, alpha (1,H,W), in the inputs' dtype.

    Compositing runs in float64 whatever the input dtype, like the `cpu` kernel: the hard thresholds
    (1/255, 0.99, 1e-4) then see the same values in both backends, which is what makes the reference
    an exact oracle for float32 inputs too.
    """
    out_dtype, dtype, device = means2d.dtype, torch.float64, means2d.device
    means2d, conics, opacities, colors, depths, background = (
        x.to(dtype) for x in (means2d, conics, opacities, colors, depths, background))
    color = torch.zeros(height, width, 3, dtype=dtype, device=device)
    depth = torch.zeros(height, width, dtype=dtype, device=device)
    alpha = torch.zeros(height, width, dtype=dtype, device=device)
    color_rows, depth_rows, alpha_rows, pixel_rows = [], [], [], []
    for tile, (start, end) in enumerate(bins.tile_ranges.tolist()):
        if start == end:
            continue
        x0, y0 = (tile % bins.tiles_x) * tile_size, (tile // bins.tiles_x) * tile_size
        ys, xs = torch.meshgrid(torch.arange(y0, min(y0 + tile_size, height), device=device),
                                torch.arange(x0, min(x0 + tile_size, width), device=device), indexing="ij")
        pixels = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1).to(dtype) + 0.5
        ids = torch.as_tensor(bins.gauss_ids[start:end], device=device)
        weights, t_final = composite_tile(gaussian_power(pixels, means2d[ids], conics[ids]), opacities[ids])
        color_rows.append(weights @ colors[ids] + t_final[:, None] * background[None, :])
        depth_rows.append(weights @ depths[ids])
        alpha_rows.append(weights.sum(dim=1))
        pixel_rows.append(ys.reshape(-1) * width + xs.reshape(-1))
    covered = torch.zeros(height * width, dtype=torch.bool, device=device)
    if pixel_rows:
        flat = torch.cat(pixel_rows)
        covered[flat] = True
        color = color.reshape(-1, 3).index_put((flat,), torch.cat(color_rows)).reshape(height, width, 3)
        depth = depth.reshape(-1).index_put((flat,), torch.cat(depth_rows)).reshape(height, width)
        alpha = alpha.reshape(-1).index_put((flat,), torch.cat(alpha_rows)).reshape(height, width)
    color = torch.where(covered.reshape(height, width, 1), color, background.expand(height, width, 3))
    return color.permute(2, 0, 1).to(out_dtype), depth[None].to(out_dtype), alpha[None].to(out_dtype)
