"""Video files as the user's own footage. PyAV (the ``video`` extra) gives every frame its presentation timestamp,
which phone footage needs (its frame rate varies with exposure and load), and turns frames upright by the display
matrix (or the older ``rotate`` tag) that phones write instead of rotating the pixels. Without PyAV, OpenCV reads
the file: it turns frames upright too, but its timestamps come from the nominal frame rate."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import cv2
import numpy as np

from fgslam.data.base import Dataset, resolve_camera
from fgslam.data.errors import DatasetError
from fgslam.data.folder import default_camera, groundtruth_poses
from fgslam.errors import first_line

LOG = logging.getLogger(__name__)

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg"}


def quarter_turn(matrix: np.ndarray, path: Path) -> np.ndarray:
    """The signed permutation (2x2, entries -1 / 0 / 1) of a display matrix's linear part: phones rotate by
    quarter turns and mirror at most. FFmpeg's layout maps a source pixel ``(p, q)`` (x right, y down) to the
    display's ``(a p + c q, b p + d q)`` for ``matrix = [[a, b, u], [c, d, v], [x, y, w]]``."""
    linear = np.asarray(matrix, dtype=np.float64)[:2, :2].T     # [[a, c], [b, d]]: display = linear @ source
    scale = np.abs(np.linalg.det(linear)) ** 0.5
    steps = np.round(linear / scale) if scale > 0 else linear
    if scale == 0 or not np.allclose(linear / scale, steps, atol=1e-3) or abs(np.linalg.det(steps)) != 1:
        angle = np.degrees(np.arctan2(linear[1, 0], linear[0, 0]))
        raise DatasetError(f"{path}: the display matrix turns frames by {angle:.1f} degrees (only quarter turns "
                           "and mirroring are supported)")
    return steps.astype(int)


def clockwise(degrees: float) -> np.ndarray:
    """The display matrix's linear part for a ``rotate`` tag: a clockwise turn on screen."""
    radians = np.radians(degrees)
    c, s = np.cos(radians), np.sin(radians)
    return np.array([[c, s], [-s, c]])        # rows [a, b], [c, d] as av_display_rotation_set writes them


