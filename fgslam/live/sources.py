"""Frames that arrive one at a time with no sequence behind them: `(timestamp, image)` pairs from any iterator,
or a `cv2.VideoCapture` (a camera's device index, a stream URL). Nobody knows how many will come.

`LiveSource` numbers the frames as they arrive and preprocesses them as a dataset would (`data.size` /
`data.pixels`, `data.distortion`); its `LiveSequence` stands where a run reads a `Dataset`: it learns the
timestamps as frames arrive and gives a keyframe's frame back from the tracker's graph (fusion with a mono
prior reads keyframes again; no other frame is kept).
"""
from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from fgslam.data.base import AUTO, Camera, Frame, Preprocessor, check_distortion, check_intrinsics, check_size
from fgslam.data.errors import DatasetError
from fgslam.live.realtime import NewestOnly


class LiveSequence:
    """What a session reads of a live source's frames: the camera (`native_camera` before preprocessing), the
    timestamps so far, no GT; `sequence[i]` is
    keyframe i's frame, from `graph` (the tracker's, set once the session exists)."""

    kind = "live"
    gt_mesh = None
    has_gt_pose = has_gt_depth = False

    def __init__(self, name: str, native: Camera, camera: Camera):
        self.name, self.native_camera, self.camera = name, native, camera
        self.graph = None
        self._timestamps: list[float] = []

    def __len__(self) -> int:
        return len(self._timestamps)

    @property
    def timestamps(self) -> np.ndarray:
        return np.array(self._timestamps, dtype=np.float64)

    def gt_poses(self) -> None:
        return None

    def arrived(self, timestamp: float) -> int:
        """The index of a frame that has just arrived at `timestamp` (seconds, after the previous one's)."""
        if self._timestamps and not timestamp > self._timestamps[-1]:
            raise DatasetError(f"{self.name}: frame {len(self)} has timestamp {timestamp:.6f}, not after the "
                               f"previous frame's {self._timestamps[-1]:.6f} (timestamps must increase)")
        self._timestamps.append(float(timestamp))
        return len(self) - 1

    def __getitem__(self, index: int) -> Frame:
        keyframes = self.graph.keyframes if self.graph is not None else ()
        kf = next((kf for kf in reversed(keyframes) if kf.frame == index), None)
        if kf is None:
            raise IndexError(f"{self.name}: frame {index} is gone (a live source keeps its keyframes' images only)")
        return Frame(index, kf.timestamp, kf.image, None, None)


def live_camera(camera, width: int, height: int, name: str) -> Camera:
    """The native camera of a live source: a `Camera` of its frames' size, or `[fx, fy, cx, cy]`."""
    if camera is None or (isinstance(camera, str) and camera == AUTO):
        raise DatasetError(f"{name}: a live source needs its camera (camera=[fx, fy, cx, cy] or a Camera, or "
                           f"data.intrinsics): intrinsics cannot be estimated from frames that have not arrived")
    if isinstance(camera, Camera):
        if (camera.width, camera.height) != (width, height):
            raise DatasetError(f"{name}: the camera is {camera.width}x{camera.height} but frames are {width}x{height}")
        return camera
    return check_intrinsics(camera, width, height, key=f"{name}: camera")


