"""Tile binning: which projected Gaussians touch which screen tile, front to back.

A Gaussian touches every tile that its axis-aligned 3-sigma square overlaps. The result is the usual
flat list of (tile, Gaussian) pairs sorted by tile, then by depth (ties by input order), so that each
tile's slice is its front-to-back compositing order.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class TileBins:
    """gauss_ids (L,) int64 indices into the projected Gaussians; tile_ranges (T,2) int64 [start, end)
    slices of gauss_ids per tile, tiles numbered row-major (tile = ty * tiles_x + tx)."""
    gauss_ids: np.ndarray
    tile_ranges: np.ndarray
    tiles_x: int
    tiles_y: int


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    return (width + tile_size - 1) // tile_size, (height + tile_size - 1) // tile_size


def bin_gaussians(means2d: np.ndarray, radii: np.ndarray, depths: np.ndarray,
                  width: int, height: int, tile_size: int) -> TileBins:
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    n_tiles = tiles_x * tiles_y
    tx0 = np.floor((means2d[:, 0] - radii) / tile_size)
    tx1 = np.floor((means2d[:, 0] + radii) / tile_size)
    ty0 = np.floor((means2d[:, 1] - radii) / tile_size)
    ty1 = np.floor((means2d[:, 1] + radii) / tile_size)
    tx0, ty0 = np.maximum(tx0, 0), np.maximum(ty0, 0)
    tx1, ty1 = np.minimum(tx1, tiles_x - 1), np.minimum(ty1, tiles_y - 1)
    count_x = np.maximum(tx1 - tx0 + 1, 0)
    count_y = np.maximum(ty1 - ty0 + 1, 0)
    off_screen = (count_x == 0) | (count_y == 0) | ~np.isfinite(radii)
    count_x = np.where(off_screen, 0, count_x).astype(np.int64)
    count_y = np.where(off_screen, 0, count_y).astype(np.int64)
    tx0 = np.where(off_screen, 0, tx0).astype(np.int64)
    ty0 = np.where(off_screen, 0, ty0).astype(np.int64)

    order = np.argsort(depths, kind="stable")                    # front to back
    per_gaussian = (count_x * count_y)[order]
    gauss_ids = np.repeat(order, per_gaussian)
    # Position of each pair inside its Gaussian's rectangle -> (tx, ty).
    starts = np.cumsum(per_gaussian) - per_gaussian
    local = np.arange(gauss_ids.size, dtype=np.int64) - np.repeat(starts, per_gaussian)
    width_in_tiles = count_x[gauss_ids]
    tile_ids = (ty0[gauss_ids] + local // np.maximum(width_in_tiles, 1)) * tiles_x \
        + tx0[gauss_ids] + local % np.maximum(width_in_tiles, 1)

    by_tile = np.argsort(tile_ids, kind="stable")                # keeps depth order inside a tile
    gauss_ids = gauss_ids[by_tile]
    counts = np.bincount(tile_ids, minlength=n_tiles)
    ends = np.cumsum(counts)
    tile_ranges = np.stack([ends - counts, ends], axis=1).astype(np.int64)
    return TileBins(gauss_ids=gauss_ids.astype(np.int64), tile_ranges=tile_ranges,
                    tiles_x=tiles_x, tiles_y=tiles_y)
