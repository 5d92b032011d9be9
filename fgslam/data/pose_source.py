"""Where a run's camera poses come from (`tracking.source`): the poses given for a dataset's frames.

`slam` estimates them. `gt` takes the dataset's GT poses and `file` a TUM trajectory (COLMAP's, another
system's, or an earlier run's `trajectory.txt`), so that a map can be built from known poses. A file is
associated to the frames by timestamp exactly as the dataset readers associate their GT
(`fgslam.data.tum.lookup_poses`: interpolated between the two samples around a frame when both are
within the tolerance, else the nearest one within it). Here, beside the datasets, because the
rolling-shutter rectification (`fgslam.data.rolling_shutter`) takes its rates from these poses too.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.data.tum import lookup_poses

if TYPE_CHECKING:
    from fgslam.tracking.settings import TrackerSettings

SHOWN_MISSING = 5


def given_poses(tracking: TrackerSettings, dataset) -> np.ndarray | None:
    """`T_wc` `(N, 4, 4)` for every frame of `dataset` from the `tracking:` settings; None for slam.

    Raises DatasetError when the dataset has no GT, the file is missing or malformed, or a frame gets no pose
    (the settings themselves were checked when they were read: a file source names its file).
    """
    if tracking.source == "slam":
        return None
    if tracking.source == "gt":
        return _gt_poses(dataset)
    return _file_poses(Path(tracking.trajectory_file), dataset, tracking.trajectory_max_diff)


def _gt_poses(dataset) -> np.ndarray:
    poses = dataset.gt_poses()
    if poses is None:
        raise DatasetError(f"tracking.source=gt: dataset {dataset.name} ({dataset.path}) has no GT poses; "
                           "use tracking.source=file with tracking.trajectory_file, or slam")
    _require_all(poses, dataset, f"tracking.source=gt: dataset {dataset.name} ({dataset.path})", "GT pose")
    return poses


def _file_poses(path: Path, dataset, max_diff: float) -> np.ndarray:
    times, poses = read_tum_trajectory(path)
    found = lookup_poses(dataset.timestamps, times, poses, max_diff)
    stacked = np.stack([np.full((4, 4), np.nan) if p is None else p for p in found])
    _require_all(stacked, dataset, f"tracking.trajectory_file {path}",
                 f"pose within tracking.trajectory_max_diff={max_diff:g} s of its timestamp")
    return stacked


def _require_all(poses: np.ndarray, dataset, origin: str, what: str) -> None:
    """A given-pose run needs a pose for every frame: name the frames that lack one."""
    missing = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
    if missing.size == 0:
        return
    shown = ", ".join(f"{i} (t={dataset.timestamps[i]:.6f})" for i in missing[:SHOWN_MISSING])
    more = f" and {missing.size - SHOWN_MISSING} more" if missing.size > SHOWN_MISSING else ""
    raise DatasetError(f"{origin}: {missing.size} of {len(poses)} frames have no {what}: frames {shown}{more} "
                       f"of dataset {dataset.name} (select frames with data.frames)")
