"""The user's own footage: a folder of images (or a video file, fgslam/data/video.py). Intrinsics come from
``data.intrinsics`` or a ``camera.yaml`` in the folder (beside the video for a video file); GT poses, where they
exist, from a TUM trajectory file ``data.groundtruth`` whose timestamps are the frames' (frame numbers for a folder)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fgslam.data.base import Dataset, read_camera_yaml, read_rgb, resolve_camera
from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.data.tum import lookup_poses

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def natural_key(path: Path) -> list:
    """Sort key that puts ``frame2`` before ``frame10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)


def groundtruth_poses(groundtruth, timestamps: np.ndarray) -> list:
    """GT pose per frame (None where the file has none) from a TUM trajectory file, matched to within
    half a frame interval; no file: no GT."""
    if groundtruth is None:
        return [None] * len(timestamps)
    gt_times, gt_poses = read_tum_trajectory(groundtruth)
    spacing = np.diff(timestamps)
    max_diff = 0.5 * float(spacing.min()) if len(spacing) else 0.5
    return lookup_poses(timestamps, gt_times, gt_poses, max_diff)


def default_camera(folder: Path):
    camera_file = folder / "camera.yaml"
    return read_camera_yaml(camera_file) if camera_file.is_file() else None


class ImageFolderDataset(Dataset):
    """Images of a folder in natural name order; timestamps are the frame numbers."""

    kind = "folder"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None,
                 groundtruth=None):
        path = Path(path)
        self._paths = list_images(path)
        if not self._paths:
            raise DatasetError(f"{path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        height, width = read_rgb(self._paths[0]).shape[:2]
        camera, coefficients = resolve_camera(path, width, height, default_camera(path), intrinsics, distortion)
        count = len(self._paths)
        timestamps = np.arange(count, dtype=np.float64)
        super().__init__(path, camera, timestamps, groundtruth_poses(groundtruth, timestamps), np.zeros(count, bool),
                         coefficients, size, frames)

    def _read_image(self, source: int) -> np.ndarray:
        return read_rgb(self._paths[source])
