"""Fused CPU compositor: numba kernels, parallel over tiles, with the analytic 3DGS backward.

Why our own kernel: no maintained CPU 3DGS rasterizer with a backward exists for this stack (gsplat is
CUDA-only). Projection stays in torch autograd (`projection.py`); this module composites the per-tile,
depth-sorted lists. Input is one packed row per (tile, Gaussian) pair, columns `PACKED_COLUMNS`; torch's
indexing backward scatters the per-pair gradients back to the Gaussians, so tiles never write to shared
memory and the kernels are race-free. Arithmetic is float64 inside the kernels.

Backward (per pixel, back to front over the Gaussians that contributed): with T_i the transmittance in
front of Gaussian i and S_i the colour composited behind it (background included),
dC/dalpha_i = T_i (c_i - S_i), S_{i-1} = alpha_i c_i + (1 - alpha_i) S_i, T_i = T_{i+1} / (1 - alpha_i);
the same recurrence serves depth (background 0) and alpha (colour 1, background 0).
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit, prange

from .tiling import TileBins
from .torch_backend import MAX_ALPHA, MIN_ALPHA, MIN_TRANSMITTANCE

PACKED_COLUMNS = ("mean_x", "mean_y", "conic_a", "conic_b", "conic_c", "opacity",
                  "red", "green", "blue", "depth")


@njit(cache=True, nogil=True)
def _min_power(opacity):
    """A power below which alpha < 1/255 for sure (a margin covers rounding); the exact alpha test still
    decides everything above it, so skipping below it changes no result."""
    return np.log(MIN_ALPHA / opacity) - 1e-6


@njit(cache=True, nogil=True)
def _power(packed, k, fx, fy):
    dx, dy = fx - packed[k, 0], fy - packed[k, 1]
    return -0.5 * (packed[k, 2] * dx * dx + packed[k, 4] * dy * dy) - packed[k, 3] * dx * dy


@njit(cache=True, nogil=True)
def _row_span(packed, k, fy, min_power, x0, x1):
    """Pixel columns [lo, hi) of row centre fy inside [x0, x1) where Gaussian k's power may reach
    min_power: the roots of the quadratic in dx, widened by one pixel."""
    a, b, c = packed[k, 2], packed[k, 3], packed[k, 4]
    dy = fy - packed[k, 1]
    disc = (b * dy) ** 2 - a * (c * dy * dy + 2.0 * min_power)
    if disc < 0.0:
        return x0, x0
    root = np.sqrt(disc)
    centre = packed[k, 0] - 0.5 - b * dy / a
    lo = max(x0, int(np.floor(centre - root / a)) - 1)
    hi = min(x1, int(np.ceil(centre + root / a)) + 2)
    return lo, max(lo, hi)


@njit(parallel=True, cache=True, nogil=True)
def _forward_kernel(packed, tile_ranges, tiles_x, tile_size, width, height, background,
                    color, depth, alpha, final_t, n_used):
    """Gaussian-major per tile: every pixel sees its Gaussians front to back exactly as in the per-pixel
    loop of 3DGS, but each Gaussian only visits the pixels of its footprint."""
    for tile in prange(tile_ranges.shape[0]):
        start, end = tile_ranges[tile, 0], tile_ranges[tile, 1]
        x0, y0 = (tile % tiles_x) * tile_size, (tile // tiles_x) * tile_size
        x1, y1 = min(x0 + tile_size, width), min(y0 + tile_size, height)
        tw, th = x1 - x0, y1 - y0
        t = np.ones((th, tw))
        acc = np.zeros((th, tw, 4))                 # r, g, b, depth accumulators
        used = np.zeros((th, tw), dtype=np.int64)
        done = np.zeros((th, tw), dtype=np.bool_)
        n_done = 0
        for k in range(start, end):
            if n_done == tw * th:
                break
            min_power = _min_power(packed[k, 5])
            for iy in range(th):
                fy = y0 + iy + 0.5
                lo, hi = _row_span(packed, k, fy, min_power, x0, x1)
                for px in range(lo, hi):
                    ix = px - x0
                    if done[iy, ix]:
                        continue
                    power = _power(packed, k, px + 0.5, fy)
                    if power > 0.0 or power < min_power:
                        continue
                    a = min(MAX_ALPHA, packed[k, 5] * np.exp(power))
                    if a < MIN_ALPHA:
                        continue
                    t_next = t[iy, ix] * (1.0 - a)
                    if t_next < MIN_TRANSMITTANCE:
                        done[iy, ix] = True
                        n_done += 1
                        continue
                    w = a * t[iy, ix]
                    for ch in range(4):
                        acc[iy, ix, ch] += w * packed[k, 6 + ch]
                    t[iy, ix] = t_next
                    used[iy, ix] = k - start + 1
        for iy in range(th):
            for ix in range(tw):
                py, px = y0 + iy, x0 + ix
                for ch in range(3):
                    color[ch, py, px] = acc[iy, ix, ch] + t[iy, ix] * background[ch]
                depth[py, px] = acc[iy, ix, 3]
                alpha[py, px] = 1.0 - t[iy, ix]
                final_t[py, px] = t[iy, ix]
                n_used[py, px] = used[iy, ix]


@njit(parallel=True, cache=True, nogil=True)
def _backward_kernel(packed, tile_ranges, tiles_x, tile_size, width, height, background,
                     final_t, n_used, grad_color, grad_depth, grad_alpha, grad_packed):
    """Back to front over each tile's list, each pixel only over the Gaussians it composited."""
    for tile in prange(tile_ranges.shape[0]):
        start = tile_ranges[tile, 0]
        x0, y0 = (tile % tiles_x) * tile_size, (tile // tiles_x) * tile_size
        x1, y1 = min(x0 + tile_size, width), min(y0 + tile_size, height)
        tw, th = x1 - x0, y1 - y0
        t = final_t[y0:y1, x0:x1].copy()
        used = n_used[y0:y1, x0:x1]
        behind = np.zeros((th, tw, 5))              # composited behind: r, g, b, depth, alpha
        grad_out = np.empty((th, tw, 5))            # upstream gradient, same channels
        last = 0
        for iy in range(th):
            for ix in range(tw):
                py, px = y0 + iy, x0 + ix
                for ch in range(3):
                    behind[iy, ix, ch] = background[ch]
                    grad_out[iy, ix, ch] = grad_color[ch, py, px]
                grad_out[iy, ix, 3] = grad_depth[py, px]
                grad_out[iy, ix, 4] = grad_alpha[py, px]
                last = max(last, used[iy, ix])
        for k in range(start + last - 1, start - 1, -1):
            min_power = _min_power(packed[k, 5])
            g = grad_packed[k]                      # this tile's own (tile, Gaussian) row
            for iy in range(th):
                fy = y0 + iy + 0.5
                lo, hi = _row_span(packed, k, fy, min_power, x0, x1)
                for px in range(lo, hi):
                    ix = px - x0
                    if k - start >= used[iy, ix]:
                        continue
                    power = _power(packed, k, px + 0.5, fy)
                    if power > 0.0 or power < min_power:
                        continue
                    gauss = np.exp(power)
                    raw = packed[k, 5] * gauss
                    a = min(MAX_ALPHA, raw)
                    if a < MIN_ALPHA:
                        continue
                    t_k = t[iy, ix] / (1.0 - a)
                    t[iy, ix] = t_k
                    w = a * t_k
                    d_alpha = 0.0
                    for ch in range(5):
                        value = 1.0 if ch == 4 else packed[k, 6 + ch]
                        d_alpha += (value - behind[iy, ix, ch]) * grad_out[iy, ix, ch]
                        behind[iy, ix, ch] = a * value + (1.0 - a) * behind[iy, ix, ch]
                    for ch in range(4):
                        g[6 + ch] += w * grad_out[iy, ix, ch]
                    d_alpha *= t_k
                    if raw > MAX_ALPHA:
                        continue                    # clamped: alpha does not depend on the Gaussian
                    g[5] += d_alpha * gauss
                    d_power = d_alpha * a
                    dx, dy = px + 0.5 - packed[k, 0], fy - packed[k, 1]
                    g[0] += d_power * (packed[k, 2] * dx + packed[k, 3] * dy)
                    g[1] += d_power * (packed[k, 4] * dy + packed[k, 3] * dx)
                    g[2] += -0.5 * d_power * dx * dx
                    g[3] += -d_power * dx * dy
                    g[4] += -0.5 * d_power * dy * dy


class _CompositeCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, packed, tile_ranges, tiles_x, tile_size, width, height, background):
        packed_np = np.ascontiguousarray(packed.detach().cpu().numpy(), dtype=np.float64)
        bg = np.ascontiguousarray(background.detach().cpu().numpy(), dtype=np.float64)
        color = np.empty((3, height, width))
        depth, alpha, final_t = (np.empty((height, width)) for _ in range(3))
        n_used = np.empty((height, width), dtype=np.int64)
        _forward_kernel(packed_np, tile_ranges, tiles_x, tile_size, width, height, bg,
                        color, depth, alpha, final_t, n_used)
        ctx.dtype = packed.dtype
        ctx.kernel_state = (packed_np, tile_ranges, tiles_x, tile_size, width, height, bg, final_t, n_used)
        def as_tensor(x):
            return torch.from_numpy(x).to(packed.dtype)
        return as_tensor(color), as_tensor(depth)[None], as_tensor(alpha)[None]

    @staticmethod
    def backward(ctx, grad_color, grad_depth, grad_alpha):
        packed_np, tile_ranges, tiles_x, tile_size, width, height, bg, final_t, n_used = ctx.kernel_state
        def as_numpy(g):
            return np.ascontiguousarray(g.detach().cpu().numpy(), dtype=np.float64)
        grad_packed = np.zeros_like(packed_np)
        _backward_kernel(packed_np, tile_ranges, tiles_x, tile_size, width, height, bg, final_t, n_used,
                         as_numpy(grad_color), as_numpy(grad_depth[0]), as_numpy(grad_alpha[0]), grad_packed)
        return torch.from_numpy(grad_packed).to(ctx.dtype), None, None, None, None, None, None


def composite_cpu(means2d, conics, opacities, colors, depths, bins: TileBins,
                  width: int, height: int, tile_size: int, background: torch.Tensor):
    """Same inputs and outputs as `torch_backend.composite_torch`, computed by the numba kernels
    (the background receives no gradient)."""
    features = torch.cat([means2d, conics, opacities[:, None], colors, depths[:, None]], dim=1)
    packed = features[torch.from_numpy(bins.gauss_ids)]
    return _CompositeCPU.apply(packed, bins.tile_ranges, bins.tiles_x, tile_size, width, height, background)