def upright(rgb: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """The frame as displayed: ``steps`` (``quarter_turn``) applied to its pixel coordinates."""
    if steps[0, 0] == 0:                        # a quarter turn: display x comes from source y
        rgb = rgb.transpose(1, 0, 2)
        flip_x, flip_y = steps[0, 1] < 0, steps[1, 0] < 0
    else:
        flip_x, flip_y = steps[0, 0] < 0, steps[1, 1] < 0
    return rgb[::-1 if flip_y else 1, ::-1 if flip_x else 1]


class PyAVVideo:
    """The first video stream of a file through PyAV. Opening reads the file once without decoding (the packets'
    presentation timestamps, which are the frames' in presentation order) and decodes the first frame (the
    size and the display matrix). A frame is decoded from the keyframe before it unless it is the next one, as
    during a run; one lock keeps the decoder to one thread at a time."""

    def __init__(self, path: Path, av):
        self.path = path
        self._av = av
        try:
            self._container = av.open(str(path))
            if not self._container.streams.video:
                raise DatasetError(f"{path}: no video stream")
            self._stream = self._container.streams.video[0]
            self._stream.thread_type = "AUTO"
            pts = sorted(packet.pts for packet in self._container.demux(self._stream)
                         if packet.pts is not None and not packet.is_discard)
        except av.FFmpegError as error:
            raise DatasetError(f"{path}: cannot read video ({first_line(error)})") from None
        if not pts:
            raise DatasetError(f"{path}: cannot read video (no frames)")
        repeated = np.flatnonzero(np.diff(pts) == 0)
        if len(repeated):
            raise DatasetError(f"{path}: frames {repeated[0]} and {repeated[0] + 1} have the same presentation "
                               f"timestamp {pts[repeated[0]]}")
        self._pts = pts
        self.timestamps = np.asarray(pts, dtype=np.float64) * float(self._stream.time_base)
        self._lock = threading.Lock()
        self._frames, self._next = None, None
        first = self._decode(0)
        self._steps = self._orientation(first)
        self.height, self.width = upright(first.to_ndarray(format="rgb24"), self._steps).shape[:2]

    def _orientation(self, frame) -> np.ndarray:
        """The display matrix of the frames (FFmpeg hands the container's to every decoded frame), else the
        stream's ``rotate`` tag (clockwise degrees), else none."""
        side = frame.side_data.get("DISPLAYMATRIX") if frame.side_data else None
        if side is not None:
            return quarter_turn(np.frombuffer(bytes(side), dtype=np.int32).reshape(3, 3), self.path)
        tags = {key.lower(): value for key, value in self._stream.metadata.items()}
        try:
            degrees = float(tags.get("rotate", 0))
        except ValueError:
            raise DatasetError(f"{self.path}: rotate tag {tags['rotate']!r} is not a number of degrees") from None
        return quarter_turn(clockwise(degrees), self.path)

    def _decode(self, index: int):
        """Frame ``index``: the running decoder's next one, else decoded from the keyframe before it, else (an open
        GOP, whose keyframe is shown after frames that depend on the one before it) from the start."""
        target = self._pts[index]
        if index != self._next:
            self._seek(target)
        frame = self._advance(index, target)
        if frame is None:
            self._seek(self._pts[0])
            frame = self._advance(index, target)
        if frame is None:
            self._next = None
            raise DatasetError(f"{self.path}: cannot decode video frame {index} (no frame at its timestamp)")
        self._next = index + 1
        return frame

    def _advance(self, index: int, target: int):
        """The running decoder's frame at presentation time ``target``; None once it has passed it or ended."""
        try:
            for frame in self._frames:
                if frame.pts is not None and frame.pts >= target:
                    return frame if frame.pts == target else None
        except self._av.FFmpegError as error:
            raise DatasetError(f"{self.path}: cannot decode video frame {index} ({first_line(error)})") from None
        return None

    def _seek(self, pts: int) -> None:
        self._container.seek(pts, stream=self._stream, backward=True)
        self._frames = self._container.decode(self._stream)

    def read(self, index: int) -> np.ndarray:
        with self._lock:
            frame = self._decode(index)
        return np.ascontiguousarray(upright(frame.to_ndarray(format="rgb24"), self._steps))


class OpenCVVideo:
    """A video file through cv2.VideoCapture (which turns frames upright itself): timestamps from the container's
    frame rate (frame numbers if it reports none)."""

    def __init__(self, path: Path):
        self.path = path
        self._capture = cv2.VideoCapture(str(path))
        count = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT)) if self._capture.isOpened() else 0
        self.width = int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if count <= 0 or self.width <= 0 or self.height <= 0:
            raise DatasetError(f"{path}: cannot read video (no frames or unsupported codec)")
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.timestamps = np.arange(count, dtype=np.float64) / (fps if fps > 0 else 1.0)
        self._next = 0

    def read(self, index: int) -> np.ndarray:
        if index != self._next:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, bgr = self._capture.read()
        if not ok:
            raise DatasetError(f"{self.path}: cannot decode video frame {index}")
        self._next = index + 1
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def open_video(path: Path) -> PyAVVideo | OpenCVVideo:
    try:
        import av
    except ImportError:
        LOG.info("%s: PyAV is not installed (pip install 'fgslam[video]'): OpenCV reads it, timestamps from the "
                 "frame rate", path)
        return OpenCVVideo(path)
    return PyAVVideo(path, av)


class VideoDataset(Dataset):
    """Frames of a video file, upright, with intrinsics (``data.intrinsics``, ``camera.yaml`` beside the file)
    of the upright frames; timestamps in seconds, the frames' presentation times (``open_video``)."""

    kind = "folder"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None,
                 groundtruth=None):
        path = Path(path)
        self._video = open_video(path)
        width, height = self._video.width, self._video.height
        camera, coefficients = resolve_camera(path, width, height, default_camera(path.parent), intrinsics, distortion)
        timestamps = self._video.timestamps
        count = len(timestamps)
        super().__init__(path, camera, timestamps, groundtruth_poses(groundtruth, timestamps), np.zeros(count, bool),
                         coefficients, size, frames)

    def _read_image(self, source: int) -> np.ndarray:
        return self._video.read(source)
