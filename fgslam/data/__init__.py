"""Datasets behind one interface: ``open_dataset(path)`` -> ``Dataset`` of preprocessed ``Frame``s;
``dataset_from_config(cfg)`` -> the dataset a config's ``data:`` section names, as a run sees it."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

from fgslam.data.base import Camera, Dataset, Frame, Preprocessor, parse_frame_range, read_ahead
from fgslam.data.errors import DatasetError
from fgslam.data.folder import IMAGE_SUFFIXES, VIDEO_SUFFIXES, ImageFolderDataset, VideoDataset
from fgslam.data.replica import ReplicaDataset
from fgslam.data.rolling_shutter import rectified_dataset
from fgslam.data.scannet import ScanNetDataset
from fgslam.data.settings import DatasetKind, DataSettings
from fgslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from fgslam.data.tum import SyntheticDataset, TumDataset
from fgslam.settings import settings_from
from fgslam.tracking.settings import TrackerSettings

KINDS = get_args(DatasetKind)

__all__ = [
    "KINDS", "Camera", "Dataset", "DatasetError", "Frame", "Preprocessor", "dataset_from_config", "dataset_info",
    "detect_kind", "open_dataset", "parse_frame_range", "read_ahead", "read_tum_trajectory", "write_tum_trajectory",
]


def detect_kind(path: Path) -> str:
    """The dataset kind a path holds, from its layout."""
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return "folder"
        raise DatasetError(f"{path}: not a dataset folder or a video ({', '.join(sorted(VIDEO_SUFFIXES))})")
    if (path / "rgb.txt").is_file():
        return "synthetic" if (path / "camera.yaml").is_file() and (path / "mesh.ply").is_file() else "tum"
    if (path / "results").is_dir():
        return "replica"
    if (path / "color").is_dir() or (path / "frames" / "color").is_dir():
        return "scannet"
    if any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        return "folder"
    raise DatasetError(
        f"{path}: unrecognised dataset layout (expected rgb.txt, results/, color/ or images); set data.kind"
    )


def open_dataset(path, kind=None, size=None, frames=None, intrinsics=None, distortion=None,
                 depth_scale=None, groundtruth=None) -> Dataset:
    """Open the dataset at ``path`` (``kind`` auto-detected when None). ``size`` [W, H] after resize +
    centre crop (an int: a pixel budget at the native aspect ratio), ``frames`` "A:B[:S]", ``intrinsics``
    [fx, fy, cx, cy] and ``distortion`` of the native image override the dataset's own, ``depth_scale``
    overrides its depth PNG scale, ``groundtruth`` is a TUM trajectory of a folder dataset's GT poses (the
    other kinds carry their own)."""
    if path is None:
        raise DatasetError("data.path is not set")
    path = Path(path).expanduser()
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset folder or file")
    kind = kind or detect_kind(path)
    options = dict(size=size, frames=frames, intrinsics=intrinsics, distortion=distortion, depth_scale=depth_scale)
    if kind == "folder":
        return (VideoDataset if path.is_file() else ImageFolderDataset)(path, groundtruth=groundtruth, **options)
    if groundtruth is not None:
        raise DatasetError(f"data.groundtruth is for folder datasets; a {kind} dataset carries its own GT")
    readers = {"tum": TumDataset, "synthetic": SyntheticDataset, "replica": ReplicaDataset, "scannet": ScanNetDataset}
    if kind not in readers:
        raise DatasetError(f"data.kind={kind!r}: expected one of {', '.join(KINDS)}")
    if not path.is_dir():
        raise DatasetError(f"{path}: a {kind} dataset must be a folder")
    return readers[kind](path, **options)


def dataset_from_config(cfg: dict, rectify: bool = True) -> Dataset:
    """The dataset of `cfg["data"]` (path, kind, size or pixels, frames, intrinsics, distortion, depth_scale), rectified
    for `data.rolling_shutter` > 0 with rates from the poses `cfg["tracking"]` gives or from flow
    (`rectified_dataset`). A run and its evaluation both open it here, so the map is scored against the
    images it was fitted to. `rectify=False`: the frames as recorded (dataset summaries, the readout's own
    calibration, methods compared on the raw video). A run's saved config.yaml is read through
    `fgslam.config.saved_config` first (keys it lacks take base.yaml's value)."""
    d = settings_from(cfg["data"], DataSettings, "data")
    dataset = open_dataset(d.path, kind=d.kind, size=d.pixels or d.size, frames=d.frames, intrinsics=d.intrinsics,
                           distortion=d.distortion, depth_scale=d.depth_scale, groundtruth=d.groundtruth)
    if not rectify or d.rolling_shutter == 0:
        return dataset
    return rectified_dataset(dataset, d.rolling_shutter, settings_from(cfg["tracking"], TrackerSettings, "tracking"))


def dataset_info(ds: Dataset) -> dict:
    """What ``fgslam info`` prints: the dataset as the pipeline will see it (after preprocessing)."""
    camera = ds.camera
    return {
        "kind": ds.kind,
        "name": ds.name,
        "frames": len(ds),
        "image_size": [camera.width, camera.height],
        "intrinsics": [round(float(v), 6) for v in camera.intrinsics],
        "intrinsics_estimated": camera.estimated,   # a guess: `fgslam run` estimates the focal length first
        "has_gt_pose": ds.has_gt_pose,
        "has_gt_depth": ds.has_gt_depth,
        "frames_with_gt_pose": ds.frames_with_gt_pose,
        "frames_with_gt_depth": ds.frames_with_gt_depth,
        "gt_mesh": None if ds.gt_mesh is None else str(ds.gt_mesh),
    }
