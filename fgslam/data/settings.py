"""The `data:` config section as a typed object (keys, defaults and meanings: configs/base.yaml).

What a value may be is checked here, when the config is read; what it means for a dataset on disk (a frame
selection that selects nothing, intrinsics of the wrong image) when the dataset is opened (fgslam/data).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from fgslam.data.base import check_distortion, check_model, check_size, frame_slice
from fgslam.data.errors import DatasetError
from fgslam.settings import bounded

DatasetKind = Literal["tum", "replica", "scannet", "folder", "synthetic", "kitti", "euroc", "rosbag"]


@dataclass(frozen=True)
class DataSettings:
    kind: DatasetKind | None
    path: str | None
    frames: str | None
    size: tuple[int, int] | None
    pixels: int | None = bounded(ge=1)
    intrinsics: tuple[float, float, float, float] | Literal["auto"] | None
    distortion: tuple[float, ...] | None
    camera_model: Literal["pinhole", "fisheye"]
    camera_file: str | None
    depth_scale: float | None = bounded(gt=0.0)
    groundtruth: str | None
    camera: Literal["cam0", "cam1"] | None
    topic: str | None
    camera_info_topic: str | None
    rolling_shutter: float = bounded(ge=0.0)

    def check(self, prefix: str) -> None:
        if self.frames is not None:
            frame_slice(self.frames)
        check_size(self.size)
        distortion = None if self.distortion is None else list(self.distortion)     # as the config wrote it
        check_model(self.camera_model, f"{prefix}.camera_model", distortion, f"{prefix}.distortion")
        check_distortion(distortion, f"{prefix}.distortion", self.camera_model)
        if isinstance(self.intrinsics, tuple) and min(self.intrinsics[:2]) <= 0:
            raise DatasetError(f"{prefix}.intrinsics={list(self.intrinsics)}: focal lengths must be positive")
