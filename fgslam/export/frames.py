"""The frames of an export, and the pinhole camera that holds for them.

`centred_window` is what `fgslam export --centre-principal-point` keeps of each frame: the largest window
whose centre is the principal point. Its corner is sub-pixel in general (a run's cx, cy are any real
numbers), so the frames are resampled there, bilinearly, by under a pixel: the principal point is then
exactly the image centre, (W - 1) / 2 in fgslam's pixel-centre convention, W / 2 in the exports'.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgslam.console import LOG, stage
from fgslam.data import Camera, DatasetError
from fgslam.data.base import CORNER_PIXEL_CENTRE, CROP_WARNING
from fgslam.rundir.outputs import to_bgr8, write_image

RESOLUTIONS = ("run", "native")


@dataclass(frozen=True)
class Window:
    """`width` x `height` pixels of a frame from (x0, y0), the position of the window's top-left pixel centre
    in the frame (fgslam's convention; sub-pixel: the frame is resampled there)."""
    x0: float
    y0: float
    width: int
    height: int


def pixel_corner_intrinsics(camera: Camera) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) with pixel (u, v)'s centre at (u + 0.5, v + 0.5): COLMAP's, nerfstudio's, gsplat's."""
    return camera.fx, camera.fy, camera.cx + CORNER_PIXEL_CENTRE, camera.cy + CORNER_PIXEL_CENTRE


def centred_window(camera: Camera) -> Window:
    """The largest window of `camera`'s frames centred on its principal point (a warning when it crops more
    than a sliver of them)."""
    def side(centre: float, size: int, axis: str) -> tuple[float, int]:
        length = math.floor(min(2 * centre + 1, 2 * (size - 1 - centre) + 1))
        if length < 1:
            raise DatasetError(f"c{axis}={centre:.2f}: the principal point lies outside the {camera.width}x"
                               f"{camera.height} frames, no window can be centred on it")
        return centre - (length - 1) / 2, length

    (x0, width), (y0, height) = side(camera.cx, camera.width, "x"), side(camera.cy, camera.height, "y")
    cropped = 1.0 - width * height / (camera.width * camera.height)
    if cropped > CROP_WARNING:
        LOG.warning("centring the principal point (%.1f, %.1f) crops the %dx%d frames to %dx%d (%.0f%% of each)",
                    camera.cx, camera.cy, camera.width, camera.height, width, height, 100 * cropped)
    return Window(x0, y0, width, height)


def window_camera(camera: Camera, window: Window) -> Camera:
    """The camera of `window`'s pixels."""
    return camera.cropped(window.x0, window.y0, window.width, window.height)


def cut(image: np.ndarray, window: Window) -> np.ndarray:
    """`window` of an (H, W, C) float image, bilinear where its corner is sub-pixel."""
    for axis, start, length in ((0, window.y0, window.height), (1, window.x0, window.width)):
        first = math.floor(start)
        fraction = start - first
        near = np.take(image, np.arange(first, first + length), axis=axis)
        image = near if fraction == 0 else ((1 - fraction) * near + fraction * np.take(
            image, np.arange(first + 1, first + 1 + length), axis=axis))
    return image


def write_frames(dataset, count: int, folder: Path, window: Window | None, progress: bool) -> list[str]:
    """The first `count` frames as `folder/NNNNN.png` (their `window` only, when given); their names."""
    names = []
    with stage("export frames", progress, count, "frame") as s:
        for i in s.each(range(count)):
            names.append(f"{i:05d}.png")
            image = dataset[i].image
            write_image(folder / names[-1], to_bgr8(image if window is None else cut(image, window)))
    return names
