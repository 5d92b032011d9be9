"""The COLMAP model of an export: one PINHOLE camera, the run's poses, the sparse points with tracks.

Each image observes the sparse points that project in front of it and inside it, but in each
`OBSERVATION_CELL`-pixel square cell only the nearest: a z-buffer of the points themselves, which keeps
points hidden behind others out of the tracks (gsplat's depth loss reads them as depths) and bounds an
image's observations by its cells (megapixel frames: some 5,000). The observations are the exact
projections, so every point's reprojection error is 0. An image observing no point has an empty POINTS2D
line, where line-based readers of images.txt (gsplat's) stop reading: a warning says how many.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from fgslam.console import LOG
from fgslam.export.frames import pixel_corner_intrinsics

OBSERVATION_CELL = 8


def observations(points: np.ndarray, T_cw: np.ndarray, intrinsics, width: int, height: int):
    """Rows of `points` (N, 3) an image of pose `T_cw` observes (the nearest in each cell, in front of it
    and inside it) and their (M, 2) pixel positions (`intrinsics` and positions: pixel centres at +0.5)."""
    fx, fy, cx, cy = intrinsics
    camera = points @ T_cw[:3, :3].T + T_cw[:3, 3]
    rows = np.flatnonzero(camera[:, 2] > 0)
    z = camera[rows, 2]
    xy = np.stack([fx * camera[rows, 0] / z + cx, fy * camera[rows, 1] / z + cy], axis=1)
    inside = (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    rows, z, xy = rows[inside], z[inside], xy[inside]
    cell = (xy[:, 1] // OBSERVATION_CELL) * (width // OBSERVATION_CELL + 1) + xy[:, 0] // OBSERVATION_CELL
    order = np.lexsort((z, cell))                  # by cell, nearest first
    first = order[np.r_[True, cell[order][1:] != cell[order][:-1]]] if len(order) else order
    first.sort()
    return rows[first], xy[first]


def write_colmap(folder: Path, camera, poses: np.ndarray, names: list[str], points: np.ndarray,
                 colors: np.ndarray) -> None:
    """COLMAP's binary and text model of the images `names` (camera-to-world `poses`) into `folder`."""
    import pycolmap

    intrinsics = pixel_corner_intrinsics(camera)
    model = pycolmap.Reconstruction()
    model.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=camera.width, height=camera.height,
                                                      params=list(intrinsics), camera_id=1))
    tracks = [pycolmap.Track() for _ in range(len(points))]
    blind = 0
    for image_id, (T_wc, name) in enumerate(zip(poses, names), start=1):
        T_cw = np.linalg.inv(T_wc)
        rows, xy = observations(points, T_cw, intrinsics, camera.width, camera.height)
        blind += len(rows) == 0
        model.add_image_with_trivial_frame(
            pycolmap.Image(name=name, keypoints=xy, camera_id=1, image_id=image_id),
            pycolmap.Rigid3d(pycolmap.Rotation3d(T_cw[:3, :3]), T_cw[:3, 3]))
        for index, row in enumerate(rows.tolist()):
            tracks[row].add_element(image_id, index)
    for xyz, track, color in zip(points, tracks, colors):
        model.add_point3D(xyz, track, color)
    model.update_point_3d_errors()
    if blind and len(points):
        LOG.warning("%d of %d images observe none of the %d sparse points: their POINTS2D line in images.txt is "
                    "empty, where line-based readers (gsplat's) stop", blind, len(names), len(points))
    _write_model(model, folder)


def _write_model(model, folder: Path) -> None:
    """Both layouts into `folder`, each file moved in whole (none is ever half-written there)."""
    scratch = folder.with_name(f".{folder.name}.writing")
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    try:
        model.write(scratch)
        model.write_text(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        for path in sorted(scratch.iterdir()):
            os.replace(path, folder / path.name)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
