"""ROS 1 bags (``run.bag``) and ROS 2 bags (a folder with ``metadata.yaml``, or its ``.db3`` / ``.mcap`` file),
read with rosbags: the frames of one image topic (sensor_msgs/Image mono8, rgb8, bgr8, or
sensor_msgs/CompressedImage), timestamps from their header stamps, intrinsics and distortion from the
CameraInfo topic beside it. Frames stay in the bag: a frame is found again by its recording time, through
a reader of the calling thread's own (rosbags' readers keep per-file state)."""

from __future__ import annotations

import logging
import threading
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from fgslam.data.base import Camera, Dataset, check_distortion, resolve_camera
from fgslam.data.errors import DatasetError
from fgslam.errors import first_line

LOG = logging.getLogger(__name__)

BAG_SUFFIXES = {".bag", ".db3", ".mcap"}
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ENCODINGS = ("mono8", "rgb8", "bgr8")
OPENCV_MODELS = ("plumb_bob", "rational_polynomial")   # CameraInfo distortion models in OpenCV's coefficient order


def is_bag(path: Path) -> bool:
    return (path.is_file() and path.suffix.lower() in BAG_SUFFIXES) or (path / "metadata.yaml").is_file()


@contextmanager
def open_bag(path: Path):
    """An open rosbags AnyReader of the bag at ``path``; its errors become one-line DatasetErrors."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.rosbag1 import ReaderError as Ros1Error
        from rosbags.rosbag2 import ReaderError as Ros2Error
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise DatasetError(f"{path}: reading ROS bags needs rosbags (pip install 'fgslam[bags]')") from None
    try:
        # ROS 2 bags written without message definitions are read with the Humble types.
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            yield reader
    except (AnyReaderError, Ros1Error, Ros2Error, FileNotFoundError) as error:
        raise DatasetError(f"{path}: cannot read the bag ({first_line(error)})") from None


def check_topic(value, key: str) -> str | None:
    if value is not None and not (isinstance(value, str) and value.startswith("/")):
        raise DatasetError(f"{key}={value!r}: expected a topic name such as /camera/image_raw")
    return value


def image_topic(path: Path, topics: dict[str, str], topic: str | None) -> str:
    """``data.topic``, or the bag's only image topic."""
    images = sorted(name for name, msgtype in topics.items() if msgtype in (IMAGE, COMPRESSED))
    listed = ", ".join(images) or "none"
    if topic is None:
        if len(images) != 1:
            raise DatasetError(f"{path}: {len(images)} image topics ({listed}); set data.topic (--topic) to one")
        return images[0]
    if topic not in topics:
        raise DatasetError(f"{path}: no topic {topic} (data.topic); image topics: {listed}")
    if topics[topic] not in (IMAGE, COMPRESSED):
        raise DatasetError(f"{path}: data.topic {topic} is {topics[topic]}, expected {IMAGE} or {COMPRESSED}")
    return topic


def info_topic_beside(topic: str, msgtype: str) -> str:
    """The CameraInfo topic a driver publishes next to an image topic: ``/cam/image_raw`` and
    ``/cam/image_raw/compressed`` -> ``/cam/camera_info``."""
    if msgtype == COMPRESSED and topic.endswith("/compressed"):
        topic = topic[: -len("/compressed")]
    return topic.rsplit("/", 1)[0] + "/camera_info"


def decode(path: Path, topic: str, msg, msgtype: str) -> np.ndarray:
    """uint8 RGB HxWx3 of an Image or CompressedImage message."""
    if msgtype == COMPRESSED:
        bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{path}: {topic}: cannot decode a {msg.format!r} CompressedImage")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if msg.encoding not in ENCODINGS:
        raise DatasetError(f"{path}: {topic}: encoding {msg.encoding!r} is not supported "
                           f"(expected {', '.join(ENCODINGS)})")
    channels = 1 if msg.encoding == "mono8" else 3
    rows = np.frombuffer(msg.data, np.uint8)
    if msg.step < msg.width * channels or rows.size < msg.height * msg.step:
        raise DatasetError(f"{path}: {topic}: a {msg.width}x{msg.height} {msg.encoding} image with step {msg.step} "
                           f"needs {msg.height * msg.step} bytes, the message has {rows.size}")
    image = rows[: msg.height * msg.step].reshape(msg.height, msg.step)[:, : msg.width * channels]
    image = image.reshape(msg.height, msg.width, channels)
    if channels == 1:
        return np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image[..., ::-1] if msg.encoding == "bgr8" else image)


def stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def camera_info(path: Path, reader, topics: dict[str, str], topic: str, given: str | None):
    """(Camera, distortion) of the first CameraInfo message of ``given`` (``data.camera_info_topic``) or of the
    topic beside the images; None where there is none or it holds no calibration (K all zero)."""
    name = given or info_topic_beside(topic, topics[topic])
    if name not in topics:
        if given is not None:
            raise DatasetError(f"{path}: no topic {given} (data.camera_info_topic)")
        return None
    if topics[name] != CAMERA_INFO:
        raise DatasetError(f"{path}: camera info topic {name} is {topics[name]}, expected {CAMERA_INFO}")
    connections = [c for c in reader.connections if c.topic == name]
    connection, _, raw = next(iter(reader.messages(connections)), (None, None, None))
    if connection is None:
        return None
    msg = reader.deserialize(raw, connection.msgtype)
    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64)      # ROS 2 names / ROS 1 names
    D = [float(v) for v in (msg.d if hasattr(msg, "d") else msg.D)]
    if K.size != 9 or K[0] <= 0 or K[4] <= 0:
        LOG.info("%s: %s holds no calibration (K = %s)", path, name, K.tolist())
        return None
    if D and any(D) and msg.distortion_model not in OPENCV_MODELS:
        raise DatasetError(f"{path}: {name}: distortion_model {msg.distortion_model!r} is not supported "
                           f"(expected {' or '.join(OPENCV_MODELS)})")
    camera = Camera(K[0], K[4], K[2], K[5], msg.width, msg.height)
    return camera, check_distortion(D or None, f"{path}: {name}: D")


class RosbagDataset(Dataset):
    """The frames of one image topic of a ROS 1 or ROS 2 bag (``data.topic``: needed when the bag has several)."""

    kind = "rosbag"

    def __init__(self, path: Path, size=None, frames=None, intrinsics=None, distortion=None, depth_scale=None,
                 topic=None, camera_info_topic=None):
        path = Path(path)
        topic = check_topic(topic, "data.topic")
        camera_info_topic = check_topic(camera_info_topic, "data.camera_info_topic")
        with open_bag(path) as reader:
            topics = {name: info.msgtype for name, info in reader.topics.items()}
            self._topic = image_topic(path, topics, topic)
            # a frame is found again by its recording time, and by its rank among messages recorded at that time
            stamps, self._recorded, self._rank, at_time, first = [], [], [], {}, None
            for connection, recorded, raw in reader.messages(self._connections(reader)):
                msg = reader.deserialize(raw, connection.msgtype)
                first = decode(path, self._topic, msg, connection.msgtype) if first is None else first
                stamps.append(stamp_ns(msg))
                self._recorded.append(recorded)
                self._rank.append(at_time.get(recorded, 0))
                at_time[recorded] = self._rank[-1] + 1
            if not stamps:
                raise DatasetError(f"{path}: topic {self._topic} has no messages")
            default = camera_info(path, reader, topics, self._topic, camera_info_topic)
        stamps = self._checked_stamps(path, np.asarray(stamps, dtype=np.int64))
        self._local = threading.local()
        height, width = first.shape[:2]
        camera, coefficients = resolve_camera(path, width, height, default, intrinsics, distortion)
        count = len(stamps)
        super().__init__(path, camera, stamps * 1e-9, [None] * count, np.zeros(count, bool), coefficients, size,
                         frames, name=f"{path.stem}{self._topic.replace('/', '-')}")

    def _checked_stamps(self, path: Path, stamps: np.ndarray) -> np.ndarray:
        """Header stamps, which must increase; a driver that never stamps (all zero) gets the recording times."""
        if not stamps.any():
            LOG.warning("%s: %s has no header stamps (all zero): using the recording times", path, self._topic)
            stamps = np.asarray(self._recorded, dtype=np.int64)
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if len(bad):
            n = int(bad[0]) + 1
            raise DatasetError(f"{path}: {self._topic} message {n}: header stamp {stamps[n]} ns does not increase "
                               f"(message {n - 1} has {stamps[n - 1]} ns)")
        return stamps

    def _connections(self, reader) -> list:
        return [c for c in reader.connections if c.topic == self._topic]

    def _reader(self):
        """This thread's open reader: opened on its first frame, kept for the next ones, closed with the thread
        (the context's generator closes the bag when it is collected)."""
        if getattr(self._local, "bag", None) is None:
            self._local.context = open_bag(self.path)
            self._local.bag = self._local.context.__enter__()
        return self._local.bag

    def _read_image(self, source: int) -> np.ndarray:
        reader = self._reader()
        recorded = self._recorded[source]
        messages = reader.messages(self._connections(reader), start=recorded, stop=recorded + 1)
        for rank, (connection, _, raw) in enumerate(messages):
            if rank == self._rank[source]:
                return decode(self.path, self._topic, reader.deserialize(raw, connection.msgtype), connection.msgtype)
        raise DatasetError(f"{self.path}: {self._topic}: frame {source} is no longer in the bag")
