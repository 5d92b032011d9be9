"""KITTI odometry sequences as the benchmark ships them: ``sequences/NN/`` with ``image_0/`` .. ``image_3/``,
``calib.txt`` (one 3x4 projection matrix per camera) and ``times.txt``; GT from ``poses/NN.txt`` beside
``sequences/``. The images are rectified, so a camera is its projection matrix's pinhole and needs no
``data.intrinsics``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.data.base import Camera, Dataset, read_rgb, resolve_camera
from fgslam.data.errors import DatasetError
from fgslam.data.folder import list_images
from fgslam.data.trajectory import read_lines
from fgslam.data.tum import read_list

CAMERAS = ("image_0", "image_1", "image_2", "image_3")
"""Camera folders, each with its projection matrix P0 .. P3 in calib.txt (0/1: grey stereo, 2/3: colour)."""
DEFAULT_ORDER = ("image_0", "image_2", "image_1", "image_3")   # a sequence folder opens the left camera


def kitti_layout(path: Path) -> tuple[Path, str] | None:
    """(sequence folder, camera folder name) when ``path`` is a KITTI sequence or one of its camera folders."""
    if path.name in CAMERAS and (path.parent / "times.txt").is_file():
        return path.parent, path.name
    if (path / "times.txt").is_file():
        for name in DEFAULT_ORDER:
            if (path / name).is_dir():
                return path, name
    return None


def read_projections(path: Path) -> dict[str, np.ndarray]:
    """The 3x4 matrices of a calib.txt by label (``P0: 12 numbers``; rows without labels are P0, P1, ... in order)."""
    if not path.is_file():
        raise DatasetError(f"{path}: no such file (KITTI calibration: one 'Pn: 12 numbers' row per camera)")
    matrices = {}
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip():
            continue
        label, _, values = line.rpartition(":")
        try:
            matrix = np.array([float(v) for v in values.split()], dtype=np.float64).reshape(3, 4)
            if not np.all(np.isfinite(matrix)):
                raise ValueError
        except ValueError:
            raise DatasetError(f"{path}:{number}: expected 'Pn: 12 numbers' (a 3x4 projection matrix)") from None
        matrices[label.strip() or f"P{len(matrices)}"] = matrix
    return matrices


def camera_projection(calib: Path, camera: str) -> np.ndarray:
    """Projection matrix of ``camera`` (image_N -> PN): ``K [I | t]`` in the rectified frame of camera 0."""
    label = f"P{camera[-1]}"
    projection = read_projections(calib).get(label)
    if projection is None:
        raise DatasetError(f"{calib}: no {label} row (the projection matrix of {camera}/)")
    if projection[0, 0] <= 0 or projection[1, 1] <= 0:
        raise DatasetError(f"{calib}: {label} has focal lengths {projection[0, 0]}, {projection[1, 1]}; "
                           "expected positive")
    return projection


def offset_from_left(projection: np.ndarray) -> np.ndarray:
    """``T_c0_cN``, camera N in the left camera's frame: rectified cameras share its rotation, and
    ``PN = K [I | t]`` maps a left-camera point ``X`` to ``X + t`` in camera N."""
    K = projection[:, :3]
    offset = np.eye(4)
    offset[:3, 3] = -np.linalg.solve(K, projection[:, 3])
    return offset


def read_kitti_poses(path: Path, count: int) -> np.ndarray:
    """``(count, 4, 4)`` poses from a KITTI poses file: one row-major 3x4 ``T_w_c0`` of 12 numbers per frame."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such poses file")
    rows = []
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
            if len(values) != 12 or not np.all(np.isfinite(values)):
                raise ValueError
        except ValueError:
            raise DatasetError(f"{path}:{number}: expected 12 numbers (a row-major 3x4 camera-to-world pose)") from None
        rows.append(values)
    if len(rows) != count:
        raise DatasetError(f"{path}: {len(rows)} poses for {count} frames (KITTI poses files have one per frame)")
    poses = np.tile(np.eye(4), (count, 1, 1))
    poses[:, :3, :] = np.asarray(rows).reshape(count, 3, 4)
    return poses


class KittiDataset(Dataset):
    """One camera of a KITTI odometry sequence (``--data sequences/NN`` opens image_0, ``sequences/NN/image_2``
    that camera). Timestamps from times.txt, intrinsics from calib.txt, GT from ``poses/NN.txt`` beside the
    ``sequences`` folder or ``data.groundtruth`` (a file in that format), moved from the left camera to this one."""

    kind = "kitti"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None,
                 groundtruth=None):
        path = Path(path)
        layout = kitti_layout(path)
        if layout is None:
            raise DatasetError(f"{path}: not a KITTI odometry sequence (expected times.txt beside image_0/ .. "
                               "image_3/)")
        sequence, camera_name = layout
        self._paths = list_images(sequence / camera_name)
        if not self._paths:
            raise DatasetError(f"{sequence / camera_name}: no images")
        times_file = sequence / "times.txt"
        times, _ = read_list(times_file, 1, numeric=True)
        if len(times) != len(self._paths):
            raise DatasetError(f"{times_file}: {len(times)} timestamps for the {len(self._paths)} images of "
                               f"{camera_name}/ (expected one per image)")
        projection = camera_projection(sequence / "calib.txt", camera_name)
        height, width = read_rgb(self._paths[0]).shape[:2]
        own = Camera(projection[0, 0], projection[1, 1], projection[0, 2], projection[1, 2], width, height)
        camera, coefficients = resolve_camera(path, width, height, (own, None), intrinsics, distortion)

        poses_file = sequence.parent.parent / "poses" / f"{sequence.name}.txt"
        if groundtruth is not None:
            poses_file = Path(groundtruth)
        poses = [None] * len(times)
        if groundtruth is not None or poses_file.is_file():
            poses = list(read_kitti_poses(poses_file, len(times)) @ offset_from_left(projection))
        super().__init__(path, camera, times, poses, np.zeros(len(times), bool), coefficients, size, frames,
                         name=f"kitti-{sequence.name}-{camera_name}")

    def _read_image(self, source: int) -> np.ndarray:
        return read_rgb(self._paths[source])
