"""Depth supervision for an export: the map's depth at each exported frame, as nerfstudio reads it.

`depths/NNNNN.png`: 16-bit, millimetres (nerfstudio's default `depth_unit_scale_factor` of 1e-3), 0 where
there is no depth. A pixel's depth is the map's expected depth there (its splats' depths weighted by their
contributions, over their sum: mapping/mapper.py `render`), rendered with the exported camera, so it
matches the exported frame pixel for pixel (at either resolution, cropped or not). Pixels the map covers
with an opacity under `MIN_ALPHA` get 0: normalised by a small opacity, a depth is that of a few faint
splats, not of the surface; so do depths beyond a 16-bit PNG's 65.535 m.

Only a run in metres gets depths (`is_metric`): a monocular run's depths are in its own arbitrary unit,
which a trainer would read as millimetres all the same.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.console import stage
from fgslam.rundir.outputs import write_image

DEPTH_FOLDER = "depths"
MILLIMETRES = 1000.0            # per metre
MIN_ALPHA = 0.5
METRIC_PLUGINS = ("sparse_depth", "position_prior")    # graph plug-ins that fix the scale in metres


def is_metric(cfg: dict) -> bool:
    """Whether the run whose config is `cfg` is in metres. Poses given (`tracking.source` gt or file) hold
    every pose at the given one and skip the scale normalisation, so the map is in their units: metres for
    a dataset's GT and for a TUM-format trajectory file. Otherwise the run normalises its monocular scale,
    unless a graph plug-in fixes it (fgslam/plugins/: `sparse_depth` scales the world to metric depth
    samples, `position_prior` maps it onto position fixes once they spread); a plug-in of the user's own
    may fix anything, so it does not count."""
    if cfg["tracking"]["source"] in ("gt", "file"):
        return True
    return any(plugin in METRIC_PLUGINS for plugin in cfg["graph"]["plugins"])


def depth_png(depth: np.ndarray) -> np.ndarray:
    """A (H, W) depth in metres (0 or less, or not finite: none) as uint16 millimetres, 0 for none and for
    depths a uint16 cannot hold."""
    mm = np.round(np.where(np.isfinite(depth) & (depth > 0), depth, 0.0) * MILLIMETRES)
    return np.where(mm <= np.iinfo(np.uint16).max, mm, 0).astype(np.uint16)


def write_depths(mapper, camera, poses: np.ndarray, names: list[str], folder: Path, progress: bool) -> list[str]:
    """The map's depth at each camera-to-world pose of `poses` as `folder/<name>` (`mapper`: a
    `mapping.mapper.Mapper` holding the map); the paths relative to `folder`'s parent."""
    paths = []
    with stage("export depths", progress, len(names), "frame") as s:
        for T_wc, name in s.each(zip(poses, names)):
            out = mapper.render(T_wc, camera.intrinsics, camera.width, camera.height)
            depth = np.where(out.alpha.numpy() >= MIN_ALPHA, out.depth.numpy(), 0.0)
            write_image(folder / name, depth_png(depth))
            paths.append(f"{folder.name}/{name}")
    return paths
