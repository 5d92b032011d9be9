"""Datasets behind one interface: ``open_dataset(path)`` -> ``Dataset`` of preprocessed ``Frame``s;
``dataset_from_config(cfg)`` -> the dataset a config's ``data:`` section names, as a run sees it."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

from fgslam.data.base import (
    Camera,
    Dataset,
    Distortion,
    Frame,
    Preprocessor,
    check_model,
    distortion_of,
    parse_frame_range,
    read_ahead,
)
from fgslam.data.camera_file import read_camera_file
from fgslam.data.errors import DatasetError
from fgslam.data.euroc import EurocDataset, euroc_root
from fgslam.data.folder import IMAGE_SUFFIXES, ImageFolderDataset
from fgslam.data.kitti import KittiDataset, kitti_layout
from fgslam.data.replica import ReplicaDataset
from fgslam.data.rolling_shutter import rectified_dataset
from fgslam.data.rosbag import BAG_SUFFIXES, RosbagDataset, is_bag
from fgslam.data.scannet import ScanNetDataset
from fgslam.data.settings import DatasetKind, DataSettings
from fgslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from fgslam.data.tum import SyntheticDataset, TumDataset
from fgslam.data.video import VIDEO_SUFFIXES, VideoDataset
from fgslam.settings import settings_from
from fgslam.tracking.settings import TrackerSettings

__all__ = [
    "KINDS", "Camera", "Dataset", "DatasetError", "Distortion", "Frame", "Preprocessor", "dataset_from_config",
    "dataset_info", "detect_kind", "open_dataset", "parse_frame_range", "read_ahead", "read_tum_trajectory",
    "write_tum_trajectory",
]


def detect_kind(path: Path) -> str:
    """The dataset kind a path holds, from its layout."""
    if is_bag(path):
        return "rosbag"
    if path.is_file():
        if path.suffix.lower() in VIDEO_SUFFIXES:
            return "folder"
        raise DatasetError(f"{path}: not a dataset folder, a video ({', '.join(sorted(VIDEO_SUFFIXES))}) or a bag "
                           f"({', '.join(sorted(BAG_SUFFIXES))})")
    if (path / "rgb.txt").is_file():
        return "synthetic" if (path / "camera.yaml").is_file() and (path / "mesh.ply").is_file() else "tum"
    if (path / "results").is_dir():
        return "replica"
    if (path / "color").is_dir() or (path / "frames" / "color").is_dir():
        return "scannet"
    if kitti_layout(path) is not None:
        return "kitti"
    if euroc_root(path) is not None:
        return "euroc"
    if any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        return "folder"
    raise DatasetError(
        f"{path}: unrecognised dataset layout (expected rgb.txt, results/, color/, times.txt, mav0/, "
        "metadata.yaml or images); set data.kind"
    )


READERS = {"tum": TumDataset, "replica": ReplicaDataset, "scannet": ScanNetDataset, "folder": ImageFolderDataset,
           "synthetic": SyntheticDataset, "kitti": KittiDataset, "euroc": EurocDataset, "rosbag": RosbagDataset}
KINDS = get_args(DatasetKind)
KIND_OPTIONS = {"groundtruth": ("folder", "kitti"), "camera": ("euroc",), "topic": ("rosbag",),
                "camera_info_topic": ("rosbag",)}
"""The options only some kinds take (the others carry their own or have no use for them)."""


def open_dataset(path, kind=None, size=None, frames=None, intrinsics=None, distortion=None, camera_model=None,
                 camera_file=None, depth_scale=None, groundtruth=None, camera=None, topic=None,
                 camera_info_topic=None) -> Dataset:
    """Open the dataset at ``path`` (``kind`` auto-detected when None). ``size`` [W, H] after resize +
    centre crop (an int: a pixel budget at the native aspect ratio), ``frames`` "A:B[:S]", ``intrinsics``
    [fx, fy, cx, cy] and ``distortion`` of the native image override the dataset's own (``camera_model``, pinhole
    when None, says which model's coefficients ``distortion`` holds), ``camera_file`` (a COLMAP cameras.txt, a
    Kalibr camchain, a camera.yaml) replaces the dataset's own calibration, ``depth_scale`` overrides its depth PNG
    scale, ``groundtruth`` is the GT of a folder (a TUM trajectory) or kitti dataset
    (a KITTI poses file; the other kinds carry their own), ``camera`` the camera of an EuRoC sequence,
    ``topic`` and ``camera_info_topic`` the image and CameraInfo topics of a bag."""
    if path is None:
        raise DatasetError("data.path is not set")
    path = Path(path).expanduser()
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset folder or file")
    kind = kind or detect_kind(path)
    if kind not in READERS:
        raise DatasetError(f"data.kind={kind!r}: expected one of {', '.join(KINDS)}")
    model = check_model(camera_model or "pinhole", "data.camera_model", distortion, "data.distortion")
    distortion = distortion_of(distortion, "data.distortion", model)
    if camera_file is not None:
        calibration = read_camera_file(camera_file)
        intrinsics = calibration if intrinsics is None else intrinsics      # data.intrinsics overrides it
    options = dict(size=size, frames=frames, intrinsics=intrinsics, distortion=distortion, depth_scale=depth_scale)
    specific = dict(groundtruth=groundtruth, camera=camera, topic=topic, camera_info_topic=camera_info_topic)
    for key, value in specific.items():
        if value is not None and kind not in KIND_OPTIONS[key]:
            raise DatasetError(f"data.{key} is for {' and '.join(KIND_OPTIONS[key])} datasets, not {kind}")
        if kind in KIND_OPTIONS[key]:
            options[key] = value
    if kind == "folder" and path.is_file():
        return VideoDataset(path, **options)
    if not path.is_dir() and kind != "rosbag":
        raise DatasetError(f"{path}: a {kind} dataset must be a folder")
    return READERS[kind](path, **options)


def dataset_from_config(cfg: dict, rectify: bool = True) -> Dataset:
    """The dataset of `cfg["data"]` (path, kind, size or pixels, frames, intrinsics, distortion, camera_model,
    camera_file, depth_scale and the options of some kinds: groundtruth, camera, topic, camera_info_topic), rectified
    for `data.rolling_shutter` > 0 with rates from the poses `cfg["tracking"]` gives or from flow
    (`rectified_dataset`). A run and its evaluation both open it here, so the map is scored against the
    images it was fitted to. `rectify=False`: the frames as recorded (dataset summaries, the readout's own
    calibration, methods compared on the raw video). A run's saved config.yaml is read through
    `RunDir.read_config` first (keys it lacks take base.yaml's value)."""
    d = settings_from(cfg["data"], DataSettings, "data")
    dataset = open_dataset(d.path, kind=d.kind, size=d.pixels or d.size, frames=d.frames, intrinsics=d.intrinsics,
                           distortion=d.distortion, camera_model=d.camera_model, camera_file=d.camera_file,
                           depth_scale=d.depth_scale, groundtruth=d.groundtruth, camera=d.camera, topic=d.topic,
                           camera_info_topic=d.camera_info_topic)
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
