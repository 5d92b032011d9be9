"""ScanNet exports (``color/N.jpg``, ``depth/N.png`` scale 1000, ``pose/N.txt`` 4x4 ``T_wc``,
``intrinsic/intrinsic_color.txt``), in the scene folder or its ``frames/`` subfolder. Colour is
resized to the depth size when they differ (1296x968 vs 640x480), as NICE-SLAM and Splat-SLAM do."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from fgslam.data.base import Camera, FileDataset, read_depth_png, read_rgb, resolve_camera
from fgslam.data.errors import DatasetError

DEPTH_SCALE = 1000.0


def read_matrix(path: Path) -> np.ndarray:
    """A 4x4 matrix written as 4 lines of 4 numbers."""
    try:
        matrix = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as error:
        raise DatasetError(f"{path}: cannot parse a 4x4 matrix ({error})") from None
    if matrix.shape != (4, 4):
        raise DatasetError(f"{path}: expected a 4x4 matrix, got shape {matrix.shape}")
    return matrix


def numbered_files(folder: Path, suffix: str) -> dict[int, Path]:
    """``{N: folder/N.suffix}`` for the files named by a frame number."""
    return {int(p.stem): p for p in folder.glob(f"*{suffix}") if p.stem.isdigit()}


class ScanNetDataset(FileDataset):
    """A ScanNet scene; timestamps are the frame numbers, ``inf`` poses (tracking lost) are None."""

    kind = "scannet"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None):
        path = Path(path)
        root = path / "frames" if (path / "frames" / "color").is_dir() else path
        colour = numbered_files(root / "color", ".jpg")
        if not colour:
            raise DatasetError(f"{path}: no color/N.jpg (expected a ScanNet scene with color/ depth/ pose/ intrinsic/)")
        numbers = sorted(colour)
        self._rgb_paths = [colour[n] for n in numbers]
        self._depth_paths = [root / "depth" / f"{n}.png" for n in numbers]
        self._depth_scale = float(depth_scale or DEPTH_SCALE)

        colour_h, colour_w = read_rgb(self._rgb_paths[0]).shape[:2]
        first_depth = next((p for p in self._depth_paths if p.is_file()), None)
        height, width = (colour_h, colour_w) if first_depth is None else read_depth_png(first_depth, 1.0).shape
        self._size = (width, height)

        intrinsic_file = root / "intrinsic" / "intrinsic_color.txt"
        default = None
        if intrinsic_file.is_file():
            K = read_matrix(intrinsic_file)
            colour_camera = Camera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], colour_w, colour_h)
            default = (colour_camera.scaled(width / colour_w, height / colour_h), None)
        camera, coefficients = resolve_camera(path, width, height, default, intrinsics, distortion)

        poses = []
        for n in numbers:
            pose_file = root / "pose" / f"{n}.txt"
            pose = read_matrix(pose_file) if pose_file.is_file() else None
            poses.append(pose if pose is not None and np.all(np.isfinite(pose)) else None)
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

    def _read_image(self, source: int) -> np.ndarray:
        rgb = read_rgb(self._rgb_paths[source])
        if (rgb.shape[1], rgb.shape[0]) != self._size:
            rgb = cv2.resize(rgb, self._size, interpolation=cv2.INTER_AREA)
        return rgb
