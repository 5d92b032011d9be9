"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw`` per line): the exchange format of every
trajectory this project reads or writes (ground truth, estimates, evo)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.data.errors import DatasetError
from fgslam.geometry import matrix_to_tum, tum_to_matrix
from fgslam.runtime.files import write_text


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps ``(N,)`` and poses ``T_wc`` ``(N, 4, 4)``; ``#`` comments, blank lines and commas allowed.
    Every value must be a finite number and the timestamps must increase strictly (DatasetError naming
    the line otherwise: a trajectory out of order would be associated and interpolated wrongly)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such trajectory file")
    rows = []
    previous = None
    for number, line in enumerate(read_lines(path), start=1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        fields = line.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = []
        if len(values) != 8 or not np.all(np.isfinite(values)):
            raise DatasetError(f"{path}:{number}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw'")
        check_increasing(path, number, previous, values[0])
        previous = (number, values[0])
        rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no poses in trajectory file")
    table = np.asarray(rows, dtype=np.float64)
    if np.any(np.linalg.norm(table[:, 4:], axis=1) < 1e-9):
        raise DatasetError(f"{path}: zero quaternion in trajectory file")
    return table[:, 0], tum_to_matrix(table[:, 1:])


def read_lines(path: Path) -> list[str]:
    """The lines of a text file; DatasetError (one line) for a file that is not text."""
    try:
        return path.read_text().splitlines()
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not a text file") from None


def check_increasing(path: Path, number: int, previous: tuple[int, float] | None, timestamp: float) -> None:
    """DatasetError unless `timestamp` (line `number`) is after the one on the `previous` (line, time)."""
    if previous is not None and timestamp <= previous[1]:
        raise DatasetError(f"{path}:{number}: timestamp {timestamp!r} does not increase (line {previous[0]} has "
                           f"{previous[1]!r}); the file must be sorted by time, without repeats")


def write_tum_trajectory(path: str | Path, timestamps: np.ndarray, poses: np.ndarray) -> Path:
    """Write poses ``(N, 4, 4)`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(timestamps), 4, 4):
        raise ValueError(f"{path}: {len(timestamps)} timestamps but poses of shape {poses.shape}")
    table = np.concatenate([timestamps[:, None], matrix_to_tum(poses)], axis=1)
    lines = "".join(f"{row[0]:.6f} " + " ".join(f"{v:.9f}" for v in row[1:]) + "\n" for row in table)
    write_text(path, "# timestamp tx ty tz qx qy qz qw\n" + lines)
    return path
