"""EuRoC MAV sequences in the ASL layout (``mav0/`` with ``cam0/data.csv``, ``cam0/data/*.png``,
``cam0/sensor.yaml`` and ``state_groundtruth_estimate0/data.csv``): one camera's raw (distorted) frames,
timestamps in nanoseconds, and the GT of the body (IMU) frame carried into the camera by its ``T_BS``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from fgslam.data.base import Camera, Dataset, Distortion, read_rgb, resolve_camera
from fgslam.data.camera_file import kalibr_camera, yaml_numbers
from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import check_increasing, read_lines
from fgslam.data.tum import MAX_TIME_DIFF, lookup_poses
from fgslam.geometry import tum_to_matrix

CAMERAS = ("cam0", "cam1")
GROUNDTRUTH = Path("state_groundtruth_estimate0") / "data.csv"
NS = 1e-9


def euroc_root(path: Path) -> Path | None:
    """The ``mav0`` folder of ``path`` (``mav0`` itself or the sequence folder holding it), if it is one."""
    for root in (path, path / "mav0"):
        if (root / "cam0" / "data.csv").is_file():
            return root
    return None


def read_csv(path: Path, columns: int, what: str) -> tuple[np.ndarray, list[list[str]], list[int]]:
    """Integer nanosecond timestamps, the next ``columns - 1`` fields and the line numbers of an ASL csv
    (``#`` header skipped, at least ``columns`` comma-separated fields, timestamps increasing); ``what``
    names the fields for the error."""
    if not path.is_file():
        raise DatasetError(f"{path}: no such file (expected '{what}' rows)")
    stamps, fields, numbers, previous = [], [], [], None
    for number, line in enumerate(read_lines(path), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = [part.strip() for part in line.split(",")]
        if len(parts) < columns or not parts[0].isdigit() or not all(parts[:columns]):
            raise DatasetError(f"{path}:{number}: expected '{what}', got '{line.strip()}'")
        stamp = int(parts[0])
        check_increasing(path, number, previous, stamp)
        previous = (number, stamp)
        stamps.append(stamp)
        fields.append(parts[1:columns])
        numbers.append(number)
    if not stamps:
        raise DatasetError(f"{path}: no rows (expected '{what}')")
    return np.asarray(stamps, dtype=np.int64), fields, numbers


def read_sensor(path: Path) -> tuple[Camera, Distortion | None, np.ndarray]:
    """Camera, distortion and ``T_BS`` (camera to body) of a camera's sensor.yaml."""
    try:
        spec = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file (the camera's intrinsics, distortion and T_BS)") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise DatasetError(f"{path}: cannot parse sensor file ({type(error).__name__})") from None
    if not isinstance(spec, dict):
        raise DatasetError(f"{path}: expected a mapping with T_BS, resolution, intrinsics, distortion_coefficients")
    camera, distortion = kalibr_camera(spec, f"{path}: ", "distortion_coefficients")
    T_BS = spec.get("T_BS")
    T_BS = np.asarray(yaml_numbers(T_BS.get("data") if isinstance(T_BS, dict) else T_BS, 16, f"{path}: T_BS.data"))
    T_BS = T_BS.reshape(4, 4)
    if not np.allclose(T_BS[3], [0, 0, 0, 1]) or not np.allclose(T_BS[:3, :3] @ T_BS[:3, :3].T, np.eye(3), atol=1e-6):
        raise DatasetError(f"{path}: T_BS: expected a rigid 4x4 transform (orthonormal rotation, last row 0 0 0 1)")
    return camera, distortion, T_BS


def body_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Nanosecond timestamps and ``T_WB`` of state_groundtruth_estimate0/data.csv (p xyz, q wxyz after the time)."""
    what = "timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, ..."
    stamps, fields, numbers = read_csv(path, 8, what)
    rows = []
    for number, row in zip(numbers, fields):
        try:
            values = [float(v) for v in row]
            if not np.all(np.isfinite(values)) or np.linalg.norm(values[3:7]) < 1e-9:
                raise ValueError
        except ValueError:
            raise DatasetError(f"{path}:{number}: expected '{what}' (finite numbers, a non-zero quaternion)") from None
        rows.append(values)
    table = np.asarray(rows)
    return stamps, tum_to_matrix(np.concatenate([table[:, :3], table[:, 4:7], table[:, 3:4]], axis=1))


class EurocDataset(Dataset):
    """One camera of an EuRoC sequence (``data.camera``: cam0, the default, or cam1), frames as recorded and
    undistorted by the preprocessing; GT ``T_WC = T_WB T_BS`` with the body pose interpolated to each
    frame's timestamp (within 0.02 s)."""

    kind = "euroc"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None,
                 camera=None):
        path = Path(path)
        root = euroc_root(path)
        if root is None:
            raise DatasetError(f"{path}: not an EuRoC sequence (expected mav0/cam0/data.csv)")
        camera_name = camera or "cam0"
        if camera_name not in CAMERAS:
            raise DatasetError(f"data.camera={camera_name!r}: expected one of {', '.join(CAMERAS)}")
        folder = root / camera_name
        stamps, fields, numbers = read_csv(folder / "data.csv", 2, "timestamp [ns],filename")
        self._paths = [folder / "data" / row[0] for row in fields]
        for number, image in zip(numbers, self._paths):
            if not image.is_file():
                raise DatasetError(f"{folder / 'data.csv'}:{number}: no image {image.name} in {folder / 'data'}")
        own, coefficients, T_BS = read_sensor(folder / "sensor.yaml")
        height, width = read_rgb(self._paths[0]).shape[:2]
        native, coefficients = resolve_camera(folder / "sensor.yaml", width, height, (own, coefficients), intrinsics,
                                              distortion)
        times = stamps * NS
        poses = [None] * len(times)
        if (root / GROUNDTRUTH).is_file():
            gt_stamps, T_WB = body_poses(root / GROUNDTRUTH)
            poses = [None if T is None else T @ T_BS
                     for T in lookup_poses(times, gt_stamps * NS, T_WB, MAX_TIME_DIFF)]
        sequence = root.parent.name if root.name == "mav0" else root.name
        super().__init__(path, native, times, poses, np.zeros(len(times), bool), coefficients, size, frames,
                         name=f"euroc-{sequence}-{camera_name}")

    def _read_image(self, source: int) -> np.ndarray:
        return read_rgb(self._paths[source])
