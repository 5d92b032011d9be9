"""Priors computed elsewhere, one file per frame: `.npy` (any float array) or 16-bit `.png`.

A file belongs to a frame when its stem is the frame index (digits after an optional non-digit
prefix: `00012`, `frame000012`, `depth_12`) or the frame's timestamp (`1305031229.528748`, as
TUM names its images). 16-bit PNGs are divided by `png_scale`. Files at another resolution
are resized to the input image (so they must cover the same field of view).
"""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from fgslam.data.errors import DatasetError
from fgslam.errors import ConfigError, MissingFileError

from .base import VALUE_KINDS, MonoPrior

SUFFIXES = (".npy", ".png")
_INDEX_STEM = re.compile(r"^\D*?(\d+)$")
_TIME_STEM = re.compile(r"^\d+\.\d+$")


class FilesPrior(MonoPrior):
    name = "files"

    def __init__(self, path: str | Path | None, output: str | None = None, metric: bool = False,
                 png_scale: float = 1.0):
        if not path:
            raise ConfigError("mono.kind=files needs mono.path: the folder of per-frame priors")
        self.folder = Path(path)
        if not self.folder.is_dir():
            raise MissingFileError(f"mono.path={self.folder} is not a folder")
        self.kind = output or "depth"
        if self.kind not in VALUE_KINDS:
            raise ConfigError(f"mono.output must be one of {VALUE_KINDS} or null, got {output!r}")
        if png_scale <= 0:
            raise ConfigError(f"mono.png_scale must be positive, got {png_scale}")
        self.metric = bool(metric)
        self.png_scale = float(png_scale)
        self._by_index: dict[int, list[Path]] = {}
        self._by_time: list[tuple[float, Path]] = []
        for f in sorted(self.folder.iterdir()):
            if f.suffix.lower() not in SUFFIXES:
                continue
            if _TIME_STEM.match(f.stem):
                self._by_time.append((float(f.stem), f))
            elif m := _INDEX_STEM.match(f.stem):
                self._by_index.setdefault(int(m.group(1)), []).append(f)
        if not self._by_index and not self._by_time:
            raise MissingFileError(f"mono.path={self.folder} has no .npy/.png files named by "
                                   "frame index or timestamp")

    def file_for(self, frame) -> Path:
        if frame is None:
            raise ValueError("mono.kind=files needs the frame (its index/timestamp) to find the file")
        found = list(self._by_index.get(int(frame.index), []))
        found += [f for t, f in self._by_time if abs(t - float(frame.timestamp)) < 1e-4]
        if len(found) != 1:
            what = "no file" if not found else f"several files ({', '.join(f.name for f in found)})"
            raise MissingFileError(f"mono.path={self.folder}: {what} for frame index {frame.index} "
                                   f"/ timestamp {frame.timestamp:.6f}")
        return found[0]

    def predict(self, image: np.ndarray, frame) -> np.ndarray:
        path = self.file_for(frame)
        if path.suffix.lower() == ".npy":
            value = np.squeeze(np.load(path))
        else:
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                raise DatasetError(f"{path}: expected a single-channel 16-bit PNG")
            value = raw.astype(np.float32) / self.png_scale
        if value.ndim != 2:
            raise DatasetError(f"{path}: expected a 2-D prior map, got shape {value.shape}")
        return value.astype(np.float32)

    def describe(self) -> dict:
        return {**super().describe(), "path": str(self.folder)}
