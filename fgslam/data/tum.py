"""TUM RGB-D sequences (``rgb.txt``, optional ``depth.txt`` / ``groundtruth.txt``) and the synthetic
scene, which is written in the same layout with a ``camera.yaml`` and its GT ``mesh.ply``."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fgslam.data.base import (
    Camera,
    Distortion,
    FileDataset,
    check_distortion,
    read_camera_yaml,
    read_rgb,
    resolve_camera,
)
from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import check_increasing, read_lines
from fgslam.geometry import interpolate_pose, tum_to_matrix

MAX_TIME_DIFF = 0.02
"""Seconds: TUM's associate.py default, for depth and ground-truth matches alike."""

DEPTH_SCALE = 5000.0

# Intrinsics and distortion of each Kinect as calibrated by the TUM RGB-D benchmark (its camera page);
# freiburg3 images were already undistorted by the benchmark, hence no distortion.
TUM_CAMERAS = {
    "1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "3": ((535.4, 539.2, 320.1, 247.6), None),
}


def read_list(path: Path, columns: int, numeric: bool = False) -> tuple[np.ndarray, list[list[str]]]:
    """Timestamps and the remaining ``columns - 1`` fields of a TUM list file (``#`` lines skipped). Timestamps
    must be finite and increase strictly; with `numeric` every field must be a finite number (DatasetError
    naming the line otherwise)."""
    timestamps, fields, previous = [], [], None
    for number, line in enumerate(read_lines(path), start=1):
        parts = line.split("#", 1)[0].replace(",", " ").split()
        if not parts:
            continue
        what = f"{columns} numbers" if numeric else f"{columns} columns starting with a timestamp"
        try:
            if len(parts) != columns:
                raise ValueError
            values = [float(v) for v in (parts if numeric else parts[:1])]
            if not np.all(np.isfinite(values)):
                raise ValueError
        except ValueError:
            raise DatasetError(f"{path}:{number}: expected {what}, got '{line.strip()}'") from None
        check_increasing(path, number, previous, values[0])
        previous = (number, values[0])
        timestamps.append(values[0])
        fields.append(parts[1:])
    return np.asarray(timestamps, dtype=np.float64), fields


def associate(first: np.ndarray, second: np.ndarray, max_diff: float = MAX_TIME_DIFF) -> dict[int, int]:
    """Index pairs ``first -> second`` matched like TUM's associate.py: among all pairs closer than
    ``max_diff``, take the closest first, each timestamp used at most once."""
    order = np.argsort(second)
    sorted_second = second[order]
    candidates = []
    for i, t in enumerate(first):
        lo, hi = np.searchsorted(sorted_second, [t - max_diff, t + max_diff])
        for k in range(lo, hi):
            diff = abs(sorted_second[k] - t)
            if diff < max_diff:
                candidates.append((diff, i, int(order[k])))
    matches, used = {}, set()
    for _, i, j in sorted(candidates):
        if i not in matches and j not in used:
            matches[i] = j
            used.add(j)
    return matches


def lookup_poses(times: np.ndarray, gt_times: np.ndarray, gt_poses: np.ndarray, max_diff: float = MAX_TIME_DIFF):
    """GT pose per timestamp: interpolated between the bracketing GT samples when both are within
    ``max_diff``, else the nearest one within ``max_diff``, else None."""
    order = np.argsort(gt_times)
    gt_times, gt_poses = gt_times[order], gt_poses[order]
    poses = []
    for t in times:
        k = int(np.searchsorted(gt_times, t))
        before, after = k - 1, min(k, len(gt_times) - 1)
        near_before = before >= 0 and t - gt_times[before] <= max_diff
        near_after = gt_times[after] >= t and gt_times[after] - t <= max_diff
        if near_before and near_after and gt_times[after] > gt_times[before]:
            alpha = (t - gt_times[before]) / (gt_times[after] - gt_times[before])
            poses.append(interpolate_pose(gt_poses[before], gt_poses[after], alpha))
        elif near_before or near_after:
            nearest = (after if near_after and (not near_before or gt_times[after] - t < t - gt_times[before])
                       else before)
            poses.append(gt_poses[nearest].copy())
        else:
            poses.append(None)
    return poses


def table_camera(path: Path, width: int, height: int) -> tuple[Camera, Distortion | None] | None:
    """The benchmark's calibration for the Kinect named in the folder (``freiburg1``/``fr1`` ...)."""
    found = re.search(r"(?:freiburg|fr)([123])", path.resolve().name.lower())
    if found is None:
        return None
    (fx, fy, cx, cy), distortion = TUM_CAMERAS[found.group(1)]
    # The table is calibrated at 640x480; other sizes are the same sensor resized.
    camera = Camera(fx, fy, cx, cy, 640, 480).scaled(width / 640, height / 480)
    return camera, check_distortion(distortion)


class TumDataset(FileDataset):
    """A TUM RGB-D sequence. Every RGB frame is kept; depth is attached when ``depth.txt`` has a
    match within 0.02 s, the GT pose when ``groundtruth.txt`` covers the frame within 0.02 s.
    Camera: ``data.intrinsics`` > ``camera.yaml`` in the folder > the freiburg1/2/3 table."""

    kind = "tum"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None):
        path = Path(path)
        rgb_list = path / "rgb.txt"
        if not rgb_list.is_file():
            raise DatasetError(f"{path}: missing rgb.txt (expected a TUM RGB-D sequence folder)")
        times, rgb_fields = read_list(rgb_list, 2)
        if len(times) == 0:
            raise DatasetError(f"{rgb_list}: lists no images")
        self._rgb_paths = [path / f[0] for f in rgb_fields]
        self._depth_scale = float(depth_scale or DEPTH_SCALE)

        self._depth_paths: list[Path | None] = [None] * len(times)
        if (path / "depth.txt").is_file():
            depth_times, depth_fields = read_list(path / "depth.txt", 2)
            for i, j in associate(times, depth_times).items():
                self._depth_paths[i] = path / depth_fields[j][0]

        poses = [None] * len(times)
        if (path / "groundtruth.txt").is_file():
            gt_times, gt_fields = read_list(path / "groundtruth.txt", 8, numeric=True)
            if len(gt_times):
                poses = lookup_poses(times, gt_times, tum_to_matrix(np.asarray(gt_fields, dtype=np.float64)))

        height, width = read_rgb(self._rgb_paths[0]).shape[:2]
        camera_file = path / "camera.yaml"
        default = read_camera_yaml(camera_file) if camera_file.is_file() else table_camera(path, width, height)
        camera, coefficients = resolve_camera(path, width, height, default, intrinsics, distortion)
        self.gt_mesh = path / "mesh.ply" if (path / "mesh.ply").is_file() else None
        super().__init__(
            path,
            camera,
            times,
            poses,
            np.array([p is not None for p in self._depth_paths]),
            coefficients,
            size,
            frames,
        )



class SyntheticDataset(TumDataset):
    """The scene ``fgslam synth`` writes: TUM layout plus ``camera.yaml`` and the GT ``mesh.ply``."""

    kind = "synthetic"
