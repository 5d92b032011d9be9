"""Replica in the NICE-SLAM layout: ``results/frameNNNNNN.jpg``, ``results/depthNNNNNN.png`` (scale
6553.5), ``traj.txt`` (one row-major 4x4 ``T_wc`` per line, OpenCV camera axes) and ``cam_params.json``
in the sequence folder or its parent."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from fgslam.data.base import Camera, FileDataset, read_rgb, resolve_camera
from fgslam.data.errors import DatasetError

DEPTH_SCALE = 6553.5


def read_cam_params(path: Path) -> tuple[Camera, float]:
    """Camera and depth scale from NICE-SLAM's ``cam_params.json`` (``{"camera": {w, h, fx, ...}}``)."""
    try:
        spec = json.loads(path.read_text())["camera"]
        camera = Camera(*(float(spec[k]) for k in ("fx", "fy", "cx", "cy")), int(spec["w"]), int(spec["h"]))
        return camera, float(spec.get("scale", DEPTH_SCALE))
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise DatasetError(f"{path}: expected {{'camera': {{w, h, fx, fy, cx, cy, scale}}}} ({error!r})") from None


def read_matrix_rows(path: Path) -> np.ndarray:
    """``(N, 4, 4)`` from a text file with 16 numbers per line."""
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as error:
        raise DatasetError(f"{path}: cannot parse poses ({error})") from None
    if rows.shape[1] != 16:
        raise DatasetError(f"{path}: expected 16 numbers (a row-major 4x4) per line, got {rows.shape[1]}")
    return rows.reshape(-1, 4, 4)


class ReplicaDataset(FileDataset):
    """A Replica sequence; timestamps are the frame numbers."""

    kind = "replica"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None):
        path = Path(path)
        results = path / "results"
        numbered = {int(m.group(1)): p for p in results.glob("frame*.jpg")
                    if (m := re.fullmatch(r"frame(\d+)\.jpg", p.name))}
        if not numbered:
            raise DatasetError(f"{path}: no results/frameNNNNNN.jpg "
                               "(expected a Replica sequence in the NICE-SLAM layout)")
        numbers = sorted(numbered)
        self._rgb_paths = [numbered[n] for n in numbers]
        self._depth_paths = [results / f"depth{n:06d}.png" for n in numbers]

        params = next((p for p in (path / "cam_params.json", path.parent / "cam_params.json") if p.is_file()), None)
        default, file_scale = (None, DEPTH_SCALE) if params is None else read_cam_params(params)
        self._depth_scale = float(depth_scale or file_scale)
        height, width = read_rgb(self._rgb_paths[0]).shape[:2]
        camera, coefficients = resolve_camera(path, width, height, None if default is None else (default, None),
                                              intrinsics, distortion)

        poses: list = [None] * len(numbers)
        if (path / "traj.txt").is_file():
            trajectory = read_matrix_rows(path / "traj.txt")
            if len(trajectory) <= numbers[-1]:
                raise DatasetError(f"{path / 'traj.txt'}: {len(trajectory)} poses but frames up to {numbers[-1]}")
            poses = [trajectory[n] if np.all(np.isfinite(trajectory[n])) else None for n in numbers]

        scene = path.name.split("_")[0]
        meshes = (path / "mesh.ply", path.parent / f"{scene}_mesh.ply")
        self.gt_mesh = next((m for m in meshes if m.is_file()), None)
        super().__init__(
            path,
            camera,
            np.asarray(numbers, dtype=np.float64),
            poses,
            np.array([p.is_file() for p in self._depth_paths]),
            coefficients,
            size,
            frames,
        )

