"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw`` per line): the exchange format of every
trajectory this project reads or writes (ground truth, estimates, evo)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fgslam.data.errors import DatasetError
from fgslam.geometry import matrix_to_tum, tum_to_matrix
from fgslam.runio import write_text


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps ``(N,)`` and poses ``T_wc`` ``(N, 4, 4)``; ``#`` comments, blank lines and commas allowed."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such trajectory file")
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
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
        rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no poses in trajectory file")
    table = np.asarray(rows, dtype=np.float64)
    if np.any(np.linalg.norm(table[:, 4:], axis=1) < 1e-9):
        raise DatasetError(f"{path}: zero quaternion in trajectory file")
    return table[:, 0], tum_to_matrix(table[:, 1:])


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