class LiveSource:
    """The frames of `pairs` (`(timestamp s, image)`, the image RGB uint8 HxWx3) as they arrive, numbered from 0.
    The first is read here: its size completes `camera` ([fx, fy, cx, cy] or a `Camera`); `data` is a config's
    `data:` section (size or pixels, distortion)."""

    def __init__(self, name: str, pairs: Iterable, camera, data: dict):
        self.name = name
        pairs = iter(pairs)
        first = next(pairs, None)
        if first is None:
            _close(pairs)
            raise DatasetError(f"{name}: the source delivered no frame")
        try:
            _, image = first
            height, width = image.shape[:2]
        except (TypeError, ValueError, AttributeError):
            _close(pairs)
            raise DatasetError(f"{name}: frame 0: expected a (timestamp, image) pair, the image an RGB uint8 "
                               f"array") from None
        native = live_camera(camera, width, height, name)
        self.preprocess = Preprocessor(native, check_distortion(data["distortion"]),
                                       check_size(data.get("pixels") or data["size"]))
        self.sequence = LiveSequence(name, native, self.preprocess.camera)
        self._source, self._reader = pairs, None
        self._arrivals = self._arrive(itertools.chain([first], pairs), pairs)

    def _arrive(self, pairs: Iterator, source: Iterator) -> Iterator[tuple[int, float, np.ndarray]]:
        """`(index, timestamp, image)` of each pair as it comes, checked; closing it closes `source`."""
        expected = (self.preprocess.native.height, self.preprocess.native.width, 3)
        try:
            for pair in pairs:
                where = f"{self.name}: frame {len(self.sequence)}"
                try:
                    timestamp, image = pair
                    timestamp = float(timestamp)
                except (TypeError, ValueError):
                    raise DatasetError(f"{where}: expected a (timestamp in seconds, image) pair") from None
                if not math.isfinite(timestamp):
                    raise DatasetError(f"{where}: timestamp {timestamp} is not finite")
                if not (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.shape == expected):
                    raise DatasetError(f"{where}: expected an RGB uint8 image of shape {expected}, got "
                                       f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
                yield self.sequence.arrived(timestamp), timestamp, image
        finally:
            _close(source)

    def frames(self, realtime: bool, dropped: list[int]) -> Iterator[Frame]:
        """The frames, every one in turn, or with `realtime` the newest each time (the others to `dropped`)."""
        if realtime:
            self._reader = NewestOnly(self._arrivals, dropped)
        try:
            for index, timestamp, image in self._reader or self._arrivals:
                yield Frame(index, timestamp, self.preprocess.image(image), None, None)
        finally:
            self.close()

    def close(self) -> None:
        """Stop reading: the reading thread closes the source after its current frame; else it is closed here."""
        if self._reader is not None:
            self._reader.close()
        else:
            self._arrivals.close()
            _close(self._source)


def _close(iterator) -> None:
    if hasattr(iterator, "close"):
        iterator.close()


def live_source(source, camera, data: dict) -> LiveSource:
    """The live source `source` is: a `cv2.VideoCapture`, a device index, a stream URL (or a device path, or
    anything else OpenCV opens), or an iterable of `(timestamp, image)` pairs. A file or folder is refused: as a
    dataset (`fgslam.data.open_dataset`) it has its own timestamps, and GT where it ships some."""
    if isinstance(source, bool) or not isinstance(source, (int, str, cv2.VideoCapture)):
        if not isinstance(source, Iterable):
            raise DatasetError(f"fgslam.stream: expected a Dataset, a device index, a stream URL, a cv2.VideoCapture "
                               f"or (timestamp, image) pairs, got {type(source).__name__}")
        return LiveSource("frames", source, camera, data)
    if isinstance(source, str) and (Path(source).is_file() or Path(source).is_dir()):
        raise DatasetError(f"{source}: a file or folder, not a live source: open it with "
                           f"fgslam.data.open_dataset (a video or image sequence keeps its own timestamps)")
    name = f"camera {source}" if isinstance(source, int) else "capture" if isinstance(source, cv2.VideoCapture) \
        else source
    capture = source if isinstance(source, cv2.VideoCapture) else cv2.VideoCapture(source)
    if not capture.isOpened():
        raise DatasetError(f"{name}: cannot open it (no such device or stream, or it is busy)")
    return LiveSource(name, captured(capture), camera, data)


def captured(capture: cv2.VideoCapture) -> Iterator[tuple[float, np.ndarray]]:
    """The frames of `capture`, RGB, stamped with their arrival (seconds since the first was asked for: what a
    device or stream reports as its own time varies); ends when it delivers no more, and releases it."""
    start = time.monotonic()
    try:
        while True:
            ok, bgr = capture.read()
            if not ok:
                return
            yield time.monotonic() - start, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        capture.release()
